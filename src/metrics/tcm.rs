//! The Temporal Consistency Metric (TCM, spec §7.2) and a documented ground-truth generator (§7.2.1).
//!
//! # The metric (exactly §7.2)
//!
//! A snippet of `k ∈ {3, 5, 7}` frames is evaluated in the frame-id order of [`tcm_frame_ids`]
//! (`[0, −1, 1, −2, 2, −3, 3]` truncated to k). With `D_t` the sparse GT depth of the target
//! (frame 0, `H × W`), `obs = (D_t > 1e-3) ∧ (D_t < 50) ∧ crop` (the §7.1 Garg/Eigen crop), and
//! `P_f` the predicted depth of frame f resized to `H × W` ([`resize_bilinear`](crate::metrics::resize_bilinear),
//! half-pixel / `align_corners=False`):
//!
//! * one ratio per snippet from the target only: `s = lower_median(D_t[obs]) / lower_median(P_0[obs])`
//!   (`torch.median`, sorted index ⌊(n−1)/2⌋); `P_f ← clamp(s·P_f, 1e-3, 50)` for every f;
//! * for each source f (in order): `trk_gt = TRACK(D_t, D_f, G_f, T_f)`, `obs ← obs ∧ (trk_gt < 0.3)`
//!   (**cumulative** across sources, a quirk of the reference kept here), `trk_pr = TRACK(P_0, P_f, G_f, T_f)`;
//!   `e = |trk_gt − trk_pr|` on `obs` (n values), `m = ⌊0.8·n⌋`, `thr` = the m-th smallest e;
//!   `AbsErr = mean{e : e < thr}` (strict), `SqErr` = mean of the m smallest e², `RMSE = √SqErr`;
//! * the report is the arithmetic mean of (AbsErr, SqErr, RMSE) over all (snippet, source) pairs.
//!
//! Beside the metric errors (metres), a **scale-free** variant `RelErr` (ours, not the paper's):
//! the same trimmed mean of `e / D_t` — the track error relative to the target's GT depth at that
//! pixel — so that scenes of different depth ranges (indoor, driving) compare.
//!
//! [`track`]: `ray(p) = K⁻¹(u, v, 1)` (integer pixel coordinates), `z1 = (T·[D_tar(p)·ray; 1])_z`,
//! `z2 = grid_sample(D_src, G(p))` (bilinear, zeros padding, `align_corners=False`),
//! `TRACK = |z1 − z2|·‖ray‖` (both points back-projected along the *target* ray).
//!
//! One deliberate difference from the reference, for a degenerate case only: when no value of e is
//! strictly below `thr` (all of the m smallest equal `thr`, e.g. a perfect prediction where every
//! e is 0) the reference returns NaN (mean of nothing); here AbsErr = `thr`, which is the mean of
//! the m smallest values in that case. Hence ground truth as the prediction gives exactly 0 when
//! the clamp leaves it unchanged. A pair with `m = 0` (fewer than two observed pixels) is an error.
//!
//! Which network pass produces `P_f` is the caller's choice ([`SnippetDepths`] only holds maps).
//! The reference's export (k = 3) takes views 0, ±1 of the single triplet pass centred at the
//! target; for k = 5, 7 it is unspecified (spec §7.2, §9.13a) and the spec recommends predicting
//! frame j with the triplet centred at j (its view-0 output).
//!
//! Units are those of the GT (metres). Per-pixel work is in `f64`; the reference runs in `f32`.
//!
//! # Ground truth
//!
//! [`TcmGroundTruth`] holds exactly what the authors' `gt_temp_components_{k}frames.npz` holds per
//! snippet (target depth, and per source: dense depth, `T_{0→f}`, flow) plus the intrinsics
//! (pixels, at GT resolution). The authors never released how they made theirs;
//! [`generate_tcm_gt`] is ours and says exactly what it does.

use std::collections::BTreeMap;
use std::fmt::Write as _;

use nalgebra::{Matrix3, Matrix4, Vector3, Vector4};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use crate::error::{Error, Result};
use crate::metrics::eigen::eigen_crop;
use crate::metrics::resize::resize_plane;
use crate::metrics::{median_lower, plane_dims};
use crate::tensor::Tensor;

/// Grid value written into the flow where a target point projects behind the source camera: far
/// outside `[-1, 1]`, so zeros padding samples 0 there and the GT track is large (filtered by the
/// 0.3 m track threshold).
pub const OUTSIDE_GRID: f32 = -3.0;

/// Options of the TCM. [`Default`] is the reference setting (spec §7.2 constants).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct TcmOptions {
    /// GT target pixels must be `> min_depth`; predictions are clamped to it (1e-3).
    pub min_depth: f64,
    /// GT target pixels must be `< max_depth`; predictions are clamped to it (**50**, not 80).
    pub max_depth: f64,
    /// Pixels whose GT track is not `< track_threshold` leave the observation mask (0.3 m).
    pub track_threshold: f64,
    /// Fraction of the smallest errors kept per pair (0.8: "drop the 20 % largest outliers").
    pub keep_ratio: f64,
    /// Apply the Garg/Eigen crop of §7.1 to the observation mask (the reference does; it is a
    /// KITTI-shaped crop, switch it off for other cameras).
    pub garg_crop: bool,
}

impl TcmOptions {
    /// Errors (naming the field and value) unless `0 < min_depth < max_depth`,
    /// `track_threshold > 0` and `0 < keep_ratio ≤ 1`.
    pub fn validate(&self) -> Result<()> {
        let bad = |m: String| Err(Error::Config(format!("TCM options: {m}")));
        if !(self.min_depth > 0.0 && self.min_depth < self.max_depth) {
            return bad(format!(
                "need 0 < min_depth < max_depth, got min_depth = {}, max_depth = {}",
                self.min_depth, self.max_depth
            ));
        }
        if self.track_threshold.is_nan() || self.track_threshold <= 0.0 {
            return bad(format!(
                "track_threshold = {} must be > 0",
                self.track_threshold
            ));
        }
        if !(self.keep_ratio > 0.0 && self.keep_ratio <= 1.0) {
            return bad(format!(
                "keep_ratio = {} must be in (0, 1]",
                self.keep_ratio
            ));
        }
        Ok(())
    }
}

impl Default for TcmOptions {
    fn default() -> Self {
        TcmOptions {
            min_depth: 1e-3,
            max_depth: 50.0,
            track_threshold: 0.3,
            keep_ratio: 0.8,
            garg_crop: true,
        }
    }
}

/// The frame-id order of a k-frame snippet: k=3 `[0, −1, 1]`, k=5 `[0, −1, 1, −2, 2]`,
/// k=7 `[0, −1, 1, −2, 2, −3, 3]`. The order matters (the observation mask accumulates).
pub fn tcm_frame_ids(k: usize) -> Result<Vec<i32>> {
    if !matches!(k, 3 | 5 | 7) {
        return Err(Error::Config(format!(
            "TCM snippet length k = {k}: must be 3, 5 or 7"
        )));
    }
    let mut ids = vec![0];
    for j in 1..=(k as i32 - 1) / 2 {
        ids.push(-j);
        ids.push(j);
    }
    Ok(ids)
}

/// GT of one source frame f of a snippet.
#[derive(Clone, Debug)]
pub struct TcmSource {
    /// frame offset f relative to the target (≠ 0)
    pub offset: i32,
    /// dense GT depth of frame f on its own pixel grid, `[H, W]` (0 = none)
    pub depth: Tensor,
    /// `T_{0→f}`: maps target-camera points to source-camera points
    pub pose: Matrix4<f64>,
    /// target→source sampling grid `[H, W, 2]` (x then y), normalised for `align_corners=False`
    pub flow: Tensor,
}

/// GT of one snippet (what the authors' npz holds for one line, plus the intrinsics).
#[derive(Clone, Debug)]
pub struct TcmGroundTruth {
    /// camera intrinsics in pixels at the GT resolution (`P_rect_02[:, :3]` for KITTI)
    pub intrinsics: Matrix3<f64>,
    /// sparse GT depth of the target frame, `[H, W]` (0 = no measurement)
    pub target_depth: Tensor,
    /// the source frames, any order (looked up by offset)
    pub sources: Vec<TcmSource>,
}

impl TcmGroundTruth {
    /// The source with offset `f`, if present.
    pub fn source(&self, f: i32) -> Option<&TcmSource> {
        self.sources.iter().find(|s| s.offset == f)
    }
}

/// Predicted depth maps of one snippet keyed by frame offset (0 = target), at any resolution
/// (`[h, w]` or with leading unit axes). Depth, not disparity (TCM resizes depth).
pub type SnippetDepths = BTreeMap<i32, Tensor>;

/// The errors of one (snippet, source frame) pair.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct TcmPairError {
    /// snippet index
    pub snippet: usize,
    /// source frame offset
    pub offset: i32,
    /// trimmed mean of |trk_gt − trk_pr|
    pub abs: f64,
    /// trimmed mean of (trk_gt − trk_pr)²
    pub sq: f64,
    /// √sq
    pub rmse: f64,
    /// trimmed mean of |trk_gt − trk_pr| / D_t: the scale-free error, relative to the target's GT
    /// depth at each pixel (the same 80 % trimming, applied to the relative values)
    #[serde(default)]
    pub rel_abs: f64,
    /// pixels in the observation mask for this pair (n)
    pub n_obs: usize,
    /// the per-snippet median ratio s
    pub scale: f64,
}

/// The TCM of a set of snippets.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct TcmReport {
    /// snippet length
    pub k: usize,
    /// frame-id order used
    pub frame_ids: Vec<i32>,
    /// options used
    pub options: TcmOptions,
    /// number of snippets
    pub n_snippets: usize,
    /// mean AbsErr over all pairs
    pub abs: f64,
    /// mean SqErr over all pairs
    pub sq: f64,
    /// mean RMSE over all pairs (mean of per-pair roots)
    pub rmse: f64,
    /// mean scale-free error ([`TcmPairError::rel_abs`]) over all pairs
    #[serde(default)]
    pub rel_abs: f64,
    /// every pair, in snippet then frame-id order
    pub pairs: Vec<TcmPairError>,
}

impl TcmReport {
    /// A small terminal table (values to 4 significant digits, so indoor scenes stay readable).
    pub fn table(&self) -> String {
        let mut s = String::new();
        let _ = writeln!(
            s,
            "TCM, {}-frame snippets: {} snippets, {} pairs, caps ({}, {}) m, track threshold {} m, keep {} %",
            self.k,
            self.n_snippets,
            self.pairs.len(),
            self.options.min_depth,
            self.options.max_depth,
            self.options.track_threshold,
            self.options.keep_ratio * 100.0
        );
        let _ = writeln!(
            s,
            "  {:>10} | {:>10} | {:>10} | {:>10}",
            "abs (m)", "sq (m²)", "rmse (m)", "rel (abs/D)"
        );
        let _ = writeln!(
            s,
            "  {:>10} | {:>10} | {:>10} | {:>10}",
            sig4(self.abs),
            sig4(self.sq),
            sig4(self.rmse),
            sig4(self.rel_abs)
        );
        s
    }

    /// Per-snippet means of (abs, sq, rmse) over its k−1 pairs, in snippet order (the reference's
    /// `error_snippet` CSV).
    pub fn per_snippet(&self) -> Vec<(usize, f64, f64, f64)> {
        let mut out: Vec<(usize, f64, f64, f64, usize)> = Vec::new();
        for p in &self.pairs {
            match out.last_mut() {
                Some(last) if last.0 == p.snippet => {
                    last.1 += p.abs;
                    last.2 += p.sq;
                    last.3 += p.rmse;
                    last.4 += 1;
                }
                _ => out.push((p.snippet, p.abs, p.sq, p.rmse, 1)),
            }
        }
        out.into_iter()
            .map(|(i, a, s, r, n)| (i, a / n as f64, s / n as f64, r / n as f64))
            .collect()
    }

    /// Pretty-printed JSON of the report (options, means, every pair).
    pub fn to_json(&self) -> Result<String> {
        serde_json::to_string_pretty(self)
            .map_err(|e| Error::Data(format!("cannot serialise the TCM report: {e}")))
    }
}

/// `v` to 4 significant digits (plain notation down to 1e-4, scientific below).
pub fn sig4(v: f64) -> String {
    if !v.is_finite() || v == 0.0 {
        return format!("{v}");
    }
    let mag = v.abs().log10().floor() as i32;
    if !(-4..6).contains(&mag) {
        return format!("{v:.3e}");
    }
    let decimals = (3 - mag).max(0) as usize;
    format!("{v:.decimals$}")
}

/// `F.grid_sample(src, grid, mode="bilinear", padding_mode="zeros", align_corners=False)` at one
/// normalised location: `x = ((gx + 1)·W − 1)/2`, corners outside the map contribute 0.
fn sample_zeros(src: &[f32], h: usize, w: usize, gx: f64, gy: f64) -> f64 {
    if !(gx.is_finite() && gy.is_finite()) {
        return 0.0;
    }
    let x = ((gx + 1.0) * w as f64 - 1.0) / 2.0;
    let y = ((gy + 1.0) * h as f64 - 1.0) / 2.0;
    let (x0, y0) = (x.floor(), y.floor());
    let (lx, ly) = (x - x0, y - y0);
    let (x0, y0) = (x0 as i64, y0 as i64);
    let at = |r: i64, c: i64| -> f64 {
        if r >= 0 && c >= 0 && (r as usize) < h && (c as usize) < w {
            src[r as usize * w + c as usize] as f64
        } else {
            0.0
        }
    };
    (1.0 - ly) * ((1.0 - lx) * at(y0, x0) + lx * at(y0, x0 + 1))
        + ly * ((1.0 - lx) * at(y0 + 1, x0) + lx * at(y0 + 1, x0 + 1))
}

/// TRACK of spec §7.2 on the target grid (`h × w`, row-major): for each pixel p = (u, v),
/// `|z1 − z2|·‖ray‖` with `ray = K⁻¹(u, v, 1)`, `z1 = (T·[d_tar(p)·ray; 1])_z` and
/// `z2 = grid_sample(d_src, flow(p))` (bilinear, zeros, `align_corners=False`). `flow` is
/// `[h, w, 2]` row-major (x, y). `d_src` must also be `h × w` (it is sampled with the target grid).
///
/// # Panics
/// If a slice length does not match `h·w` (or `2·h·w` for the flow).
#[track_caller]
pub fn track(
    d_tar: &[f32],
    d_src: &[f32],
    flow: &[f32],
    t: &Matrix4<f64>,
    k_inv: &Matrix3<f64>,
    h: usize,
    w: usize,
) -> Vec<f64> {
    let n = h * w;
    assert!(
        d_tar.len() == n && d_src.len() == n && flow.len() == 2 * n,
        "track: {h}x{w} grid needs {n} target / {n} source depths and {} flow values, got {} / {} / {}",
        2 * n,
        d_tar.len(),
        d_src.len(),
        flow.len()
    );
    let t_row2 = Vector4::new(t[(2, 0)], t[(2, 1)], t[(2, 2)], t[(2, 3)]);
    let mut out = vec![0.0f64; n];
    out.par_chunks_mut(w).enumerate().for_each(|(v, row)| {
        for (u, o) in row.iter_mut().enumerate() {
            let i = v * w + u;
            let ray = k_inv * Vector3::new(u as f64, v as f64, 1.0);
            let p = ray * d_tar[i] as f64;
            let z1 = t_row2.dot(&Vector4::new(p.x, p.y, p.z, 1.0));
            let z2 = sample_zeros(d_src, h, w, flow[2 * i] as f64, flow[2 * i + 1] as f64);
            *o = (z1 - z2).abs() * ray.norm();
        }
    });
    out
}

/// Checks `t` is a single `[H, W]` map of the given size.
fn check_map(t: &Tensor, what: &str, h: usize, w: usize) -> Result<()> {
    let (th, tw) = plane_dims(t, what)?;
    if (th, tw) != (h, w) {
        return Err(Error::Data(format!(
            "{what}: is {th}x{tw} but the target GT depth is {h}x{w}"
        )));
    }
    Ok(())
}

/// Trimmed errors of one pair: `(abs, sq, rmse)`. `e` is reordered.
fn pair_errors(e: &mut [f64], keep_ratio: f64) -> Option<(f64, f64, f64)> {
    let n = e.len();
    // `int(n * ratio)` as Python computes it.
    let m = (n as f64 * keep_ratio) as usize;
    if m == 0 {
        return None;
    }
    let (_, thr, _) = e.select_nth_unstable_by(m - 1, f64::total_cmp);
    let thr = *thr;
    // The m smallest are now e[..m].
    let sq = e[..m].iter().map(|v| v * v).sum::<f64>() / m as f64;
    let (sum, cnt) = e
        .iter()
        .filter(|&&v| v < thr)
        .fold((0.0, 0usize), |(s, c), &v| (s + v, c + 1));
    let abs = if cnt > 0 { sum / cnt as f64 } else { thr };
    Some((abs, sq, sq.sqrt()))
}

/// TCM errors of one snippet: one [`TcmPairError`] per source in `frame_ids[1..]` order.
///
/// `pred` must hold offset 0 and every source offset; `gt` must hold every source offset. Errors
/// (naming the value): missing frames, size mismatches, an empty observation mask, a predicted
/// target depth of 0 (no prediction) at an observed pixel, a zero or non-finite median of the
/// predicted target depth, a pair with fewer than two observed pixels.
pub fn tcm_snippet(
    snippet: usize,
    gt: &TcmGroundTruth,
    pred: &SnippetDepths,
    frame_ids: &[i32],
    opts: &TcmOptions,
) -> Result<Vec<TcmPairError>> {
    let ctx = |m: String| Error::Data(format!("TCM snippet {snippet}: {m}"));
    if frame_ids.first() != Some(&0) {
        return Err(Error::Config(format!(
            "TCM frame ids {frame_ids:?} must start with the target 0"
        )));
    }
    let (h, w) = plane_dims(&gt.target_depth, "target GT depth").map_err(|e| ctx(e.to_string()))?;
    let k_inv = gt.intrinsics.try_inverse().ok_or_else(|| {
        ctx(format!(
            "intrinsics are singular: {:?}",
            gt.intrinsics.as_slice()
        ))
    })?;
    let (min_d, max_d) = (opts.min_depth as f32, opts.max_depth as f32);
    let dt = gt.target_depth.data();
    let crop = opts.garg_crop.then(|| eigen_crop(h, w));
    let mut obs: Vec<bool> = (0..h * w)
        .map(|i| {
            let (r, c) = (i / w, i % w);
            let in_crop =
                crop.is_none_or(|k| (k.r0..k.r1).contains(&r) && (k.c0..k.c1).contains(&c));
            in_crop && dt[i] > min_d && dt[i] < max_d
        })
        .collect();
    let resized = |f: i32| -> Result<Vec<f32>> {
        let p = pred
            .get(&f)
            .ok_or_else(|| ctx(format!("no predicted depth for frame {f}")))?;
        let (ph, pw) = plane_dims(p, &format!("predicted depth of frame {f}"))
            .map_err(|e| ctx(e.to_string()))?;
        Ok(resize_plane(p.data(), ph, pw, h, w))
    };
    let mut pt = resized(0)?;
    // A zero marks a pixel without a prediction (a sparse map used as one); the clamp below would
    // silently turn it into 1e-3 m and score that. Observed target pixels need a prediction.
    if let Some(first) = (0..h * w).find(|&i| obs[i] && pt[i] == 0.0) {
        let count = (0..h * w).filter(|&i| obs[i] && pt[i] == 0.0).count();
        return Err(ctx(format!(
            "the predicted depth of the target is 0 (no prediction) at {count} observed pixel(s), \
             the first at row {}, column {} of the {h}x{w} GT grid",
            first / w,
            first % w
        )));
    }
    let mut g_obs: Vec<f32> = (0..h * w).filter(|&i| obs[i]).map(|i| dt[i]).collect();
    let mut p_obs: Vec<f32> = (0..h * w).filter(|&i| obs[i]).map(|i| pt[i]).collect();
    let mg = median_lower(&mut g_obs).ok_or_else(|| {
        ctx(format!(
            "no target GT pixel in ({}, {}) m{}",
            opts.min_depth,
            opts.max_depth,
            if crop.is_some() {
                " inside the crop"
            } else {
                ""
            }
        ))
    })?;
    let mp = median_lower(&mut p_obs).expect("same count as g_obs");
    let s = mg / mp;
    if !(s.is_finite() && s > 0.0) {
        return Err(ctx(format!(
            "median scale {mg} / {mp} of the target prediction is not positive and finite"
        )));
    }
    for v in &mut pt {
        *v = (*v * s).clamp(min_d, max_d);
    }
    let mut out = Vec::with_capacity(frame_ids.len() - 1);
    for &f in &frame_ids[1..] {
        let src = gt
            .source(f)
            .ok_or_else(|| ctx(format!("no ground truth for source frame {f}")))?;
        check_map(&src.depth, &format!("GT depth of frame {f}"), h, w)
            .map_err(|e| ctx(e.to_string()))?;
        if src.flow.shape().iter().rev().take(3).collect::<Vec<_>>() != vec![&2, &w, &h]
            || src.flow.numel() != 2 * h * w
        {
            return Err(ctx(format!(
                "GT flow of frame {f} has shape {:?}, expected [{h}, {w}, 2]",
                src.flow.shape()
            )));
        }
        let trk_gt = track(
            dt,
            src.depth.data(),
            src.flow.data(),
            &src.pose,
            &k_inv,
            h,
            w,
        );
        for (o, &t) in obs.iter_mut().zip(&trk_gt) {
            *o = *o && t < opts.track_threshold;
        }
        let mut ps = resized(f)?;
        for v in &mut ps {
            *v = (*v * s).clamp(min_d, max_d);
        }
        let trk_pr = track(&pt, &ps, src.flow.data(), &src.pose, &k_inv, h, w);
        let mut e: Vec<f64> = (0..h * w)
            .filter(|&i| obs[i])
            .map(|i| (trk_gt[i] - trk_pr[i]).abs())
            .collect();
        // obs implies D_t > min_depth > 0, so the ratio is finite.
        let mut e_rel: Vec<f64> = (0..h * w)
            .filter(|&i| obs[i])
            .map(|i| (trk_gt[i] - trk_pr[i]).abs() / dt[i] as f64)
            .collect();
        let n_obs = e.len();
        let too_few = || {
            ctx(format!(
                "source frame {f}: only {n_obs} observed pixels left after the {} m track threshold (--track-threshold)",
                opts.track_threshold
            ))
        };
        let (abs, sq, rmse) = pair_errors(&mut e, opts.keep_ratio).ok_or_else(too_few)?;
        let (rel_abs, _, _) = pair_errors(&mut e_rel, opts.keep_ratio).ok_or_else(too_few)?;
        out.push(TcmPairError {
            snippet,
            offset: f,
            abs,
            sq,
            rmse,
            rel_abs,
            n_obs,
            scale: s as f64,
        });
    }
    Ok(out)
}

/// TCM over snippets: `gts[i]` against `preds[i]`, `k`-frame snippets, in parallel over snippets
/// (pairs keep snippet order; the means are summed in order, independent of the thread count).
pub fn evaluate_tcm(
    gts: &[TcmGroundTruth],
    preds: &[SnippetDepths],
    k: usize,
    opts: &TcmOptions,
) -> Result<TcmReport> {
    let frame_ids = tcm_frame_ids(k)?;
    opts.validate()?;
    if gts.len() != preds.len() {
        return Err(Error::Data(format!(
            "evaluate_tcm: {} GT snippets but {} predicted snippets",
            gts.len(),
            preds.len()
        )));
    }
    if gts.is_empty() {
        return Err(Error::Data("evaluate_tcm: no snippets".into()));
    }
    let per: Vec<Vec<TcmPairError>> = gts
        .par_iter()
        .zip(preds.par_iter())
        .enumerate()
        .map(|(i, (g, p))| tcm_snippet(i, g, p, &frame_ids, opts))
        .collect::<Result<_>>()?;
    let pairs: Vec<TcmPairError> = per.into_iter().flatten().collect();
    let n = pairs.len() as f64;
    let mean = |f: fn(&TcmPairError) -> f64| pairs.iter().map(f).sum::<f64>() / n;
    Ok(TcmReport {
        k,
        n_snippets: gts.len(),
        abs: mean(|p| p.abs),
        sq: mean(|p| p.sq),
        rmse: mean(|p| p.rmse),
        rel_abs: mean(|p| p.rel_abs),
        frame_ids,
        options: opts.clone(),
        pairs,
    })
}

// ------------------------------------------------------------------------------------ generator

/// One frame for the ground-truth generator.
#[derive(Clone, Debug)]
pub struct TcmFrame {
    /// GT depth on this frame's pixel grid, `[H, W]`, metres, 0 = no measurement (sparse LiDAR
    /// projected with `generate_depth_map`, or a dense/rendered depth map)
    pub depth: Tensor,
    /// camera-to-world pose (KITTI odometry `poses/XX.txt` rows as 4×4)
    pub cam_to_world: Matrix4<f64>,
}

/// How [`generate_tcm_gt`] turns a source frame's depth into the dense `depth[f]`.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub enum Densify {
    /// Use the depth as given (already dense, e.g. rendered or the KITTI depth-completion maps).
    None,
    /// Fill holes with [`densify_depth`] up to this Chebyshev radius (pixels).
    Idw {
        /// largest search radius in pixels
        max_radius: usize,
    },
}

/// `T_{t→s} = P_s⁻¹ · P_t` for camera-to-world poses `P` (spec §6.5). Errors if `P_s` is singular.
///
/// KITTI odometry poses are those of camera 0; whether the authors conjugated them to the colour
/// camera 2 is unknown (spec §6.5): pass conjugated poses (`E·P·E⁻¹`) if you want that.
pub fn relative_pose(
    cam_to_world_target: &Matrix4<f64>,
    cam_to_world_source: &Matrix4<f64>,
) -> Result<Matrix4<f64>> {
    let inv = cam_to_world_source
        .try_inverse()
        .ok_or_else(|| Error::Data("relative_pose: source pose is singular".into()))?;
    Ok(inv * cam_to_world_target)
}

/// Target→source flow of spec §7.2.1 as a `[H, W, 2]` sampling grid: for each target pixel
/// p = (u, v) with depth d > 0, `X = T·(d·K⁻¹(u, v, 1))`, `(x, y) = (K·X)_{xy} / X_z`, stored as
/// `((2x + 1)/W − 1, (2y + 1)/H − 1)` (`align_corners=False`, matching how [`track`] samples it).
/// Pixels without depth get their own location (the identity grid; they never enter the
/// observation mask); points with `X_z ≤ 0` get [`OUTSIDE_GRID`].
pub fn flow_target_to_source(
    depth_target: &Tensor,
    t_target_to_source: &Matrix4<f64>,
    intrinsics: &Matrix3<f64>,
) -> Result<Tensor> {
    let (h, w) = plane_dims(depth_target, "target depth")?;
    let k_inv = intrinsics
        .try_inverse()
        .ok_or_else(|| Error::Data("flow_target_to_source: intrinsics are singular".into()))?;
    let d = depth_target.data();
    let t = t_target_to_source;
    let norm = |x: f64, n: usize| ((2.0 * x + 1.0) / n as f64 - 1.0) as f32;
    let mut out = vec![0.0f32; h * w * 2];
    out.par_chunks_mut(2 * w).enumerate().for_each(|(v, row)| {
        for u in 0..w {
            let dep = d[v * w + u] as f64;
            let (x, y) = if dep > 0.0 && dep.is_finite() {
                let p = k_inv * Vector3::new(u as f64, v as f64, 1.0) * dep;
                let q = t * Vector4::new(p.x, p.y, p.z, 1.0);
                if q.z > 0.0 {
                    let pix = intrinsics * Vector3::new(q.x, q.y, q.z);
                    (norm(pix.x / pix.z, w), norm(pix.y / pix.z, h))
                } else {
                    (OUTSIDE_GRID, OUTSIDE_GRID)
                }
            } else {
                (norm(u as f64, w), norm(v as f64, h))
            };
            row[2 * u] = x;
            row[2 * u + 1] = y;
        }
    });
    Ok(Tensor::from_vec(&[h, w, 2], out))
}

/// Hole filling for sparse depth (our choice; the authors' densification is unknown).
///
/// Measured pixels (finite, > 0) are kept unchanged. Every other pixel p looks at square rings of
/// Chebyshev radius r = 1, 2, …, `max_radius` around it and stops at the first r at which the
/// window `[p − r, p + r]²` contains at least one measurement; its value is then the
/// inverse-squared-distance weighted mean `Σ d_q/‖p−q‖² / Σ 1/‖p−q‖²` over all measurements q in
/// that window. Pixels with no measurement within `max_radius` stay 0. This blurs depth edges
/// (foreground and background mix in the holes next to them); the TCM's 0.3 m track threshold
/// removes the tracks it spoils.
pub fn densify_depth(depth: &Tensor, max_radius: usize) -> Result<Tensor> {
    let (h, w) = plane_dims(depth, "depth to densify")?;
    let d = depth.data();
    let valid = |v: f32| v > 0.0 && v.is_finite();
    let mut out = d.to_vec();
    let r_max = max_radius as i64;
    out.par_chunks_mut(w).enumerate().for_each(|(y, row)| {
        for (x, o) in row.iter_mut().enumerate() {
            if valid(d[y * w + x]) {
                continue;
            }
            let (mut sw, mut swd) = (0.0f64, 0.0f64);
            for r in 1..=r_max {
                for dy in -r..=r {
                    let yy = y as i64 + dy;
                    if yy < 0 || yy >= h as i64 {
                        continue;
                    }
                    let step = if dy.abs() == r { 1 } else { 2 * r };
                    let mut dx = -r;
                    while dx <= r {
                        let xx = x as i64 + dx;
                        if xx >= 0 && xx < w as i64 {
                            let v = d[yy as usize * w + xx as usize];
                            if valid(v) {
                                let wt = 1.0 / (dx * dx + dy * dy) as f64;
                                sw += wt;
                                swd += wt * v as f64;
                            }
                        }
                        dx += step;
                    }
                }
                if sw > 0.0 {
                    break;
                }
            }
            if sw > 0.0 {
                *o = (swd / sw) as f32;
            }
        }
    });
    Ok(Tensor::from_vec(&[h, w], out))
}

/// Our TCM ground-truth generator (spec §7.2.1; not the authors' files, which were never
/// explained). For a target frame and its sources `(offset, frame)`, all with the same `H × W`
/// and the same `intrinsics` (pixels):
///
/// * `target_depth` = the target's depth **unchanged** (sparse LiDAR stays sparse);
/// * `depth[f]` = the source's depth, densified as `densify` says ([`densify_depth`] or as is);
/// * `pose[f]` = `T_{0→f}` = [`relative_pose`]`(P_0, P_f)` from the camera-to-world poses;
/// * `flow[f]` = [`flow_target_to_source`]`(target depth, T_{0→f}, K)` — the rigid-scene flow
///   induced by the target's *GT* depth (so moving objects produce a large GT track and leave the
///   mask through the 0.3 m threshold, as the reference intends).
pub fn generate_tcm_gt(
    target: &TcmFrame,
    sources: &[(i32, &TcmFrame)],
    intrinsics: &Matrix3<f64>,
    densify: Densify,
) -> Result<TcmGroundTruth> {
    let (h, w) = plane_dims(&target.depth, "target depth")?;
    let mut out = Vec::with_capacity(sources.len());
    for &(f, src) in sources {
        if f == 0 {
            return Err(Error::Config(
                "generate_tcm_gt: source offset 0 is the target".into(),
            ));
        }
        check_map(&src.depth, &format!("depth of source frame {f}"), h, w)?;
        let pose = relative_pose(&target.cam_to_world, &src.cam_to_world)?;
        let depth = match densify {
            Densify::None => src.depth.reshape(&[h, w]),
            Densify::Idw { max_radius } => densify_depth(&src.depth, max_radius)?,
        };
        let flow = flow_target_to_source(&target.depth, &pose, intrinsics)?;
        out.push(TcmSource {
            offset: f,
            depth,
            pose,
            flow,
        });
    }
    Ok(TcmGroundTruth {
        intrinsics: *intrinsics,
        target_depth: target.depth.reshape(&[h, w]),
        sources: out,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn k_small(w: usize, h: usize) -> Matrix3<f64> {
        Matrix3::new(
            0.58 * w as f64,
            0.0,
            0.5 * w as f64,
            0.0,
            1.92 * h as f64,
            0.5 * h as f64,
            0.0,
            0.0,
            1.0,
        )
    }

    fn translation(x: f64, y: f64, z: f64) -> Matrix4<f64> {
        let mut m = Matrix4::identity();
        m[(0, 3)] = x;
        m[(1, 3)] = y;
        m[(2, 3)] = z;
        m
    }

    /// A fronto-parallel wall at world depth `z_wall`, camera moving forward 0.5 m per frame.
    fn wall_frame(f: i32, h: usize, w: usize, z_wall: f32) -> TcmFrame {
        let z = z_wall - 0.5 * f as f32;
        TcmFrame {
            depth: Tensor::full(&[h, w], z),
            cam_to_world: translation(0.0, 0.0, 0.5 * f as f64),
        }
    }

    #[test]
    fn frame_ids_order() {
        assert_eq!(tcm_frame_ids(3).unwrap(), vec![0, -1, 1]);
        assert_eq!(tcm_frame_ids(5).unwrap(), vec![0, -1, 1, -2, 2]);
        assert_eq!(tcm_frame_ids(7).unwrap(), vec![0, -1, 1, -2, 2, -3, 3]);
        assert!(tcm_frame_ids(4).is_err());
    }

    #[test]
    fn pair_errors_by_hand() {
        // e = 0..10 (n = 10): m = 8, thr = 7; abs = mean(0..7) = 3; sq = mean(0²..7²) = 140/8.
        let mut e: Vec<f64> = (0..10).rev().map(|v| v as f64).collect();
        let (a, s, r) = pair_errors(&mut e, 0.8).unwrap();
        assert_eq!(a, 3.0);
        assert_eq!(s, 140.0 / 8.0);
        assert_eq!(r, (140.0f64 / 8.0).sqrt());
        // all equal: abs falls back to thr
        let (a, s, _) = pair_errors(&mut [0.0; 5], 0.8).unwrap();
        assert_eq!((a, s), (0.0, 0.0));
        assert!(pair_errors(&mut [1.0], 0.8).is_none());
    }

    #[test]
    fn sample_zeros_conventions() {
        // 1×2 map [1, 3]: pixel centres at gx = −0.5 and 0.5; gx = 0 is halfway; gx = −1 is the
        // left edge, half of it outside (zeros) → 0.5.
        let m = [1.0f32, 3.0];
        assert!((sample_zeros(&m, 1, 2, -0.5, 0.0) - 1.0).abs() < 1e-12);
        assert!((sample_zeros(&m, 1, 2, 0.0, 0.0) - 2.0).abs() < 1e-12);
        assert!((sample_zeros(&m, 1, 2, -1.0, 0.0) - 0.5).abs() < 1e-12);
        assert_eq!(sample_zeros(&m, 1, 2, OUTSIDE_GRID as f64, 0.0), 0.0);
        assert_eq!(sample_zeros(&m, 1, 2, f64::NAN, 0.0), 0.0);
    }

    #[test]
    fn identity_flow_round_trips() {
        let (h, w) = (6, 8);
        let d = Tensor::full(&[h, w], 2.0);
        let k = k_small(w, h);
        let g = flow_target_to_source(&d, &Matrix4::identity(), &k).unwrap();
        // sampling a map at its own identity flow returns it exactly
        let src: Vec<f32> = (0..h * w).map(|i| i as f32).collect();
        for i in 0..h * w {
            let v = sample_zeros(
                &src,
                h,
                w,
                g.data()[2 * i] as f64,
                g.data()[2 * i + 1] as f64,
            );
            assert!((v - i as f64).abs() < 1e-4, "{i}: {v}");
        }
    }

    #[test]
    fn wall_gt_tracks_are_zero_and_gt_as_prediction_gives_zero() {
        let (h, w) = (24, 40);
        let k = k_small(w, h);
        let frames: Vec<TcmFrame> = (-3..=3).map(|f| wall_frame(f, h, w, 10.0)).collect();
        let srcs: Vec<(i32, &TcmFrame)> = [-1, 1, -2, 2, -3, 3]
            .iter()
            .map(|&f| (f, &frames[(f + 3) as usize]))
            .collect();
        let gt = generate_tcm_gt(&frames[3], &srcs, &k, Densify::None).unwrap();
        // GT track on a static wall: the forward-moving camera sees it closer; interior pixels
        // project inside the source and must match to rounding.
        let s = gt.source(1).unwrap();
        let trk = track(
            gt.target_depth.data(),
            s.depth.data(),
            s.flow.data(),
            &s.pose,
            &k.try_inverse().unwrap(),
            h,
            w,
        );
        assert!(trk[12 * w + 20] < 1e-5, "{}", trk[12 * w + 20]);
        let pred: SnippetDepths = (-3..=3)
            .map(|f| (f, frames[(f + 3) as usize].depth.clone()))
            .collect();
        let opts = TcmOptions {
            garg_crop: false,
            ..Default::default()
        };
        for k_frames in [3, 5, 7] {
            let rep = evaluate_tcm(
                std::slice::from_ref(&gt),
                std::slice::from_ref(&pred),
                k_frames,
                &opts,
            )
            .unwrap();
            assert_eq!(rep.pairs.len(), k_frames - 1);
            assert_eq!(rep.per_snippet().len(), 1);
            assert!(
                rep.abs < 1e-9 && rep.sq < 1e-12 && rep.rmse < 1e-6,
                "{rep:?}"
            );
        }
    }

    #[test]
    fn errors_name_the_value() {
        let (h, w) = (4, 5);
        let k = k_small(w, h);
        let f0 = wall_frame(0, h, w, 10.0);
        let f1 = wall_frame(1, h, w, 10.0);
        let gt = generate_tcm_gt(&f0, &[(-1, &f1), (1, &f1)], &k, Densify::None).unwrap();
        let opts = TcmOptions {
            garg_crop: false,
            ..Default::default()
        };
        let mut pred = SnippetDepths::new();
        pred.insert(0, f0.depth.clone());
        let e = evaluate_tcm(
            std::slice::from_ref(&gt),
            std::slice::from_ref(&pred),
            3,
            &opts,
        )
        .unwrap_err();
        assert!(e.to_string().contains("frame -1"), "{e}");
        let e = evaluate_tcm(
            std::slice::from_ref(&gt),
            std::slice::from_ref(&pred),
            5,
            &opts,
        )
        .unwrap_err();
        assert!(e.to_string().contains("frame -1"), "{e}");
        let bad = TcmOptions {
            keep_ratio: 1.5,
            ..opts.clone()
        };
        let e = evaluate_tcm(
            std::slice::from_ref(&gt),
            std::slice::from_ref(&pred),
            3,
            &bad,
        )
        .unwrap_err();
        assert!(e.to_string().contains("keep_ratio = 1.5"), "{e}");
        let e = evaluate_tcm(&[gt], &[], 3, &opts).unwrap_err();
        assert!(e.to_string().contains("0 predicted"), "{e}");
        let big = TcmFrame {
            depth: Tensor::zeros(&[h + 1, w]),
            cam_to_world: Matrix4::identity(),
        };
        let e = generate_tcm_gt(&f0, &[(1, &big)], &k, Densify::None).unwrap_err();
        assert!(e.to_string().contains("source frame 1"), "{e}");
    }

    #[test]
    fn densify_by_hand() {
        // 1×5 row [2, 0, 0, 0, 6]: x=1 → r=1 finds 2 only; x=2 → r=2 finds both at distance 2 → 4.
        let d = Tensor::from_vec(&[1, 5], vec![2.0, 0.0, 0.0, 0.0, 6.0]);
        let o = densify_depth(&d, 3).unwrap();
        assert_eq!(o.data(), &[2.0, 2.0, 4.0, 6.0, 6.0]);
        let o = densify_depth(&d, 1).unwrap();
        assert_eq!(o.data(), &[2.0, 2.0, 0.0, 6.0, 6.0]);
        // 3×3 with one value in the corner → all filled with it
        let mut v = vec![0.0; 9];
        v[0] = 5.0;
        let o = densify_depth(&Tensor::from_vec(&[3, 3], v), 2).unwrap();
        assert!(o.data().iter().all(|&x| x == 5.0));
    }

    #[test]
    fn relative_pose_convention() {
        // camera 1 is 1 m ahead (+z) of camera 0: a point 5 m ahead of camera 0 is 4 m ahead of 1.
        let t = relative_pose(&Matrix4::identity(), &translation(0.0, 0.0, 1.0)).unwrap();
        let p = t * Vector4::new(0.0, 0.0, 5.0, 1.0);
        assert!((p.z - 4.0).abs() < 1e-12);
    }
}
