//! Eigen-split depth accuracy (spec §7.1; Monodepth2 / TC-Depth `evaluate_*.py`).
//!
//! Per image:
//! 1. the prediction is a *scaled* disparity at network resolution (the output of
//!    [`disp_to_depth`] with min/max depth 0.1/100, spec §2.11, or an external `--ext-disp` file);
//!    optional flip post-processing ([`post_process_disparity`]) happens on these disparities;
//! 2. it is resized to the ground-truth size with [`resize_bilinear`](crate::metrics::resize_bilinear)
//!    (cv2 INTER_LINEAR semantics) and inverted: `pred = 1 / disp`;
//! 3. mask = `min_depth < gt < max_depth` (1e-3, 80) ∧ the Garg/Eigen crop ([`eigen_crop`]);
//! 4. `pred ← pred · pred_depth_scale_factor`; with median scaling,
//!    `ratio = median(gt[mask]) / median(pred[mask])` (numpy median: mean of the two middle values),
//!    `pred ← pred · ratio`; then `pred ← clamp(pred, min_depth, max_depth)`;
//! 5. [`compute_errors`] on the masked pixels.
//!
//! The mean over images of the per-image errors is the reported result; with median scaling the
//! median of the ratios and the (population) std of `ratios / median` are reported too, as
//! Monodepth2 prints them (`Scaling ratios | med: … | std: …`).
//!
//! Arithmetic: per-pixel values stay in `f32` exactly as numpy computes them (so that threshold
//! decisions — mask, δ-thresholds — are the reference's), while every sum is accumulated in `f64`
//! (numpy sums in float32 pairwise; results agree to ~1e-6 relative).

use std::fmt::Write as _;

use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use crate::error::{Error, Result};
use crate::metrics::resize::resize_plane;
use crate::metrics::{median_numpy, plane_dims};
use crate::tensor::Tensor;

/// Lower depth cap of the Eigen evaluation (`MIN_DEPTH` of evaluate_depth.py), metres.
pub const EIGEN_MIN_DEPTH: f64 = 1e-3;
/// Upper depth cap of the Eigen evaluation (`MAX_DEPTH`), metres.
pub const EIGEN_MAX_DEPTH: f64 = 80.0;
/// `--min_depth` used by [`disp_to_depth`] for network outputs (spec §2.11).
pub const MODEL_MIN_DEPTH: f64 = 0.1;
/// `--max_depth` used by [`disp_to_depth`] for network outputs (spec §2.11).
pub const MODEL_MAX_DEPTH: f64 = 100.0;

/// The seven standard depth errors (Eigen et al. 2014), as Monodepth2's `compute_errors`.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct DepthErrors {
    /// mean |g − p| / g
    pub abs_rel: f64,
    /// mean (g − p)² / g
    pub sq_rel: f64,
    /// √ mean (g − p)²
    pub rmse: f64,
    /// √ mean (ln g − ln p)²
    pub rmse_log: f64,
    /// fraction with max(g/p, p/g) < 1.25
    pub a1: f64,
    /// fraction with max(g/p, p/g) < 1.25²
    pub a2: f64,
    /// fraction with max(g/p, p/g) < 1.25³
    pub a3: f64,
}

impl DepthErrors {
    /// Column names in Monodepth2's order.
    pub const NAMES: [&'static str; 7] =
        ["abs_rel", "sq_rel", "rmse", "rmse_log", "a1", "a2", "a3"];

    /// The values in [`Self::NAMES`] order.
    pub fn to_array(&self) -> [f64; 7] {
        [
            self.abs_rel,
            self.sq_rel,
            self.rmse,
            self.rmse_log,
            self.a1,
            self.a2,
            self.a3,
        ]
    }

    /// Inverse of [`Self::to_array`].
    pub fn from_array(a: [f64; 7]) -> Self {
        DepthErrors {
            abs_rel: a[0],
            sq_rel: a[1],
            rmse: a[2],
            rmse_log: a[3],
            a1: a[4],
            a2: a[5],
            a3: a[6],
        }
    }

    /// Arithmetic mean of each column (the aggregate over images). `None` if `errors` is empty.
    pub fn mean(errors: &[DepthErrors]) -> Option<DepthErrors> {
        if errors.is_empty() {
            return None;
        }
        let mut acc = [0.0f64; 7];
        for e in errors {
            for (a, v) in acc.iter_mut().zip(e.to_array()) {
                *a += v;
            }
        }
        Some(DepthErrors::from_array(
            acc.map(|a| a / errors.len() as f64),
        ))
    }
}

/// Monodepth2's `compute_errors(gt, pred)` on already masked, capped values (metres).
///
/// `abs_rel = mean|g−p|/g`, `sq_rel = mean (g−p)²/g`, `rmse = √mean(g−p)²`,
/// `rmse_log = √mean(ln g − ln p)²`, `a_k = mean[max(g/p, p/g) < 1.25^k]`. The ratio
/// `max(g/p, p/g)` is formed in `f32` like numpy (1.25, 1.25², 1.25³ are exact in `f32`); all
/// other terms in `f64`.
///
/// Errors if the lengths differ, the input is empty, or a value is not strictly positive and finite
/// (the caller's mask and caps guarantee this for the evaluation protocol).
pub fn compute_errors(gt: &[f32], pred: &[f32]) -> Result<DepthErrors> {
    if gt.len() != pred.len() {
        return Err(Error::Data(format!(
            "compute_errors: gt has {} values but pred has {}",
            gt.len(),
            pred.len()
        )));
    }
    if gt.is_empty() {
        return Err(Error::Data(
            "compute_errors: no valid ground-truth pixels".into(),
        ));
    }
    if let Some(i) = (0..gt.len())
        .find(|&i| !(gt[i] > 0.0 && gt[i].is_finite() && pred[i] > 0.0 && pred[i].is_finite()))
    {
        return Err(Error::Data(format!(
            "compute_errors: value {i} is not positive and finite (gt = {}, pred = {})",
            gt[i], pred[i]
        )));
    }
    let mut s = [0.0f64; 4];
    let mut counts = [0usize; 3];
    for (&g32, &p32) in gt.iter().zip(pred) {
        let thresh = (g32 / p32).max(p32 / g32);
        counts[0] += (thresh < 1.25) as usize;
        counts[1] += (thresh < 1.25 * 1.25) as usize;
        counts[2] += (thresh < 1.25 * 1.25 * 1.25) as usize;
        let (g, p) = (g32 as f64, p32 as f64);
        let d = g - p;
        s[0] += d.abs() / g;
        s[1] += d * d / g;
        s[2] += d * d;
        let dl = g.ln() - p.ln();
        s[3] += dl * dl;
    }
    let n = gt.len() as f64;
    Ok(DepthErrors {
        abs_rel: s[0] / n,
        sq_rel: s[1] / n,
        rmse: (s[2] / n).sqrt(),
        rmse_log: (s[3] / n).sqrt(),
        a1: counts[0] as f64 / n,
        a2: counts[1] as f64 / n,
        a3: counts[2] as f64 / n,
    })
}

/// Spec §2.11: maps a sigmoid output σ ∈ [0, 1] to `(scaled_disp, depth)` with
/// `scaled_disp = 1/max_depth + (1/min_depth − 1/max_depth)·σ`, `depth = 1/scaled_disp`.
/// Network outputs use [`MODEL_MIN_DEPTH`], [`MODEL_MAX_DEPTH`] (0.1, 100). Elementwise, any shape.
pub fn disp_to_depth(disp: &Tensor, min_depth: f64, max_depth: f64) -> (Tensor, Tensor) {
    let min_disp = (1.0 / max_depth) as f32;
    let max_disp = (1.0 / min_depth) as f32;
    let scaled = disp.map(|s| min_disp + (max_disp - min_disp) * s);
    let depth = scaled.map(|d| 1.0 / d);
    (scaled, depth)
}

/// Monodepth2's `batch_post_process_disparity(l_disp, r_disp)` (`--post_process`): blends the
/// disparity `l_disp` of the image with `r_disp`, the disparity predicted for the horizontally
/// mirrored image **mirrored back** ([`Tensor::flip_last_axis`]) to the original orientation.
///
/// With `x ∈ [0, 1]` the column position (`linspace(0, 1, W)`, i.e. `c / (W−1)`),
/// `l_mask(c) = 1 − clip(20·(x − 0.05), 0, 1)`, `r_mask(c) = l_mask(W−1−c)`:
/// `out = r_mask·l_disp + l_mask·r_disp + (1 − l_mask − r_mask)·(l_disp + r_disp)/2`.
/// The left 5 % of columns come from `r_disp`, the right 5 % from `l_disp` (the sides where each
/// prediction has no disocclusion artefacts), a 5 % ramp each, the mean elsewhere.
/// Shapes `[.., H, W]`; every leading plane is processed alike.
pub fn post_process_disparity(l_disp: &Tensor, r_disp: &Tensor) -> Result<Tensor> {
    if l_disp.shape() != r_disp.shape() || l_disp.ndim() < 2 {
        return Err(Error::Data(format!(
            "post_process_disparity: l_disp {:?} and r_disp {:?} must have the same [.., H, W] shape",
            l_disp.shape(),
            r_disp.shape()
        )));
    }
    let w = l_disp.dim(l_disp.ndim() - 1);
    let l_mask: Vec<f64> = (0..w)
        .map(|c| {
            let x = if w > 1 {
                c as f64 / (w - 1) as f64
            } else {
                0.0
            };
            1.0 - (20.0 * (x - 0.05)).clamp(0.0, 1.0)
        })
        .collect();
    let out: Vec<f32> = l_disp
        .data()
        .iter()
        .zip(r_disp.data())
        .enumerate()
        .map(|(i, (&l, &r))| {
            let c = i % w;
            let (lm, rm) = (l_mask[c], l_mask[w - 1 - c]);
            let (l, r) = (l as f64, r as f64);
            (rm * l + lm * r + (1.0 - lm - rm) * 0.5 * (l + r)) as f32
        })
        .collect();
    Ok(Tensor::from_vec(l_disp.shape(), out))
}

/// The Garg/Eigen crop of an `h × w` ground-truth map: rows `[r0, r1)`, columns `[c0, c1)`.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct EigenCrop {
    /// first row inside
    pub r0: usize,
    /// one past the last row inside
    pub r1: usize,
    /// first column inside
    pub c0: usize,
    /// one past the last column inside
    pub c1: usize,
}

/// `[0.40810811·h, 0.99189189·h, 0.03594771·w, 0.96405229·w]` computed in f64 and truncated
/// (numpy `astype(np.int32)`); e.g. 375×1242 → rows 153..371, columns 44..1197 (exclusive ends).
pub fn eigen_crop(h: usize, w: usize) -> EigenCrop {
    let t = |f: f64, n: usize| (f * n as f64) as usize;
    EigenCrop {
        r0: t(0.40810811, h),
        r1: t(0.99189189, h),
        c0: t(0.03594771, w),
        c1: t(0.96405229, w),
    }
}

/// Options of the Eigen evaluation. [`Default`] is the spec §7.1 / Monodepth2 setting.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct EigenOptions {
    /// GT pixels must be `> min_depth`; predictions are clamped to it (1e-3).
    pub min_depth: f64,
    /// GT pixels must be `< max_depth`; predictions are clamped to it (80).
    pub max_depth: f64,
    /// Apply the Garg/Eigen crop (`--eval_split eigen`); without it every pixel of the map counts.
    pub garg_crop: bool,
    /// Per-image median scaling (`--disable_median_scaling` turns it off).
    pub median_scaling: bool,
    /// Multiplies the predicted depth before median scaling (`--pred_depth_scale_factor`, 1;
    /// Monodepth2 uses 5.4 for stereo models evaluated without median scaling).
    pub pred_depth_scale_factor: f64,
}

impl EigenOptions {
    /// Errors (naming the field and value) unless `0 < min_depth < max_depth` and
    /// `pred_depth_scale_factor > 0`.
    pub fn validate(&self) -> Result<()> {
        if !(self.min_depth > 0.0 && self.min_depth < self.max_depth) {
            return Err(Error::Config(format!(
                "Eigen options: need 0 < min_depth < max_depth, got min_depth = {}, max_depth = {}",
                self.min_depth, self.max_depth
            )));
        }
        if !(self.pred_depth_scale_factor > 0.0 && self.pred_depth_scale_factor.is_finite()) {
            return Err(Error::Config(format!(
                "Eigen options: pred_depth_scale_factor = {} must be positive",
                self.pred_depth_scale_factor
            )));
        }
        Ok(())
    }
}

impl Default for EigenOptions {
    fn default() -> Self {
        EigenOptions {
            min_depth: EIGEN_MIN_DEPTH,
            max_depth: EIGEN_MAX_DEPTH,
            garg_crop: true,
            median_scaling: true,
            pred_depth_scale_factor: 1.0,
        }
    }
}

/// The result of one image.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ImageEval {
    /// the seven errors of this image
    pub errors: DepthErrors,
    /// `median(gt) / median(pred)` (after `pred_depth_scale_factor`), if median scaling is on
    pub ratio: Option<f64>,
    /// number of pixels inside the mask
    pub n_valid: usize,
    /// the crop used, if any
    pub crop: Option<EigenCrop>,
}

/// Statistics of the median-scaling ratios over the images, as Monodepth2 prints them.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct RatioStats {
    /// numpy median of the per-image ratios
    pub median: f64,
    /// population std (ddof 0) of `ratios / median`
    pub std: f64,
}

/// Everything an evaluation produces: per-image results, their mean, ratio statistics, options.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct EigenReport {
    /// options used
    pub options: EigenOptions,
    /// number of images
    pub n_images: usize,
    /// arithmetic mean of the per-image errors
    pub mean: DepthErrors,
    /// ratio statistics (only with median scaling)
    pub ratio_stats: Option<RatioStats>,
    /// per-image results, in input order
    pub per_image: Vec<ImageEval>,
}

/// Evaluates one image: `gt_depth` (`[H, W]`, metres, 0 = no measurement) against `pred_disp`, a
/// *scaled* disparity at any resolution (`[h, w]`; leading unit axes allowed), following the
/// module-level protocol. Errors name the offending value: mismatched shapes, no valid GT pixel
/// in the mask, non-positive or non-finite predicted disparities inside the mask.
pub fn evaluate_image(
    gt_depth: &Tensor,
    pred_disp: &Tensor,
    opts: &EigenOptions,
) -> Result<ImageEval> {
    opts.validate()?;
    let (h, w) = plane_dims(gt_depth, "gt_depth")?;
    let (ph, pw) = plane_dims(pred_disp, "pred_disp")?;
    let disp = resize_plane(pred_disp.data(), ph, pw, h, w);
    let crop = opts.garg_crop.then(|| eigen_crop(h, w));
    let (min_d, max_d) = (opts.min_depth as f32, opts.max_depth as f32);
    let gtd = gt_depth.data();
    let mut gt_m = Vec::new();
    let mut pred_m = Vec::new();
    let scale = opts.pred_depth_scale_factor as f32;
    for r in 0..h {
        if let Some(c) = crop
            && !(c.r0..c.r1).contains(&r)
        {
            continue;
        }
        let (c0, c1) = crop.map_or((0, w), |c| (c.c0, c.c1.min(w)));
        for c in c0..c1 {
            let g = gtd[r * w + c];
            if g > min_d && g < max_d {
                let d = disp[r * w + c];
                if !(d > 0.0 && d.is_finite()) {
                    return Err(Error::Data(format!(
                        "pred_disp: resized disparity at row {r}, column {c} is {d} (must be positive and finite)"
                    )));
                }
                gt_m.push(g);
                pred_m.push((1.0 / d) * scale);
            }
        }
    }
    if gt_m.is_empty() {
        return Err(Error::Data(format!(
            "gt_depth: no pixel of the {h}x{w} map lies in ({}, {}) m inside the evaluation crop",
            opts.min_depth, opts.max_depth
        )));
    }
    let ratio = if opts.median_scaling {
        let mg = median_numpy(&mut gt_m.clone()).expect("non-empty");
        let mp = median_numpy(&mut pred_m.clone()).expect("non-empty");
        let ratio = mg / mp;
        for p in &mut pred_m {
            *p *= ratio;
        }
        Some(ratio as f64)
    } else {
        None
    };
    for p in &mut pred_m {
        *p = p.clamp(min_d, max_d);
    }
    let errors = compute_errors(&gt_m, &pred_m)?;
    Ok(ImageEval {
        errors,
        ratio,
        n_valid: gt_m.len(),
        crop,
    })
}

/// Evaluates a whole split: `gt_depths[i]` against `pred_disps[i]` (scaled disparities), in
/// parallel over images; results keep the input order and the mean is summed in order, so the
/// output does not depend on the thread count. Errors name the image index.
pub fn evaluate_eigen(
    gt_depths: &[Tensor],
    pred_disps: &[Tensor],
    opts: &EigenOptions,
) -> Result<EigenReport> {
    if gt_depths.len() != pred_disps.len() {
        return Err(Error::Data(format!(
            "evaluate_eigen: {} ground-truth maps but {} predictions",
            gt_depths.len(),
            pred_disps.len()
        )));
    }
    if gt_depths.is_empty() {
        return Err(Error::Data("evaluate_eigen: no images to evaluate".into()));
    }
    let per_image = gt_depths
        .par_iter()
        .zip(pred_disps.par_iter())
        .enumerate()
        .map(|(i, (g, p))| {
            evaluate_image(g, p, opts).map_err(|e| Error::Data(format!("image {i}: {e}")))
        })
        .collect::<Result<Vec<_>>>()?;
    let errs: Vec<DepthErrors> = per_image.iter().map(|r| r.errors).collect();
    let mean = DepthErrors::mean(&errs).expect("non-empty");
    let ratio_stats = if opts.median_scaling {
        let ratios: Vec<f64> = per_image.iter().filter_map(|r| r.ratio).collect();
        Some(ratio_stats(&ratios))
    } else {
        None
    };
    Ok(EigenReport {
        options: opts.clone(),
        n_images: per_image.len(),
        mean,
        ratio_stats,
        per_image,
    })
}

/// numpy `med = np.median(ratios)`, `std = np.std(ratios / med)` (population std).
///
/// # Panics
/// If `ratios` is empty.
pub fn ratio_stats(ratios: &[f64]) -> RatioStats {
    assert!(!ratios.is_empty(), "ratio_stats: no ratios");
    let mut s = ratios.to_vec();
    s.sort_by(f64::total_cmp);
    let n = s.len();
    let median = if n % 2 == 1 {
        s[n / 2]
    } else {
        0.5 * (s[n / 2 - 1] + s[n / 2])
    };
    let scaled: Vec<f64> = ratios.iter().map(|r| r / median).collect();
    let mean = scaled.iter().sum::<f64>() / n as f64;
    let var = scaled.iter().map(|v| (v - mean) * (v - mean)).sum::<f64>() / n as f64;
    RatioStats {
        median,
        std: var.sqrt(),
    }
}

impl EigenReport {
    /// The terminal table, in Monodepth2's layout (plus a header line):
    ///
    /// ```text
    ///  Scaling ratios | med: 2.769 | std: 0.000
    ///
    ///    abs_rel |   sq_rel |     rmse | rmse_log |       a1 |       a2 |       a3 |
    /// &   0.161  &   3.046  & ...
    /// ```
    pub fn table(&self) -> String {
        let mut s = String::new();
        let _ = writeln!(
            s,
            "Eigen depth evaluation: {} images, caps ({}, {}) m, {}, {}",
            self.n_images,
            self.options.min_depth,
            self.options.max_depth,
            if self.options.garg_crop {
                "Garg/Eigen crop"
            } else {
                "no crop"
            },
            if self.options.median_scaling {
                "median scaling"
            } else {
                "no median scaling"
            }
        );
        if let Some(r) = self.ratio_stats {
            let _ = writeln!(
                s,
                " Scaling ratios | med: {:0.3} | std: {:0.3}",
                r.median, r.std
            );
        }
        s.push('\n');
        s.push_str("  ");
        for n in DepthErrors::NAMES {
            let _ = write!(s, "{n:>8} | ");
        }
        s.push('\n');
        for v in self.mean.to_array() {
            let _ = write!(s, "&{v:8.3}  ");
        }
        s.push_str("\\\\\n");
        s
    }

    /// Pretty-printed JSON of the whole report (options, mean, ratio statistics, per image).
    pub fn to_json(&self) -> Result<String> {
        serde_json::to_string_pretty(self)
            .map_err(|e| Error::Data(format!("cannot serialise the Eigen report: {e}")))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn close(a: f64, b: f64, tol: f64) -> bool {
        (a - b).abs() <= tol * b.abs().max(1e-12)
    }

    #[test]
    fn compute_errors_by_hand() {
        // g = [1, 2, 4], p = [2, 2, 5]
        let e = compute_errors(&[1.0, 2.0, 4.0], &[2.0, 2.0, 5.0]).unwrap();
        assert!(close(e.abs_rel, (1.0 + 0.0 + 0.25) / 3.0, 1e-12));
        assert!(close(e.sq_rel, (1.0 + 0.0 + 0.25) / 3.0, 1e-12));
        assert!(close(e.rmse, (2.0f64 / 3.0).sqrt(), 1e-12));
        let l = [2f64.ln(), 0.0, (1.25f64).ln()];
        assert!(close(
            e.rmse_log,
            ((l[0] * l[0] + l[2] * l[2]) / 3.0).sqrt(),
            1e-12
        ));
        // ratios 2, 1, 1.25 → a1: only 1 (1.25 is not < 1.25); a2: 1, 1.25; a3: same
        assert_eq!((e.a1, e.a2, e.a3), (1.0 / 3.0, 2.0 / 3.0, 2.0 / 3.0));
    }

    #[test]
    fn compute_errors_perfect_and_bad_input() {
        let e = compute_errors(&[3.0, 7.5], &[3.0, 7.5]).unwrap();
        assert_eq!(
            e,
            DepthErrors {
                a1: 1.0,
                a2: 1.0,
                a3: 1.0,
                ..Default::default()
            }
        );
        assert!(compute_errors(&[1.0], &[1.0, 2.0]).is_err());
        assert!(compute_errors(&[], &[]).is_err());
        let err = compute_errors(&[1.0, 0.0], &[1.0, 1.0]).unwrap_err();
        assert!(err.to_string().contains("value 1"), "{err}");
    }

    #[test]
    fn crop_matches_spec_examples() {
        assert_eq!(
            eigen_crop(375, 1242),
            EigenCrop {
                r0: 153,
                r1: 371,
                c0: 44,
                c1: 1197
            }
        );
        assert_eq!(
            eigen_crop(376, 1241),
            EigenCrop {
                r0: 153,
                r1: 372,
                c0: 44,
                c1: 1196
            }
        );
    }

    #[test]
    fn disp_to_depth_endpoints() {
        let (s, d) = disp_to_depth(
            &Tensor::from_vec(&[2], vec![0.0, 1.0]),
            MODEL_MIN_DEPTH,
            MODEL_MAX_DEPTH,
        );
        assert!((s.data()[0] - 0.01).abs() < 1e-7 && (s.data()[1] - 10.0).abs() < 1e-5);
        assert!((d.data()[0] - 100.0).abs() < 1e-3 && (d.data()[1] - 0.1).abs() < 1e-6);
    }

    #[test]
    fn post_process_by_hand() {
        // W = 21: x = c/20, l_mask = 1 − clip(c − 1, 0, 1) → 1, 1, 0, …; r_mask mirrored.
        let w = 21;
        let l = Tensor::full(&[1, w], 1.0);
        let r = Tensor::full(&[1, w], 3.0);
        let out = post_process_disparity(&l, &r).unwrap();
        let o = out.data();
        assert_eq!(o[0], 3.0); // left edge from r_disp
        assert_eq!(o[1], 3.0);
        assert_eq!(o[10], 2.0); // mean in the middle
        assert_eq!(o[19], 1.0); // right edge from l_disp
        assert_eq!(o[20], 1.0);
        assert!(post_process_disparity(&l, &Tensor::zeros(&[1, 3])).is_err());
        // identical inputs pass through
        let t = Tensor::from_vec(&[2, 4], (0..8).map(|i| i as f32 + 1.0).collect());
        assert_eq!(post_process_disparity(&t, &t).unwrap(), t);
        let f = t.flip_last_axis();
        assert_eq!(f.data(), &[4.0, 3.0, 2.0, 1.0, 8.0, 7.0, 6.0, 5.0]);
    }

    #[test]
    fn median_scaling_removes_global_scale() {
        // GT 4×6 (no crop), prediction = 2·gt (depth) ⇒ disparity = 1/(2·gt); ratio = 0.5; errors 0.
        let gt: Vec<f32> = (0..24).map(|i| 1.0 + i as f32 * 0.5).collect();
        let disp: Vec<f32> = gt.iter().map(|g| 1.0 / (2.0 * g)).collect();
        let opts = EigenOptions {
            garg_crop: false,
            ..Default::default()
        };
        let r = evaluate_image(
            &Tensor::from_vec(&[4, 6], gt),
            &Tensor::from_vec(&[4, 6], disp),
            &opts,
        )
        .unwrap();
        assert!(close(r.ratio.unwrap(), 0.5, 1e-6));
        assert!(r.errors.abs_rel < 1e-6 && r.errors.a1 == 1.0);
        assert_eq!(r.n_valid, 24);
    }

    #[test]
    fn caps_and_mask() {
        // gt: 0 (invalid), 85 (beyond the cap), 10, 20; pred depth 1000 is clamped to 80.
        let gt = Tensor::from_vec(&[1, 4], vec![0.0, 85.0, 10.0, 20.0]);
        let disp = Tensor::from_vec(&[1, 4], vec![1.0, 1.0, 1.0 / 1000.0, 1.0 / 20.0]);
        let opts = EigenOptions {
            garg_crop: false,
            median_scaling: false,
            ..Default::default()
        };
        let r = evaluate_image(&gt, &disp, &opts).unwrap();
        assert_eq!(r.n_valid, 2);
        assert!(close(r.errors.abs_rel, (70.0 / 10.0) / 2.0, 1e-6));
        assert_eq!(r.ratio, None);
        let bad = EigenOptions {
            pred_depth_scale_factor: 0.0,
            ..opts.clone()
        };
        let e = evaluate_image(&gt, &disp, &bad).unwrap_err();
        assert!(e.to_string().contains("pred_depth_scale_factor = 0"), "{e}");
        let empty = Tensor::zeros(&[1, 4]);
        let e = evaluate_image(&empty, &disp, &opts).unwrap_err();
        assert!(e.to_string().contains("gt_depth"), "{e}");
    }

    #[test]
    fn ratio_stats_like_numpy() {
        // ratios 1, 2, 3, 4 → median 2.5; ratios/med = .4 .8 1.2 1.6, std = sqrt(0.2) ≈ 0.4472
        let r = ratio_stats(&[4.0, 1.0, 3.0, 2.0]);
        assert!(close(r.median, 2.5, 1e-12));
        assert!(close(r.std, 0.2f64.sqrt(), 1e-12));
    }

    #[test]
    fn report_table_and_json() {
        let gt = Tensor::from_vec(&[2, 3], vec![1.0, 2.0, 3.0, 4.0, 5.0, 6.0]);
        let disp = gt.map(|g| 1.0 / (g * 1.1));
        let opts = EigenOptions {
            garg_crop: false,
            ..Default::default()
        };
        let rep = evaluate_eigen(&[gt.clone(), gt.clone()], &[disp.clone(), disp], &opts).unwrap();
        assert_eq!(rep.n_images, 2);
        let t = rep.table();
        assert!(
            t.contains("abs_rel") && t.contains("Scaling ratios | med: 0.909"),
            "{t}"
        );
        let j = rep.to_json().unwrap();
        // serde_json's float parsing is not bit-exact without its float_roundtrip feature.
        let back: EigenReport = serde_json::from_str(&j).unwrap();
        assert_eq!(back.n_images, rep.n_images);
        assert_eq!(back.per_image.len(), 2);
        assert!((back.ratio_stats.unwrap().median - rep.ratio_stats.unwrap().median).abs() < 1e-12);
        assert!(evaluate_eigen(&[gt], &[], &opts).is_err());
    }
}
