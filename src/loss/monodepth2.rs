//! The Monodepth2 objective, for the baseline that is also TC-Depth's teacher (spec §4.4, §5.5
//! [CODE≠MONODEPTH2]): per scale, the disparity is upsampled to the input size, both sources are
//! warped into the target with the predicted poses, and the loss is the mean over **all** pixels
//! of `min(E_id + noise, E_rep)` (Monodepth2's auto-masking: where not moving explains the target
//! better, the pixel contributes its identity error, which carries no gradient), plus the
//! edge-aware smoothness `smoothness_weight / 2^s`. The total is the mean over the four scales.
//!
//! It shares the photometric error, the minimum over sources, the identity reprojection with its
//! tie noise, the auto-mask and the smoothness with [`full_loss`](super::full_loss); it differs in
//! the photometric mean (over every pixel, not the masked mean of §5.5) and has no cycle,
//! geometric, motion or reference term.

use crate::autograd::Var;
use crate::autograd::ops::grid_sample::Padding;
use crate::error::Result;
use crate::geometry::{backproject, project};
use crate::tensor::Tensor;

use super::automask::{
    TieNoise, add_tie_noise, auto_mask, identity_masked_mean, identity_reprojection,
    min_over_sources,
};
use super::photometric::photometric_error;
use super::smoothness::edge_aware_smoothness;
use super::total::{NUM_FRAMES, NUM_SCALES, SourcePose, check_terms_finite, upsampled_depth};

/// Everything the Monodepth2 objective reads.
pub struct Monodepth2Inputs<'a, 't> {
    /// Raw (un-augmented, possibly flipped) colour of frames [0, −1, +1] at the input resolution,
    /// (B,3,H,W) each.
    pub color: [&'a Tensor; NUM_FRAMES],
    /// The target frame's colour pyramid color(0, s), (B,3,H/2^s,W/2^s), for the smoothness.
    pub target_pyramid: [&'a Tensor; NUM_SCALES],
    /// Scale-0 intrinsics K (B,4,4).
    pub k: &'a Tensor,
    /// Scale-0 inverse intrinsics K⁻¹ (B,4,4).
    pub inv_k: &'a Tensor,
    /// The target's sigmoid disparity per scale, (B,1,H/2^s,W/2^s).
    pub disp: [Var<'t>; NUM_SCALES],
    /// Poses of the sources [−1, +1]; only [`SourcePose::target_to_source`] is read (the baseline
    /// has no cycle image).
    pub poses: [SourcePose<'t>; 2],
}

/// The Monodepth2 objective's options (the trainer fills them from its `TrainOptions`).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Monodepth2Options {
    /// Minimum depth of `disp_to_depth`.
    pub min_depth: f64,
    /// Maximum depth of `disp_to_depth`.
    pub max_depth: f64,
    /// Weight of the smoothness term before its 1/2^s (`disparity_smoothness`).
    pub smoothness_weight: f32,
}

/// The terms of one scale.
pub struct Monodepth2Scale<'t> {
    /// The auto-masked photometric term: mean of `min(E_id + noise, E_rep)`.
    pub photometric: Var<'t>,
    /// The weighted smoothness term `(smoothness_weight / 2^s) · L_s^s`.
    pub smoothness: Var<'t>,
}

/// The whole Monodepth2 objective.
pub struct Monodepth2Loss<'t> {
    /// The mean over scales of photometric + smoothness (the value to differentiate).
    pub total: Var<'t>,
    /// Per-scale terms, s = 0..4.
    pub scales: Vec<Monodepth2Scale<'t>>,
}

impl Monodepth2Loss<'_> {
    /// Every scalar term by name (`photometric/s0`, `smoothness/s0`, …, `loss`), in a fixed order.
    pub fn terms(&self) -> Vec<(String, f32)> {
        let mut v = Vec::new();
        for (s, sc) in self.scales.iter().enumerate() {
            v.push((format!("photometric/s{s}"), sc.photometric.item()));
            v.push((format!("smoothness/s{s}"), sc.smoothness.item()));
        }
        v.push(("loss".to_string(), self.total.item()));
        v
    }

    /// # Errors
    /// [`Error::Numeric`](crate::Error::Numeric) naming the first term that is NaN or infinite.
    pub fn check_finite(&self) -> Result<()> {
        check_terms_finite(&self.terms())
    }
}

/// The Monodepth2 objective (see the module docs). `noise` breaks identity-reprojection ties as
/// in [`full_loss`](super::full_loss).
///
/// # Panics
/// If shapes are inconsistent.
#[track_caller]
pub fn monodepth2_loss<'t>(
    inputs: &Monodepth2Inputs<'_, 't>,
    opt: &Monodepth2Options,
    mut noise: TieNoise<'_>,
) -> Monodepth2Loss<'t> {
    let disp = inputs.disp;
    let tape = disp[0].tape();
    let cs = inputs.color[0].shape().to_vec();
    assert!(
        cs.len() == 4,
        "monodepth2_loss: colour must be (B,3,H,W), got {cs:?}"
    );
    let (h, w) = (cs[2], cs[3]);
    let colors: Vec<Var<'t>> = inputs
        .color
        .iter()
        .map(|c| tape.constant((*c).clone()))
        .collect();
    let target = colors[0];
    let k = tape.constant(inputs.k.clone());
    let inv_k = tape.constant(inputs.inv_k.clone());
    let identity_min = identity_reprojection(&colors);
    let mut total: Option<Var<'t>> = None;
    let mut scales = Vec::with_capacity(NUM_SCALES);
    for (s, &d) in disp.iter().enumerate() {
        let depth = upsampled_depth(d, h, w, opt.min_depth, opt.max_depth);
        let points = backproject(depth, inv_k);
        let reps: Vec<Var<'t>> = (0..2)
            .map(|i| {
                let grid = project(points, k, inputs.poses[i].target_to_source, h, w);
                // §2.10: the colour warp samples with border padding, align_corners = True.
                let pred = colors[i + 1].grid_sample(grid, Padding::Border, true);
                photometric_error(pred, target)
            })
            .collect();
        let rep = min_over_sources(&reps);
        let id = add_tie_noise(&identity_min, &mut noise);
        let mask = auto_mask(&rep.value(), &id);
        let photometric = identity_masked_mean(rep, &id, &mask);
        let img_s = tape.constant(inputs.target_pyramid[s].clone());
        let smoothness =
            edge_aware_smoothness(d, img_s).scale(opt.smoothness_weight / (1u32 << s) as f32);
        let l = photometric + smoothness;
        total = Some(match total {
            None => l,
            Some(t) => t + l,
        });
        scales.push(Monodepth2Scale {
            photometric,
            smoothness,
        });
    }
    Monodepth2Loss {
        total: total.expect("four scales").scale(1.0 / NUM_SCALES as f32),
        scales,
    }
}
