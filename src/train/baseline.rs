//! The Monodepth2 objective, for the baseline that is also TC-Depth's teacher (spec §4.4):
//! per scale, the disparity is upsampled to the input size, both sources are warped into the
//! target with the predicted poses, and the loss is the mean over pixels of
//! `min(identity error + noise, reprojection error)` (Monodepth2's auto-masking: pixels where not
//! moving explains the target better contribute their identity error, which carries no gradient)
//! plus the edge-aware smoothness `1e-3 / 2^s`. The total is the mean over the 4 scales.

use crate::autograd::Var;
use crate::autograd::ops::grid_sample::Padding;
use crate::geometry::{backproject, disp_to_depth, project};
use crate::loss::{
    TieNoise, add_tie_noise, auto_mask, edge_aware_smoothness, min_over_sources,
    min_over_sources_tensor, photometric_error,
};
use crate::tensor::Tensor;

/// The baseline's loss terms.
pub struct BaselineLoss<'t> {
    /// The value to differentiate.
    pub total: Var<'t>,
    /// Per-scale auto-masked photometric term.
    pub photometric: Vec<Var<'t>>,
    /// Per-scale weighted smoothness term.
    pub smoothness: Vec<Var<'t>>,
}

impl BaselineLoss<'_> {
    /// Every scalar term by name, in a fixed order.
    pub fn terms(&self) -> Vec<(String, f32)> {
        let mut v = Vec::new();
        for (s, (p, m)) in self.photometric.iter().zip(&self.smoothness).enumerate() {
            v.push((format!("photometric/s{s}"), p.item()));
            v.push((format!("smoothness/s{s}"), m.item()));
        }
        v.push(("loss".to_string(), self.total.item()));
        v
    }
}

/// The Monodepth2 loss. `color` are the raw frames [0, −1, +1] (B,3,H,W); `pyramid` the target's
/// colour at each scale; `disp[s]` the target's sigmoid disparity at scale s; `t_0f[i]` the
/// transforms T_{0→f} for f = −1, +1; `k`, `inv_k` the scale-0 intrinsics (B,4,4).
///
/// # Panics
/// If shapes are inconsistent.
#[allow(clippy::too_many_arguments)]
pub fn monodepth2_loss<'t>(
    color: [&Tensor; 3],
    pyramid: [&Tensor; 4],
    disp: [Var<'t>; 4],
    t_0f: [Var<'t>; 2],
    k: &Tensor,
    inv_k: &Tensor,
    min_depth: f64,
    max_depth: f64,
    smoothness_weight: f32,
    mut noise: TieNoise<'_>,
) -> BaselineLoss<'t> {
    let tape = disp[0].tape();
    let cs = color[0].shape().to_vec();
    let (h, w) = (cs[2], cs[3]);
    let colors: Vec<Var<'t>> = color.iter().map(|c| tape.constant((*c).clone())).collect();
    let target = colors[0];
    let (k, inv_k) = (tape.constant(k.clone()), tape.constant(inv_k.clone()));
    let identity: Vec<Tensor> = (1..3)
        .map(|f| photometric_error(colors[f], target).to_tensor())
        .collect();
    let identity_min = min_over_sources_tensor(&identity.iter().collect::<Vec<_>>());
    let mut total: Option<Var<'t>> = None;
    let (mut photometric, mut smoothness) = (Vec::new(), Vec::new());
    for s in 0..4 {
        let d = disp[s];
        let up = if d.shape()[2..] == [h, w] {
            d
        } else {
            d.resize_bilinear(h, w, false)
        };
        let depth = disp_to_depth(up, min_depth, max_depth).1;
        let points = backproject(depth, inv_k);
        let reps: Vec<Var<'t>> = (0..2)
            .map(|i| {
                let grid = project(points, k, t_0f[i], h, w);
                let pred = colors[i + 1].grid_sample(grid, Padding::Border, true);
                photometric_error(pred, target)
            })
            .collect();
        let rep = min_over_sources(&reps);
        let id = add_tie_noise(&identity_min, &mut noise);
        let mask = auto_mask(&rep.value(), &id);
        let id_var = tape.constant(id);
        let photo = Var::where_(&mask, rep, id_var).mean();
        let img_s = tape.constant(pyramid[s].clone());
        let smooth = edge_aware_smoothness(d, img_s).scale(smoothness_weight / (1u32 << s) as f32);
        let l = photo + smooth;
        total = Some(match total {
            None => l,
            Some(t) => t + l,
        });
        photometric.push(photo);
        smoothness.push(smooth);
    }
    BaselineLoss {
        total: total.expect("four scales").scale(0.25),
        photometric,
        smoothness,
    }
}
