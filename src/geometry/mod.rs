//! Camera geometry as tape ops: intrinsics, back-projection, projection, axis-angle → SE(3), depth
//! warping (spec §2.10, §2.11, §3).
//!
//! | function | spec | reference code |
//! |---|---|---|
//! | [`backproject`] | §3.1 | `BackprojectDepth` |
//! | [`project`] | §3.2 | `Project3D` (grid normalised for `align_corners=True`, eps 1e−7) |
//! | [`rot_from_axisangle`], [`transformation_from_parameters`] | §2.10 | same names in `layers.py` |
//! | [`rot_from_axisangle_smooth`], [`PoseRotation`] | §2.10 | — (a rotation gradient at θ = 0) |
//! | [`compose`], [`rigid_inverse`] | — | `torch.matmul`, `[Rᵀ, −Rᵀt]` |
//! | [`depth_warp`] | §3.3 | `DepthWarping` |
//! | [`warp`] | §5.2 | back-project → project → `F.grid_sample` |
//! | [`disp_to_depth`] | §2.11 | `disp_to_depth` |
//!
//! Everything taking a [`Var`] records checked ops, so gradients reach depth, pose parameters,
//! `T` and intrinsics. The intrinsics themselves and their `K` / `K⁻¹` tensors (`K` / `inv_K` of
//! `mono_dataset.py`, per scale) are [`crate::camera::Intrinsics`]; constant camera math uses
//! nalgebra in f64 ([`crate::camera::rigid_inverse`], [`tensor_to_matrix`], [`crate::camera::matrix_to_tensor`]).

use nalgebra::Matrix4;

use crate::autograd::Var;
use crate::autograd::ops::geometry::{
    Backproject, Project, RotFromAxisAngle, RotFromAxisAngleSmooth,
};
pub use crate::autograd::ops::grid_sample::Padding;
use crate::tensor::Tensor;

/// Item `b` of a `[B, 4, 4]` tensor as an f64 matrix (the way back from
/// [`crate::camera::matrix_to_tensor`]).
///
/// # Panics
/// If `t` is not `[B, 4, 4]` with `b < B`.
#[track_caller]
pub fn tensor_to_matrix(t: &Tensor, b: usize) -> Matrix4<f64> {
    let s = t.shape();
    assert!(
        s.len() == 3 && s[1] == 4 && s[2] == 4 && b < s[0],
        "tensor_to_matrix: {s:?} is not [B, 4, 4] with item {b}"
    );
    Matrix4::from_fn(|i, j| t.data()[b * 16 + i * 4 + j] as f64)
}

/// `BackprojectDepth` (spec §3.1): depth `[B,1,H,W]`, `K⁻¹` `[B,4,4]` → camera points
/// `[B,4,H·W]` (homogeneous, last row 1).
///
/// # Panics
/// If the shapes differ from the above.
#[track_caller]
pub fn backproject<'t>(depth: Var<'t>, inv_k: Var<'t>) -> Var<'t> {
    depth.apply(Box::new(Backproject), &[inv_k])
}

/// `Project3D` (spec §3.2): points `[B,4,H·W]`, `K`, `T` `[B,4,4]` → sampling grid
/// `[B,H,W,2]`, normalised for `align_corners=True` (`2u/(W−1) − 1`), `z + 1e−7`, no clamping.
///
/// # Panics
/// If the shapes differ from the above or `H·W` does not match the points.
#[track_caller]
pub fn project<'t>(
    points: Var<'t>,
    k: Var<'t>,
    t: Var<'t>,
    height: usize,
    width: usize,
) -> Var<'t> {
    points.apply(Box::new(Project { height, width }), &[k, t])
}

/// `rot_from_axisangle` (spec §2.10): `[B,1,3]` → `[B,4,4]` (bottom-right 1).
///
/// # Panics
/// If the last axis is not 3.
#[track_caller]
pub fn rot_from_axisangle<'t>(axisangle: Var<'t>) -> Var<'t> {
    axisangle.apply(Box::new(RotFromAxisAngle), &[])
}

/// `R = I + (sin θ/θ)·[v]× + ((1 − cos θ)/θ²)·[v]×²` (the same rotation as
/// [`rot_from_axisangle`]), `[B,1,3]` → `[B,4,4]`, with a Taylor-series branch near `θ = 0` so that
/// its derivative there is the skew-matrix derivative `∂R/∂vₖ = [eₖ]×` instead of the reference's 0.
///
/// # Panics
/// If the last axis is not 3.
#[track_caller]
pub fn rot_from_axisangle_smooth<'t>(axisangle: Var<'t>) -> Var<'t> {
    axisangle.apply(Box::new(RotFromAxisAngleSmooth), &[])
}

/// How the pose decoder's axis-angle becomes a rotation matrix (`train --pose-rotation`).
///
/// Both give the same matrix (to ~1e−7); they differ in the derivative at exactly zero rotation.
/// A pose decoder whose output layer starts at zero (`--pose-init-scale 0`) predicts `v = 0`
/// for every pair; with [`PoseRotation::Reference`] the rotation then receives no gradient, its
/// output rows never leave zero, and the network can only ever translate. [`PoseRotation::Smooth`]
/// has the derivative of `exp([v]×)` there, so the same start learns to turn.
#[derive(
    Clone,
    Copy,
    Debug,
    Default,
    PartialEq,
    Eq,
    serde::Serialize,
    serde::Deserialize,
    clap::ValueEnum,
)]
#[serde(rename_all = "kebab-case")]
pub enum PoseRotation {
    /// The reference's `rot_from_axisangle` (`a = v/(θ + 1e−7)`): parity with the released code;
    /// zero gradient at `θ = 0`.
    #[default]
    Reference,
    /// The series-safe Rodrigues formula (`rot_from_axisangle_smooth`): exact value and
    /// derivative at and near `θ = 0`.
    Smooth,
}

impl PoseRotation {
    /// The rotation `[B,4,4]` of axis-angle vectors `[B,1,3]` in this parameterisation.
    ///
    /// # Panics
    /// If the last axis is not 3.
    #[track_caller]
    pub fn matrix<'t>(self, axisangle: Var<'t>) -> Var<'t> {
        match self {
            PoseRotation::Reference => rot_from_axisangle(axisangle),
            PoseRotation::Smooth => rot_from_axisangle_smooth(axisangle),
        }
    }
}

/// `get_translation_matrix`: `[B,1,3]` (or `[B,3]`) → `[B,4,4]` = `[I t; 0 1]`.
///
/// # Panics
/// If the element count is not a multiple of 3.
#[track_caller]
pub fn translation_matrix<'t>(translation: Var<'t>) -> Var<'t> {
    let n: usize = translation.shape().iter().product();
    assert!(
        n.is_multiple_of(3) && n > 0,
        "translation_matrix: {:?} does not hold 3-vectors",
        translation.shape()
    );
    let b = n / 3;
    let tape = translation.tape();
    let t = translation.reshape(&[b, 3, 1]);
    let mut eye = vec![0.0f32; b * 9];
    for i in 0..b {
        eye[i * 9] = 1.0;
        eye[i * 9 + 4] = 1.0;
        eye[i * 9 + 8] = 1.0;
    }
    let eye = tape.constant(Tensor::from_vec(&[b, 3, 3], eye));
    let top = Var::concat(&[eye, t], 2);
    let mut last = vec![0.0f32; b * 4];
    for i in 0..b {
        last[i * 4 + 3] = 1.0;
    }
    let bottom = tape.constant(Tensor::from_vec(&[b, 1, 4], last));
    Var::concat(&[top, bottom], 1)
}

/// `transformation_from_parameters(axisangle, translation, invert)` (spec §2.10): `T(t)·R`, or
/// with `invert` `Rᵀ·T(−t)` (the exact inverse). Inputs `[B,1,3]`, output `[B,4,4]`; `rotation`
/// chooses how R is formed ([`PoseRotation::Reference`] is the released code's).
///
/// # Panics
/// If the shapes hold different numbers of 3-vectors.
#[track_caller]
pub fn transformation_from_parameters<'t>(
    axisangle: Var<'t>,
    translation: Var<'t>,
    invert: bool,
    rotation: PoseRotation,
) -> Var<'t> {
    let r = rotation.matrix(axisangle);
    if invert {
        let t = translation_matrix(translation.neg());
        r.transpose(1, 2).bmm(t)
    } else {
        translation_matrix(translation).bmm(r)
    }
}

/// `a · b` for `[B,4,4]` transforms (apply `b` first).
#[track_caller]
pub fn compose<'t>(a: Var<'t>, b: Var<'t>) -> Var<'t> {
    a.bmm(b)
}

/// Inverse of rigid `[B,4,4]` transforms, `[Rᵀ −Rᵀt; 0 1]`, differentiable.
///
/// # Panics
/// If `m` is not `[B,4,4]`.
#[track_caller]
pub fn rigid_inverse<'t>(m: Var<'t>) -> Var<'t> {
    let s = m.shape();
    assert!(
        s.len() == 3 && s[1] == 4 && s[2] == 4,
        "rigid_inverse: {s:?} is not [B, 4, 4]"
    );
    let b = s[0];
    let rt = m.slice(1, 0, 3).slice(2, 0, 3).transpose(1, 2);
    let t = m.slice(1, 0, 3).slice(2, 3, 4);
    let nt = rt.bmm(t).neg();
    let top = Var::concat(&[rt, nt], 2);
    let mut last = vec![0.0f32; b * 4];
    for i in 0..b {
        last[i * 4 + 3] = 1.0;
    }
    let bottom = m.tape().constant(Tensor::from_vec(&[b, 1, 4], last));
    Var::concat(&[top, bottom], 1)
}

/// `DepthWarping` (spec §3.3): the z-coordinate of `T · backproject(depth)`, i.e. the target
/// depth seen from the other camera on the target pixel grid, `[B,1,H,W]`. Not clamped.
///
/// # Panics
/// If the shapes differ from those of [`backproject`] / `T` `[B,4,4]`.
#[track_caller]
pub fn depth_warp<'t>(depth: Var<'t>, inv_k: Var<'t>, t: Var<'t>) -> Var<'t> {
    depth_warp_points(backproject(depth, inv_k), t, &depth.shape())
}

/// [`depth_warp`] from already back-projected points `[B,4,H·W]`; `depth_shape` = `[B,1,H,W]`.
#[track_caller]
pub fn depth_warp_points<'t>(points: Var<'t>, t: Var<'t>, depth_shape: &[usize]) -> Var<'t> {
    t.slice(1, 2, 3).bmm(points).reshape(depth_shape)
}

/// View synthesis (spec §5.2): sample `image` `[B,C,Hs,Ws]` at the projections of the target
/// pixels with `depth` `[B,1,H,W]`, `K`, `K⁻¹` and `T` (target camera → source camera). The
/// padding and `align_corners` flags are explicit (the reference uses border/true for colour).
#[allow(clippy::too_many_arguments)]
#[track_caller]
pub fn warp<'t>(
    image: Var<'t>,
    depth: Var<'t>,
    k: Var<'t>,
    inv_k: Var<'t>,
    t: Var<'t>,
    padding: Padding,
    align_corners: bool,
) -> Var<'t> {
    let s = depth.shape();
    let grid = project(backproject(depth, inv_k), k, t, s[2], s[3]);
    image.grid_sample(grid, padding, align_corners)
}

/// `disp_to_depth(disp, min_depth, max_depth)` (spec §2.11): `scaled = 1/max + (1/min − 1/max)·disp`,
/// `depth = 1/scaled`; returns `(scaled_disp, depth)`. The constants are rounded to f32 as
/// PyTorch does with Python scalars.
pub fn disp_to_depth<'t>(disp: Var<'t>, min_depth: f64, max_depth: f64) -> (Var<'t>, Var<'t>) {
    let min_disp = 1.0 / max_depth;
    let max_disp = 1.0 / min_depth;
    let scaled = disp.affine((max_disp - min_disp) as f32, min_disp as f32);
    let one = disp.tape().constant(Tensor::scalar(1.0));
    let depth = one.div(scaled);
    (scaled, depth)
}
