//! The multi-scale TC-Depth objective (spec §5.1–5.11), as `Trainer.generate_images_pred` followed
//! by `Trainer.compute_losses` compute it, for the target frame 0 and the sources f ∈ {−1, +1}.
//!
//! Per scale s (0..4): every frame's disparity is upsampled to the input resolution (bilinear,
//! align_corners = False) and turned into depth; the sources are warped into the target with the
//! scale-0 intrinsics and full-resolution raw images; then the photometric, motion-consistency,
//! geometric and smoothness terms are formed. The total is the mean over scales plus the
//! reference loss. The ablations of spec §8.3 leave terms out: [`LossOptions::geometric_loss`]
//! (L_geo), [`LossOptions::geometric_mask`] (M_cyc or the paper text's M_min),
//! [`LossOptions::motion_masking`] (M_m and L_m), and a network without a reference decoder
//! passes no reference disparities (no L_ref). Every term is returned on its own ([`LossOutput::terms`],
//! [`LossOutput::check_finite`]) so the trainer can name a non-finite one.

use serde::{Deserialize, Serialize};

use crate::autograd::Var;
use crate::autograd::ops::grid_sample::Padding;
use crate::error::{Error, Result};
use crate::geometry::{backproject, depth_warp_points, disp_to_depth, project};
use crate::tensor::Tensor;

use super::Switch;
use super::automask::{
    TieNoise, add_tie_noise, auto_mask, identity_reprojection, mask_and, min_over_sources,
};
use super::cycle::CycleMask;
use super::geometric::{GeometricMask, geometric_error, geometric_loss, geometric_loss_min};
use super::motion::{motion_consistency_loss, motion_mask};
use super::photometric::photometric_error;
use super::reference::reference_loss;
use super::shard::{BatchShard, cycle_mask_sharded, masked_mean_sharded};
use super::smoothness::edge_aware_smoothness;

/// Number of decoder scales (s = 0 full resolution … 3 = 1/8).
pub const NUM_SCALES: usize = 4;
/// Frames in view order [0, −1, +1] (spec §0).
pub const NUM_FRAMES: usize = 3;

/// The objective's options (reference defaults via [`Default`]).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct LossOptions {
    /// Minimum depth of `disp_to_depth` (0.1).
    pub min_depth: f64,
    /// Maximum depth of `disp_to_depth` (100).
    pub max_depth: f64,
    /// Weight of the smoothness term before its 1/2^s (`disparity_smoothness`, 1e-3).
    pub smoothness_weight: f32,
    /// λ_geo (`geo_consistency`, 0.1).
    pub geo_weight: f32,
    /// Fraction of pixels the cycle mask discards (0.3).
    pub cycle_ratio: f32,
    /// Whether the motion mask and motion-consistency loss are active (the reference: epochs
    /// `motion_masking_begin ..= motion_masking_end`, 0..=19). Requires a teacher disparity.
    pub motion_masking: bool,
    /// `align_corners` of the source-depth interpolation. The reference uses `false` although its
    /// grid is normalised for `true` ([BUG] §9.7); `false` reproduces it, `true` is the fix.
    pub depth_interp_align_corners: bool,
    /// Whether L_geo is part of the objective (reference: on).
    #[serde(default)]
    pub geometric_loss: Switch,
    /// How L_geo masks and combines the two sources (reference: the cycle mask).
    #[serde(default)]
    pub geometric_mask: GeometricMask,
}

impl Default for LossOptions {
    fn default() -> Self {
        LossOptions {
            min_depth: 0.1,
            max_depth: 100.0,
            smoothness_weight: 1e-3,
            geo_weight: 0.1,
            cycle_ratio: 0.3,
            motion_masking: true,
            depth_interp_align_corners: false,
            geometric_loss: Switch::On,
            geometric_mask: GeometricMask::Cycle,
        }
    }
}

/// Relative pose of one source frame f.
#[derive(Clone, Copy, Debug)]
pub struct SourcePose<'t> {
    /// T_{0→f} (B,4,4): camera-0 points into camera f (`cam_T_cam(0, f)`).
    pub target_to_source: Var<'t>,
    /// T_{f→0} (B,4,4) (`cam_T_cam(f, 0)`), used by the cycle image only.
    pub source_to_target: Var<'t>,
}

/// Everything the objective reads.
pub struct LossInputs<'a, 't> {
    /// Raw (un-augmented, possibly flipped) colour of frames [0, −1, +1] at the input resolution,
    /// (B,3,H,W) each.
    pub color: [&'a Tensor; NUM_FRAMES],
    /// The target frame's colour pyramid color(0, s), (B,3,H/2^s,W/2^s), for the smoothness.
    pub target_pyramid: [&'a Tensor; NUM_SCALES],
    /// Scale-0 intrinsics K (B,4,4).
    pub k: &'a Tensor,
    /// Scale-0 inverse intrinsics K⁻¹ (B,4,4).
    pub inv_k: &'a Tensor,
    /// Student sigmoid disparities `disp[frame][scale]`, frames [0, −1, +1], (B,1,H/2^s,W/2^s).
    pub disp: [[Var<'t>; NUM_SCALES]; NUM_FRAMES],
    /// The teacher's scale-0 sigmoid disparity of frame 0 (B,1,H,W) (needed when
    /// `motion_masking`; only scale 0 enters the losses, §5.6).
    pub teacher_disp: Option<&'a Tensor>,
    /// Reference-decoder scaled disparities of frames [0, −1, +1], (B,1,H/8,W/8); `None` for a
    /// network without the reference decoder (no spatial attention), which has no L_ref.
    pub ref_disp: Option<[Var<'t>; NUM_FRAMES]>,
    /// Poses of the sources [−1, +1].
    pub poses: [SourcePose<'t>; 2],
}

/// What was computed for one source at one scale (tape values, for logging and parity).
pub struct SourceOutputs<'t> {
    /// The sampling grid of the target pixels in the source (B,H,W,2), normalised for
    /// align_corners = True (`outputs["sample"]` of the reference).
    pub grid: Var<'t>,
    /// Î_f: the source warped into the target (border, align_corners = True).
    pub color_pred: Var<'t>,
    /// D_warp,f: target depth seen from camera f, clamped to [min, max] depth.
    pub depth_warped: Var<'t>,
    /// D_interp,f: source depth sampled at the target's projections, clamped.
    pub depth_interp: Var<'t>,
    /// I_{0→f→0}: the cycle image (computed from detached values; no gradient).
    pub color_back: Var<'t>,
    /// E_cyc,f = E_pe(I_{0→f→0}, I_t) (detached).
    pub cycle_weighting: Tensor,
    /// M_cyc,f and its threshold.
    pub cycle_mask: CycleMask,
}

/// The terms and masks of one scale. Terms are already weighted as they enter the total.
pub struct ScaleLoss<'t> {
    /// D_0^s: the target's upsampled depth.
    pub depth: Var<'t>,
    /// E_rep: the per-pixel minimum reprojection error over the sources (B,1,H,W).
    pub reprojection: Var<'t>,
    /// E_id: the minimum identity reprojection error, tie noise included (B,1,H,W).
    pub identity: Tensor,
    /// L_photo^s (masked mean, auto-mask before the motion mask).
    pub photometric: Var<'t>,
    /// L_m^s (`None` outside the motion-masking epochs).
    pub consistency: Option<Var<'t>>,
    /// λ_geo · L_geo^s (`None` with the geometric loss off).
    pub geometric: Option<Var<'t>>,
    /// (1e-3 / 2^s) · L_s^s.
    pub smoothness: Var<'t>,
    /// Their sum (`loss/<s>` of the reference).
    pub total: Var<'t>,
    /// M_auto before the motion mask.
    pub auto_mask: Tensor,
    /// M_m (`None` outside the motion-masking epochs).
    pub motion_mask: Option<Tensor>,
    /// Sources [−1, +1].
    pub sources: [SourceOutputs<'t>; 2],
}

/// The whole objective.
pub struct LossOutput<'t> {
    /// L: mean over scales + reference loss (the value to differentiate).
    pub total: Var<'t>,
    /// Per-scale terms.
    pub scales: Vec<ScaleLoss<'t>>,
    /// L_ref (`None` without reference disparities).
    pub reference: Option<Var<'t>>,
}

impl LossOutput<'_> {
    /// Every scalar term by name (`photometric/s0`, `consistency/s0`, `geometric/s0`,
    /// `smoothness/s0`, `loss/s0`, …, `reference`, `loss`), in a fixed order.
    pub fn terms(&self) -> Vec<(String, f32)> {
        let mut out = Vec::new();
        for (s, sc) in self.scales.iter().enumerate() {
            out.push((format!("photometric/s{s}"), sc.photometric.item()));
            if let Some(c) = sc.consistency {
                out.push((format!("consistency/s{s}"), c.item()));
            }
            if let Some(g) = sc.geometric {
                out.push((format!("geometric/s{s}"), g.item()));
            }
            out.push((format!("smoothness/s{s}"), sc.smoothness.item()));
            out.push((format!("loss/s{s}"), sc.total.item()));
        }
        if let Some(r) = self.reference {
            out.push(("reference".into(), r.item()));
        }
        out.push(("loss".into(), self.total.item()));
        out
    }

    /// # Errors
    /// [`Error::Numeric`] naming the first term that is NaN or infinite.
    pub fn check_finite(&self) -> Result<()> {
        check_terms_finite(&self.terms())
    }
}

/// [`Error::Numeric`] naming the first of `terms` that is NaN or infinite.
pub(crate) fn check_terms_finite(terms: &[(String, f32)]) -> Result<()> {
    match terms.iter().find(|(_, v)| !v.is_finite()) {
        Some((name, v)) => Err(Error::Numeric(format!("loss term `{name}` is {v}"))),
        None => Ok(()),
    }
}

/// D^s (§5.1): a disparity upsampled to the input's `h`×`w` (bilinear, align_corners = False;
/// unchanged when already there), then turned into depth by `disp_to_depth`.
pub fn upsampled_depth<'t>(
    disp: Var<'t>,
    h: usize,
    w: usize,
    min_depth: f64,
    max_depth: f64,
) -> Var<'t> {
    let up = if disp.shape()[2..] == [h, w] {
        disp
    } else {
        disp.resize_bilinear(h, w, false)
    };
    disp_to_depth(up, min_depth, max_depth).1
}

#[track_caller]
fn check_shape(what: &str, t: &[usize], want: &[usize]) {
    assert!(
        t == want,
        "full_loss: {what} has shape {t:?}, expected {want:?}"
    );
}

/// The TC-Depth objective (see the module docs). `noise` breaks identity-reprojection ties
/// ([`TieNoise::Off`] reproduces the parity vectors; the trainer passes a seeded generator).
///
/// # Panics
/// If shapes are inconsistent, or `motion_masking` is on without a teacher disparity.
#[track_caller]
pub fn full_loss<'t>(
    inputs: &LossInputs<'_, 't>,
    opt: &LossOptions,
    noise: TieNoise<'_>,
) -> LossOutput<'t> {
    full_loss_sharded(inputs, opt, noise, None)
}

/// [`full_loss`] of one rank's shard of a data-parallel global batch ([`super::shard`]: the
/// masked mean divides by the global batch's mask count, the cycle-mask percentile follows the
/// shard's [`BatchStatistics`](super::shard::BatchStatistics)); `None` is [`full_loss`]. Every
/// rank must call it in step.
///
/// # Panics
/// As [`full_loss`].
#[track_caller]
pub fn full_loss_sharded<'t>(
    inputs: &LossInputs<'_, 't>,
    opt: &LossOptions,
    mut noise: TieNoise<'_>,
    shard: Option<&BatchShard>,
) -> LossOutput<'t> {
    let target_t = inputs.color[0];
    let cs = target_t.shape().to_vec();
    assert!(
        cs.len() == 4,
        "full_loss: colour must be (B,3,H,W), got {cs:?}"
    );
    let (b, h, w) = (cs[0], cs[2], cs[3]);
    let tape = inputs.disp[0][0].tape();
    for c in &inputs.color {
        check_shape("a source colour", c.shape(), &cs);
    }
    check_shape("K", inputs.k.shape(), &[b, 4, 4]);
    check_shape("K⁻¹", inputs.inv_k.shape(), &[b, 4, 4]);
    let teacher_depth = if opt.motion_masking {
        let td = inputs
            .teacher_disp
            .expect("full_loss: motion_masking needs teacher_disp");
        let v = tape.constant(td.clone());
        let d = upsampled_depth(v, h, w, opt.min_depth, opt.max_depth).to_tensor();
        check_shape("teacher depth", d.shape(), &[b, 1, h, w]);
        Some(d)
    } else {
        None
    };

    let k = tape.constant(inputs.k.clone());
    let inv_k = tape.constant(inputs.inv_k.clone());
    let color: Vec<Var<'t>> = inputs
        .color
        .iter()
        .map(|c| tape.constant((*c).clone()))
        .collect();
    let target = color[0];

    let identity_min = identity_reprojection(&color);
    let to_depth = |d: Var<'t>| upsampled_depth(d, h, w, opt.min_depth, opt.max_depth);

    let mut scales = Vec::with_capacity(NUM_SCALES);
    let mut total: Option<Var<'t>> = None;
    for s in 0..NUM_SCALES {
        let depth0 = to_depth(inputs.disp[0][s]);
        let points0 = backproject(depth0, inv_k);
        let mut reps = Vec::with_capacity(2);
        let mut geo_errs = Vec::with_capacity(2);
        let mut sources = Vec::with_capacity(2);
        for (i, f) in (1..NUM_FRAMES).enumerate() {
            let pose = inputs.poses[i];
            let depth_f = to_depth(inputs.disp[f][s]);
            let grid = project(points0, k, pose.target_to_source, h, w);
            let color_pred = color[f].grid_sample(grid, Padding::Border, true);
            let depth_warped = depth_warp_points(points0, pose.target_to_source, &[b, 1, h, w])
                .clamp(opt.min_depth as f32, opt.max_depth as f32);
            let depth_interp = depth_f
                .grid_sample(grid, Padding::Zeros, opt.depth_interp_align_corners)
                .clamp(opt.min_depth as f32, opt.max_depth as f32);
            // Cycle image t→f→t from detached values: E_cyc is detached in the reference, so
            // nothing here needs a gradient (and nothing is recorded for backward).
            let points_f = backproject(depth_f.detach(), inv_k);
            let grid_back = project(points_f, k, pose.source_to_target.detach(), h, w);
            let color_0f = target.grid_sample(grid_back, Padding::Border, true);
            let color_back = color_0f.grid_sample(grid.detach(), Padding::Zeros, true);
            let cycle_weighting = photometric_error(color_back, target).to_tensor();
            let cm = cycle_mask_sharded(&cycle_weighting, opt.cycle_ratio, shard);

            reps.push(photometric_error(color_pred, target));
            geo_errs.push(geometric_error(depth_warped, depth_interp));
            sources.push(SourceOutputs {
                grid,
                color_pred,
                depth_warped,
                depth_interp,
                color_back,
                cycle_weighting,
                cycle_mask: cm,
            });
        }
        let rep = min_over_sources(&reps);
        let id = add_tie_noise(&identity_min, &mut noise);
        let am = auto_mask(&rep.value(), &id);
        let photometric = masked_mean_sharded(rep, &am, shard);
        let mut loss = photometric;

        let (consistency, mm, geo_mask) = match &teacher_depth {
            Some(td) => {
                let mm = motion_mask(&depth0.value(), td);
                let c = motion_consistency_loss(depth0, td, &mm);
                loss = loss + c;
                let masked = mask_and(&am, &mm);
                (Some(c), Some(mm), masked)
            }
            None => (None, None, am.clone()),
        };
        let geometric = match (opt.geometric_loss, opt.geometric_mask) {
            (Switch::Off, _) => None,
            (Switch::On, GeometricMask::Cycle) => {
                let cyc: Vec<&Tensor> = sources.iter().map(|so| &so.cycle_mask.mask).collect();
                Some(geometric_loss(&geo_errs, &cyc, &geo_mask, opt.geo_weight))
            }
            (Switch::On, GeometricMask::Min) => {
                Some(geometric_loss_min(&geo_errs, &geo_mask, opt.geo_weight))
            }
        };
        if let Some(g) = geometric {
            loss = loss + g;
        }

        let img_s = tape.constant(inputs.target_pyramid[s].clone());
        let smoothness = edge_aware_smoothness(inputs.disp[0][s], img_s)
            .scale(opt.smoothness_weight)
            .div(tape.constant(Tensor::scalar((1u32 << s) as f32)));
        loss = loss + smoothness;
        total = Some(match total {
            None => loss,
            Some(t) => t + loss,
        });
        let [s_m1, s_p1]: [SourceOutputs<'t>; 2] = match sources.try_into() {
            Ok(a) => a,
            Err(_) => unreachable!("two sources"),
        };
        scales.push(ScaleLoss {
            depth: depth0,
            reprojection: rep,
            identity: id,
            photometric,
            consistency,
            geometric,
            smoothness,
            total: loss,
            auto_mask: am,
            motion_mask: mm,
            sources: [s_m1, s_p1],
        });
    }
    let mean_scales = total
        .expect("at least one scale")
        .div(tape.constant(Tensor::scalar(NUM_SCALES as f32)));

    let reference = inputs.ref_disp.map(|ref_disp| {
        let mut sum: Option<Var<'t>> = None;
        for (r_f, disp_f) in ref_disp.iter().zip(&inputs.disp) {
            let r = reference_loss(*r_f, disp_f[0].detach(), opt.min_depth, opt.max_depth);
            sum = Some(match sum {
                None => r,
                Some(t) => t + r,
            });
        }
        sum.expect("three frames")
            .div(tape.constant(Tensor::scalar(NUM_FRAMES as f32)))
    });
    LossOutput {
        total: match reference {
            Some(r) => mean_scales + r,
            None => mean_scales,
        },
        scales,
        reference,
    }
}
