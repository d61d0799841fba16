//! The reference-decoder loss (spec §5.10, §9.11).

use crate::autograd::Var;
use crate::geometry::disp_to_depth;

/// `compute_reference_loss` for one frame: `mean |scaled_disp(main_disp) − up(reference_disp)|`
/// with `up` = bilinear (align_corners = False) from the reference's h×w (24×80) to the main
/// disparity's H×W (192×640). `reference_disp` (B,1,h,w) is already a scaled disparity,
/// `main_disp` (B,1,H,W) a sigmoid output (scaled inside by `disp_to_depth`, §2.11). The trainer passes `main_disp.detach()` (only the
/// reference decoder learns from this loss); gradients flow to whatever is not detached.
///
/// # Panics
/// If the inputs are not 4-D with equal batch and channel sizes.
#[track_caller]
pub fn reference_loss<'t>(
    reference_disp: Var<'t>,
    main_disp: Var<'t>,
    min_depth: f64,
    max_depth: f64,
) -> Var<'t> {
    let (r, m) = (reference_disp.shape(), main_disp.shape());
    assert!(
        r.len() == 4 && m.len() == 4 && r[..2] == m[..2],
        "reference_loss: reference_disp {r:?} and main_disp {m:?} must be (B,1,h,w) and (B,1,H,W)"
    );
    let up = reference_disp.resize_bilinear(m[2], m[3], false);
    let (scaled, _) = disp_to_depth(main_disp, min_depth, max_depth);
    (scaled - up).abs().mean()
}
