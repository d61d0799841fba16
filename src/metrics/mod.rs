//! Evaluation metrics: Eigen depth metrics and the Temporal Consistency Metric.
//!
//! Plain tensors in, `f64` out, no tape (STYLE.md). Everything here follows spec §7.
//!
//! | file | what lives there |
//! |---|---|
//! | [`ate`] | absolute trajectory error over 5-frame snippets with per-snippet scale alignment (Monodepth2's odometry evaluation) |
//! | [`eigen`] | `compute_errors`, the §7.1 evaluation protocol (disp → depth, resize to GT, Garg/Eigen crop, caps, median scaling, flip post-processing), reports (table + JSON) |
//! | [`tcm`] | the §7.2 Temporal Consistency Metric (tracks, one ratio per snippet, outlier trimming) and the §7.2.1 ground-truth generator |
//! | [`resize`] | bilinear resize with half-pixel centres and clamped edges (= cv2 INTER_LINEAR = `F.interpolate(bilinear, align_corners=False)`) |
//!
//! Input maps may be given as `[H, W]`, `[1, H, W]` or `[1, 1, H, W]` tensors (any number of leading
//! unit axes); see [`plane_dims`].

pub mod ate;
pub mod eigen;
pub mod resize;
pub mod tcm;

pub use ate::{
    AteReport, AteSnippet, MONODEPTH2_SNIPPET, SnippetChain, chain_trajectory, evaluate_ate,
    local_poses, snippet_ate, snippet_positions, trajectory_scale,
};
pub use eigen::{
    DepthErrors, EigenCrop, EigenOptions, EigenReport, ImageEval, RatioStats, compute_errors,
    disp_to_depth, eigen_crop, evaluate_eigen, evaluate_image, post_process_disparity,
};
pub use resize::resize_bilinear;
pub use tcm::{
    Densify, SnippetDepths, TcmFrame, TcmGroundTruth, TcmOptions, TcmPairError, TcmReport,
    TcmSource, densify_depth, evaluate_tcm, flow_target_to_source, generate_tcm_gt, relative_pose,
    tcm_frame_ids, tcm_snippet, track,
};

use crate::error::{Error, Result};
use crate::tensor::Tensor;

/// `(H, W)` of a single-plane map stored as `[H, W]` or with leading unit axes (`[1, H, W]`,
/// `[1, 1, H, W]`, …). `what` names the value in the error message.
pub fn plane_dims(t: &Tensor, what: &str) -> Result<(usize, usize)> {
    let s = t.shape();
    if s.len() < 2 || s[..s.len() - 2].iter().any(|&d| d != 1) {
        return Err(Error::Data(format!(
            "{what}: expected a single map of shape [H, W] (optionally with leading 1-axes), got {s:?}"
        )));
    }
    let (h, w) = (s[s.len() - 2], s[s.len() - 1]);
    if h == 0 || w == 0 {
        return Err(Error::Data(format!("{what}: empty map of shape {s:?}")));
    }
    Ok((h, w))
}

/// numpy's `np.median`: the middle value, or the mean of the two middle values for an even count.
/// Reorders `v`. Returns `None` for an empty slice. NaNs sort last (`total_cmp`).
pub(crate) fn median_numpy(v: &mut [f32]) -> Option<f32> {
    let n = v.len();
    if n == 0 {
        return None;
    }
    let mid = n / 2;
    let (lo, m, _) = v.select_nth_unstable_by(mid, f32::total_cmp);
    let upper = *m;
    if n % 2 == 1 {
        Some(upper)
    } else {
        let lower = lo.iter().copied().max_by(f32::total_cmp).expect("n >= 2");
        // numpy averages the two middle float32 values in float32.
        Some((lower + upper) / 2.0)
    }
}

/// `torch.median`: the element at sorted index ⌊(n−1)/2⌋ (no averaging). Reorders `v`.
pub(crate) fn median_lower(v: &mut [f32]) -> Option<f32> {
    let n = v.len();
    if n == 0 {
        return None;
    }
    let (_, m, _) = v.select_nth_unstable_by((n - 1) / 2, f32::total_cmp);
    Some(*m)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn medians() {
        assert_eq!(median_numpy(&mut [3.0, 1.0, 2.0]), Some(2.0));
        assert_eq!(median_numpy(&mut [4.0, 1.0, 3.0, 2.0]), Some(2.5));
        assert_eq!(median_lower(&mut [4.0, 1.0, 3.0, 2.0]), Some(2.0));
        assert_eq!(median_lower(&mut [5.0, 4.0, 1.0, 3.0, 2.0]), Some(3.0));
        assert_eq!(median_numpy(&mut []), None);
        assert_eq!(median_lower(&mut []), None);
    }

    #[test]
    fn plane_dims_accepts_leading_ones() {
        assert_eq!(plane_dims(&Tensor::zeros(&[2, 3]), "x").unwrap(), (2, 3));
        assert_eq!(
            plane_dims(&Tensor::zeros(&[1, 1, 2, 3]), "x").unwrap(),
            (2, 3)
        );
        let e = plane_dims(&Tensor::zeros(&[2, 2, 3]), "gt_depth").unwrap_err();
        assert!(e.to_string().contains("gt_depth"), "{e}");
        assert!(plane_dims(&Tensor::zeros(&[3]), "x").is_err());
    }
}
