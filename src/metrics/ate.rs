//! Absolute trajectory error (ATE) over short snippets with per-snippet scale alignment — the
//! pose evaluation of Monodepth2's `evaluate_pose.py` (after SfMLearner), used for KITTI odometry
//! sequences 09 and 10.
//!
//! # Protocol
//!
//! * Input: per consecutive frame pair the **local** pose `T_{i→i+1} = P_{i+1}⁻¹·P_i` (maps points
//!   of camera i into camera i+1, what the pose network predicts for the pair `(I_i, I_{i+1})`), for
//!   the ground truth and for the prediction.
//! * Snippets of `len` frames (5 by default) start at every frame `i` with `i + len ≤ N`: their
//!   `len − 1` local poses are chained into `len` positions that start at the origin
//!   ([`SnippetChain`] says how).
//! * Per snippet: the predicted positions are shifted so the first ones coincide (both are at the
//!   origin by construction), then scaled by the least-squares factor
//!   `s = Σ⟨g_j, p_j⟩ / Σ‖p_j‖²`; the error vectors are `e_j = s·p_j − g_j`.
//! * `ate = √(Σ_j ‖e_j‖²) / len` — Monodepth2's normalisation (√ of the sum, divided by the count),
//!   the number papers quote (e.g. Monodepth2 "0.017 ± 0.008" on sequence 09); `rmse =
//!   √(Σ_j ‖e_j‖² / len)` is the textbook root mean square, reported beside it (= ate·√len).
//! * Report: mean ± population standard deviation (numpy's `np.std`) over snippets.
//!
//! Differences from `evaluate_pose.py`: Monodepth2 also scores the last `len − 2` starting frames
//! with shorter, truncated snippets; we score only full snippets (a handful of snippets out of
//! ~1,600 on sequence 09, well below the reported precision).

use nalgebra::{Matrix4, Vector3};
use serde::Serialize;

use crate::data::poses::rigid_inverse;
use crate::error::{Error, Result};

/// The snippet length of Monodepth2's evaluation.
pub const MONODEPTH2_SNIPPET: usize = 5;

/// How a snippet's local poses become positions.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, clap::ValueEnum)]
#[serde(rename_all = "kebab-case")]
pub enum SnippetChain {
    /// Monodepth2's `dump_xyz`: `C_0 = I`, `C_{j+1} = C_j · T_{j→j+1}`, position = translation of
    /// `C_j`. The product of local poses in this order is not the camera trajectory (it does not
    /// telescope), but it is what the published numbers measure; ground truth and prediction go
    /// through the same chain, so exact poses still score 0.
    #[default]
    Monodepth2,
    /// The camera centres in the snippet's first camera: `C_{j+1} = C_j · T_{j→j+1}⁻¹ =
    /// P_0⁻¹·P_{j+1}`, position = translation of `C_j`.
    Trajectory,
}

/// One snippet's score.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct AteSnippet {
    /// Index of the snippet's first frame.
    pub first: usize,
    /// `√(Σ‖e‖²) / len` (Monodepth2's number).
    pub ate: f64,
    /// `√(Σ‖e‖² / len)`.
    pub rmse: f64,
    /// The least-squares scale applied to the prediction.
    pub scale: f64,
}

/// Mean ± std over snippets.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct AteReport {
    /// Frames per snippet.
    pub snippet_len: usize,
    /// How positions were chained.
    pub chain: SnippetChain,
    /// Mean of the per-snippet `ate`.
    pub ate_mean: f64,
    /// Population standard deviation of the per-snippet `ate`.
    pub ate_std: f64,
    /// Mean of the per-snippet `rmse`.
    pub rmse_mean: f64,
    /// Population standard deviation of the per-snippet `rmse`.
    pub rmse_std: f64,
    /// Every snippet, in order.
    pub snippets: Vec<AteSnippet>,
}

impl AteReport {
    /// A short table for the terminal.
    pub fn table(&self) -> String {
        format!(
            "ATE over {} snippets of {} frames ({:?} chain, per-snippet scale):\n  \
             ate  {:.4} ± {:.4}   (√Σ‖e‖² / n, Monodepth2)\n  rmse {:.4} ± {:.4}   (√(Σ‖e‖² / n))\n",
            self.snippets.len(),
            self.snippet_len,
            self.chain,
            self.ate_mean,
            self.ate_std,
            self.rmse_mean,
            self.rmse_std
        )
    }
}

/// The `len` positions of a snippet whose `len − 1` local poses are `local` (see
/// [`SnippetChain`]); the first position is the origin.
pub fn snippet_positions(local: &[Matrix4<f64>], chain: SnippetChain) -> Vec<Vector3<f64>> {
    let mut c = Matrix4::identity();
    let mut out = vec![Vector3::zeros()];
    for t in local {
        c = match chain {
            SnippetChain::Monodepth2 => c * t,
            SnippetChain::Trajectory => c * t.try_inverse().unwrap_or_else(|| rigid_inverse(t)),
        };
        out.push(Vector3::new(c[(0, 3)], c[(1, 3)], c[(2, 3)]));
    }
    out
}

/// Monodepth2's `compute_ate` on one snippet: align the first positions, least-squares scale,
/// `(ate, rmse, scale)`. A prediction with all positions equal (no motion) gets scale 0.
///
/// # Panics
/// If the slices differ in length or are empty.
pub fn snippet_ate(gt: &[Vector3<f64>], pred: &[Vector3<f64>]) -> (f64, f64, f64) {
    assert!(
        !gt.is_empty() && gt.len() == pred.len(),
        "snippet_ate: {} ground-truth and {} predicted positions",
        gt.len(),
        pred.len()
    );
    let offset = gt[0] - pred[0];
    let p: Vec<Vector3<f64>> = pred.iter().map(|x| x + offset).collect();
    let num: f64 = gt.iter().zip(&p).map(|(g, x)| g.dot(x)).sum();
    let den: f64 = p.iter().map(|x| x.norm_squared()).sum();
    let scale = if den > 0.0 { num / den } else { 0.0 };
    let sq: f64 = gt
        .iter()
        .zip(&p)
        .map(|(g, x)| (x * scale - g).norm_squared())
        .sum();
    let n = gt.len() as f64;
    (sq.sqrt() / n, (sq / n).sqrt(), scale)
}

fn mean_std(v: impl Iterator<Item = f64> + Clone) -> (f64, f64) {
    let n = v.clone().count() as f64;
    let m = v.clone().sum::<f64>() / n;
    let var = v.map(|x| (x - m) * (x - m)).sum::<f64>() / n;
    (m, var.sqrt())
}

/// The ATE of predicted against ground-truth local poses (both `T_{i→i+1}`, one per frame pair,
/// index i = pair (i, i+1)) over every full snippet of `len` frames.
///
/// # Errors
/// [`Error::Data`] if the counts differ, `len < 2`, there are fewer than `len − 1` pairs, or a pose
/// is not finite (naming the pair).
pub fn evaluate_ate(
    gt_local: &[Matrix4<f64>],
    pred_local: &[Matrix4<f64>],
    len: usize,
    chain: SnippetChain,
) -> Result<AteReport> {
    if gt_local.len() != pred_local.len() {
        return Err(Error::Data(format!(
            "ATE: {} ground-truth but {} predicted frame-to-frame poses",
            gt_local.len(),
            pred_local.len()
        )));
    }
    if len < 2 {
        return Err(Error::Data(format!(
            "ATE: snippets need at least 2 frames, got {len}"
        )));
    }
    if gt_local.len() + 1 < len {
        return Err(Error::Data(format!(
            "ATE: {} frames, fewer than one snippet of {len}",
            gt_local.len() + 1
        )));
    }
    for (what, poses) in [("ground-truth", gt_local), ("predicted", pred_local)] {
        if let Some(i) = poses.iter().position(|m| m.iter().any(|x| !x.is_finite())) {
            return Err(Error::Data(format!(
                "ATE: {what} pose of frames {i}→{} is not finite",
                i + 1
            )));
        }
    }
    let snippets: Vec<AteSnippet> = (0..=gt_local.len() + 1 - len)
        .map(|i| {
            let g = snippet_positions(&gt_local[i..i + len - 1], chain);
            let p = snippet_positions(&pred_local[i..i + len - 1], chain);
            let (ate, rmse, scale) = snippet_ate(&g, &p);
            AteSnippet {
                first: i,
                ate,
                rmse,
                scale,
            }
        })
        .collect();
    let (ate_mean, ate_std) = mean_std(snippets.iter().map(|s| s.ate));
    let (rmse_mean, rmse_std) = mean_std(snippets.iter().map(|s| s.rmse));
    Ok(AteReport {
        snippet_len: len,
        chain,
        ate_mean,
        ate_std,
        rmse_mean,
        rmse_std,
        snippets,
    })
}

/// The local poses `T_{i→i+1} = P_{i+1}⁻¹·P_i` of camera-to-world poses `P`.
pub fn local_poses(cam_to_world: &[Matrix4<f64>]) -> Vec<Matrix4<f64>> {
    cam_to_world
        .windows(2)
        .map(|w| w[1].try_inverse().unwrap_or_else(|| rigid_inverse(&w[1])) * w[0])
        .collect()
}

/// Camera-to-world poses from local poses: `P_0 = I`, `P_{i+1} = P_i · T_{i→i+1}⁻¹` (for plots
/// of whole predicted trajectories).
pub fn chain_trajectory(local: &[Matrix4<f64>]) -> Vec<Matrix4<f64>> {
    let mut out = vec![Matrix4::identity()];
    for t in local {
        let last = *out.last().expect("starts with the identity");
        out.push(last * t.try_inverse().unwrap_or_else(|| rigid_inverse(t)));
    }
    out
}

/// The least-squares scale `s` minimising `Σ‖s·p_j − g_j‖²` over whole trajectories whose first
/// positions are aligned (for plotting a monocular trajectory against the ground truth).
pub fn trajectory_scale(gt: &[Vector3<f64>], pred: &[Vector3<f64>]) -> f64 {
    snippet_ate(gt, pred).2
}

#[cfg(test)]
mod tests {
    use super::*;

    fn pose(yaw: f64, t: [f64; 3]) -> Matrix4<f64> {
        let r = nalgebra::Rotation3::from_euler_angles(0.0, yaw, 0.0);
        let mut m = Matrix4::identity();
        m.fixed_view_mut::<3, 3>(0, 0).copy_from(r.matrix());
        m[(0, 3)] = t[0];
        m[(1, 3)] = t[1];
        m[(2, 3)] = t[2];
        m
    }

    fn drive(n: usize) -> Vec<Matrix4<f64>> {
        (0..n)
            .map(|i| {
                let a = 0.05 * i as f64;
                pose(a, [3.0 * a.sin(), 0.0, 1.3 * i as f64])
            })
            .collect()
    }

    #[test]
    fn exact_and_scaled_poses_score_zero() {
        let gt = local_poses(&drive(12));
        for chain in [SnippetChain::Monodepth2, SnippetChain::Trajectory] {
            let r = evaluate_ate(&gt, &gt, 5, chain).unwrap();
            assert_eq!(r.snippets.len(), 8);
            assert!(r.ate_mean < 1e-12 && r.ate_std < 1e-12, "{r:?}");
            // a monocular prediction is right up to scale
            let scaled: Vec<_> = gt
                .iter()
                .map(|t| {
                    let mut t = *t;
                    for k in 0..3 {
                        t[(k, 3)] *= 0.2;
                    }
                    t
                })
                .collect();
            let r = evaluate_ate(&gt, &scaled, 5, chain).unwrap();
            assert!(r.ate_mean < 1e-9, "{r:?}");
            assert!((r.snippets[0].scale - 5.0).abs() < 1e-9);
        }
    }

    #[test]
    fn monodepth2_formula_by_hand() {
        // gt along x by 1 per frame; prediction along x by 1 but with a y offset of 1 at the end
        let g = [Vector3::zeros(), Vector3::new(1.0, 0.0, 0.0)];
        let p = [Vector3::zeros(), Vector3::new(1.0, 1.0, 0.0)];
        let (ate, rmse, s) = snippet_ate(&g, &p);
        // s = 1/2; e = (−0.5, 0.5, 0): Σ‖e‖² = 0.5
        assert!((s - 0.5).abs() < 1e-15);
        assert!((ate - 0.5f64.sqrt() / 2.0).abs() < 1e-15);
        assert!((rmse - 0.25f64.sqrt()).abs() < 1e-15);
    }

    #[test]
    fn counts_are_checked() {
        let gt = local_poses(&drive(4));
        let e = evaluate_ate(&gt, &gt[..2], 5, SnippetChain::Monodepth2).unwrap_err();
        assert!(e.to_string().contains("3 ground-truth but 2"), "{e}");
        let e = evaluate_ate(&gt, &gt, 5, SnippetChain::Monodepth2).unwrap_err();
        assert!(e.to_string().contains("4 frames"), "{e}");
    }

    #[test]
    fn chained_trajectory_recovers_the_poses() {
        let p = drive(6);
        let back = chain_trajectory(&local_poses(&p));
        let p0inv = p[0].try_inverse().unwrap();
        for (a, b) in p.iter().zip(&back) {
            assert!((p0inv * a - b).abs().max() < 1e-9);
        }
    }
}
