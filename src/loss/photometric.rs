//! The photometric error of §5.3: α·SSIM term + (1 − α)·L1, α = 0.85.

use crate::autograd::Var;

/// α: the weight of the SSIM term.
pub const SSIM_WEIGHT: f32 = 0.85;

/// `compute_reprojection_loss(pred, target)`: `0.85·mean_c SSIM(pred, target) + 0.15·mean_c
/// |target − pred|` → (B,1,H,W), where SSIM is the per-channel `clamp((1 − SSIM)/2, 0, 1)` map on
/// reflection-padded inputs with 3×3 means ([`Var::ssim`]). Gradients flow to both arguments.
///
/// # Panics
/// If the shapes differ or are not (B,C,H,W) with H, W ≥ 2.
#[track_caller]
pub fn photometric_error<'t>(pred: Var<'t>, target: Var<'t>) -> Var<'t> {
    let l1 = (target - pred).abs().mean_axes(&[1], true);
    let ssim = pred.ssim(target).mean_axes(&[1], true);
    ssim.scale(SSIM_WEIGHT) + l1.scale(1.0 - SSIM_WEIGHT)
}
