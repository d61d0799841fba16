//! The geometric (depth) consistency loss (spec §5.8) and its two source-combining masks
//! ([`GeometricMask`], spec §8.3).

use serde::{Deserialize, Serialize};

use super::automask::min_over_sources;
use crate::autograd::Var;
use crate::tensor::Tensor;

/// How the per-source geometric errors G_f are masked and combined (`train --geometric-mask`).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "kebab-case")]
pub enum GeometricMask {
    /// The released code: G = mean_f (G_f · M_cyc,f), the cycle mask M_cyc of §5.7
    /// ([`geometric_loss`]).
    #[default]
    Cycle,
    /// The paper text's M_min (the ablation row "L_geo without M_cycle", spec §8.3): per pixel the
    /// smaller of the two sources' errors, G = min_f G_f, no cycle mask
    /// ([`geometric_loss_min`]; the released code has this as a commented-out line).
    Min,
}

/// `compute_geometric_loss`: `1 − min(D_warp, D_interp) / max(D_warp, D_interp)` per pixel,
/// (B,1,H,W) each. Built like the reference (`cat` + `min`/`max` along the channel axis), so at a
/// tie both the min and the max send their gradient to the first argument, `depth_warped`.
///
/// # Panics
/// If the shapes differ or are not (B,1,H,W).
#[track_caller]
pub fn geometric_error<'t>(depth_warped: Var<'t>, depth_interp: Var<'t>) -> Var<'t> {
    let (a, b) = (depth_warped.shape(), depth_interp.shape());
    assert!(
        a == b && a.len() == 4 && a[1] == 1,
        "geometric_error: depth_warped {a:?} and depth_interp {b:?} must both be (B,1,H,W)"
    );
    let pair = Var::concat(&[depth_warped, depth_interp], 1);
    let (lo, _) = pair.min_axis(1, true);
    let (hi, _) = pair.max_axis(1, true);
    (lo / hi).affine(-1.0, 1.0)
}

/// L_geo of one scale: G_f = error_f · M_cyc,f, G = mean over the sources of G_f, and
/// `weight · mean(G · M_auto)` over all B·H·W pixels (`M_auto` already includes the motion mask
/// in the motion-masking epochs). `errors[k]` pairs with `cycle_masks[k]`.
///
/// # Panics
/// If the lists are empty or of different lengths, or a mask does not broadcast.
#[track_caller]
pub fn geometric_loss<'t>(
    errors: &[Var<'t>],
    cycle_masks: &[&Tensor],
    auto_mask: &Tensor,
    weight: f32,
) -> Var<'t> {
    assert!(
        !errors.is_empty() && errors.len() == cycle_masks.len(),
        "geometric_loss: {} error maps but {} cycle masks",
        errors.len(),
        cycle_masks.len()
    );
    let masked: Vec<Var<'t>> = errors
        .iter()
        .zip(cycle_masks)
        .map(|(e, m)| e.mask_mul(m))
        .collect();
    let g = Var::concat(&masked, 1).mean_axes(&[1], true);
    g.mask_mul(auto_mask).mean().scale(weight)
}

/// L_geo of one scale with the paper text's M_min ([`GeometricMask::Min`]): G = min over the
/// sources of the error maps (the gradient goes to the arg-min source only, first source at a
/// tie), then `weight · mean(G · M_auto)` over all B·H·W pixels, as [`geometric_loss`].
///
/// # Panics
/// If `errors` is empty, their shapes differ, or the mask does not broadcast.
#[track_caller]
pub fn geometric_loss_min<'t>(errors: &[Var<'t>], auto_mask: &Tensor, weight: f32) -> Var<'t> {
    min_over_sources(errors)
        .mask_mul(auto_mask)
        .mean()
        .scale(weight)
}
