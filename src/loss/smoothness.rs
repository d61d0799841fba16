//! Edge-aware smoothness on mean-normalised disparity (spec §5.9; Monodepth2's `get_smooth_loss`).

use crate::autograd::Var;

/// Added to the per-image mean disparity before normalising.
pub const NORM_EPS: f32 = 1e-7;

/// `get_smooth_loss(disp, img)`: with forward differences along x (W−1 terms) and y (H−1 terms),
/// `mean(|∂x d|·exp(−mean_c|∂x I|)) + mean(|∂y d|·exp(−mean_c|∂y I|))` → scalar.
/// `disp` (B,1,H,W), `img` (B,C,H,W) at the same resolution. Gradients flow to both (in the
/// trainer the image is a constant).
///
/// # Panics
/// If the spatial sizes differ or H, W < 2.
#[track_caller]
pub fn smooth_loss<'t>(disp: Var<'t>, img: Var<'t>) -> Var<'t> {
    let (ds, is) = (disp.shape(), img.shape());
    assert!(
        ds.len() == 4 && is.len() == 4 && ds[0] == is[0] && ds[2..] == is[2..],
        "smooth_loss: disp {ds:?} and img {is:?} must be (B,1,H,W) and (B,C,H,W)"
    );
    let (h, w) = (ds[2], ds[3]);
    assert!(h >= 2 && w >= 2, "smooth_loss: image {h}×{w} too small");
    let dx = |v: Var<'t>| (v.slice(3, 0, w - 1) - v.slice(3, 1, w)).abs();
    let dy = |v: Var<'t>| (v.slice(2, 0, h - 1) - v.slice(2, 1, h)).abs();
    let ix = dx(img).mean_axes(&[1], true).neg().exp();
    let iy = dy(img).mean_axes(&[1], true).neg().exp();
    (dx(disp) * ix).mean() + (dy(disp) * iy).mean()
}

/// `d / (mean_{H,W}(d) + 1e-7)` per image and channel (`disp.mean(2, True).mean(3, True)`).
pub fn normalise_disp<'t>(disp: Var<'t>) -> Var<'t> {
    let mean = disp.mean_axes(&[2], true).mean_axes(&[3], true) + NORM_EPS;
    disp / mean
}

/// The smoothness term of §5.9 before its weight 1e-3/2^s: [`smooth_loss`] of the mean-normalised
/// native-resolution disparity against the colour image at the same scale.
pub fn edge_aware_smoothness<'t>(disp: Var<'t>, img: Var<'t>) -> Var<'t> {
    smooth_loss(normalise_disp(disp), img)
}
