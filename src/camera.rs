//! Pinhole camera intrinsics — the one [`Intrinsics`] of the crate — and 4×4 camera matrices (K,
//! poses) as tensors (spec §4.2, §6.4). The data sets produce it (calib files, `intrinsics.txt`, camera
//! JSON), the geometry ops consume its `K` / `K⁻¹` tensors, and the checkpoint records it.
//!
//! Convention: the normalised K has `fx/W, fy/H, cx/W, cy/H` and is scaled to a size `W'×H'` by
//! multiplying row 0 by `W'` and row 1 by `H'` — exactly what the reference loader does for every
//! scale (`W // 2^s`, `H // 2^s`). Pixel coordinates are integer (no +0.5, spec §0); the half-pixel
//! correction `(c + 0.5)·s − 0.5` of an exact resize is deliberately *not* applied, to match the
//! reference.
//!
//! # Rounding rule
//!
//! The reference holds K as a float32 numpy array and scales it in place (`K[0, :] *= W`), so its
//! pixel K is `f32(n)·f32(W)` rounded to f32: `0.58·640` is 371.19998, one f32 ulp below
//! `f32(371.2)`. Hence:
//!
//! * the fields are f64, and the only place where f64 becomes f32 before a tensor exists is
//!   [`Intrinsics::from_normalised`] (and [`Intrinsics::pyramid`], which calls it): it scales in
//!   f32 and stores the f32 result, which f64 holds exactly;
//! * everything else (normalising, flipping, the inverse) is f64;
//! * a matrix becomes a tensor by rounding each f64 entry to f32 once ([`matrix_to_tensor`]), which
//!   leaves a K made by `from_normalised` unchanged and rounds `K⁻¹` (computed in f64 from those
//!   values) correctly; the reference's float32 `pinv` agrees with it to ~1e-10.

use nalgebra::Matrix4;

use crate::tensor::Tensor;

/// Pinhole intrinsics in pixels, or in normalised units (`fx/W, fy/H, cx/W, cy/H`) where a
/// function says so.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Intrinsics {
    /// Focal length along x.
    pub fx: f64,
    /// Focal length along y.
    pub fy: f64,
    /// Principal point x.
    pub cx: f64,
    /// Principal point y.
    pub cy: f64,
}

/// Monodepth2's default KITTI K (spec §6.4), normalised by width and height.
pub const KITTI_NORMALISED: Intrinsics = Intrinsics {
    fx: 0.58,
    fy: 1.92,
    cx: 0.5,
    cy: 0.5,
};

impl Intrinsics {
    /// Intrinsics from their four numbers.
    pub fn new(fx: f64, fy: f64, cx: f64, cy: f64) -> Intrinsics {
        Intrinsics { fx, fy, cx, cy }
    }

    /// Pixel intrinsics at `width × height` from a normalised K (row 0 × W, row 1 × H), computed
    /// in f32 as the reference's float32 K is (the module's rounding rule).
    pub fn from_normalised(n: &Intrinsics, width: usize, height: usize) -> Intrinsics {
        let (w, h) = (width as f32, height as f32);
        Intrinsics {
            fx: f64::from(n.fx as f32 * w),
            fy: f64::from(n.fy as f32 * h),
            cx: f64::from(n.cx as f32 * w),
            cy: f64::from(n.cy as f32 * h),
        }
    }

    /// Per-scale pixel intrinsics for a normalised K and training size (W, H): scale `s` uses
    /// `W // 2^s × H // 2^s` (spec §4.2).
    pub fn pyramid(n: &Intrinsics, width: usize, height: usize, scales: usize) -> Vec<Intrinsics> {
        (0..scales)
            .map(|s| Intrinsics::from_normalised(n, width >> s, height >> s))
            .collect()
    }

    /// The focal lengths and principal point of a pixel camera matrix `K` (3×3, row-major
    /// indexing `k[(r, c)]`).
    pub fn from_matrix(k: &nalgebra::Matrix3<f64>) -> Intrinsics {
        Intrinsics {
            fx: k[(0, 0)],
            fy: k[(1, 1)],
            cx: k[(0, 2)],
            cy: k[(1, 2)],
        }
    }

    /// These pixel intrinsics (valid at `width × height`) in normalised form (f64).
    pub fn normalised(&self, width: usize, height: usize) -> Intrinsics {
        Intrinsics {
            fx: self.fx / width as f64,
            fy: self.fy / height as f64,
            cx: self.cx / width as f64,
            cy: self.cy / height as f64,
        }
    }

    /// Normalised intrinsics of the left-right mirrored image (`cx → 1 − cx`; the identity for
    /// KITTI's `cx = 0.5`, so the reference's "intrinsics are not changed" holds there).
    pub fn flipped_normalised(&self) -> Intrinsics {
        Intrinsics {
            cx: 1.0 - self.cx,
            ..*self
        }
    }

    /// Whether every entry agrees with `other`'s within `rel` of `other`'s (at least 1e-3 of
    /// it): the test for "the same camera" when one K was recorded and another given.
    pub fn agrees_with(&self, other: &Intrinsics, rel: f64) -> bool {
        [
            (self.fx, other.fx),
            (self.fy, other.fy),
            (self.cx, other.cx),
            (self.cy, other.cy),
        ]
        .iter()
        .all(|(a, b)| (a - b).abs() <= rel * b.abs().max(1e-3))
    }

    /// The 4×4 K of the reference code: `[[fx,0,cx,0],[0,fy,cy,0],[0,0,1,0],[0,0,0,1]]` (f64).
    pub fn matrix(&self) -> Matrix4<f64> {
        Matrix4::new(
            self.fx, 0.0, self.cx, 0.0, //
            0.0, self.fy, self.cy, 0.0, //
            0.0, 0.0, 1.0, 0.0, //
            0.0, 0.0, 0.0, 1.0,
        )
    }

    /// K⁻¹ (4×4, f64) in closed form: the pseudo-inverse the reference takes, since K is
    /// invertible whenever fx, fy ≠ 0.
    pub fn inverse_matrix(&self) -> Matrix4<f64> {
        let (fx, fy, cx, cy) = (self.fx, self.fy, self.cx, self.cy);
        Matrix4::new(
            1.0 / fx,
            0.0,
            -cx / fx,
            0.0, //
            0.0,
            1.0 / fy,
            -cy / fy,
            0.0, //
            0.0,
            0.0,
            1.0,
            0.0, //
            0.0,
            0.0,
            0.0,
            1.0,
        )
    }

    /// `K` as a `[batch, 4, 4]` f32 tensor.
    pub fn k_tensor(&self, batch: usize) -> Tensor {
        matrix_to_tensor(&self.matrix(), batch)
    }

    /// `K⁻¹` as a `[batch, 4, 4]` f32 tensor.
    pub fn inv_k_tensor(&self, batch: usize) -> Tensor {
        matrix_to_tensor(&self.inverse_matrix(), batch)
    }
}

/// Inverse of a rigid transform `[R t; 0 1]` as `[Rᵀ −Rᵀt; 0 1]` (f64): exact for a rotation,
/// where a general inverse would add rounding. The one f64 rigid inverse of the crate; the
/// tape has its own (`geometry::rigid_inverse`) for poses that carry gradients.
pub fn rigid_inverse(m: &Matrix4<f64>) -> Matrix4<f64> {
    let r = m.fixed_view::<3, 3>(0, 0).transpose();
    let t = -(r * m.fixed_view::<3, 1>(0, 3));
    let mut out = Matrix4::identity();
    out.fixed_view_mut::<3, 3>(0, 0).copy_from(&r);
    out.fixed_view_mut::<3, 1>(0, 3).copy_from(&t);
    out
}

/// A 4×4 f64 matrix (an intrinsic K or a pose) repeated into a `[batch, 4, 4]` f32 tensor, each
/// entry rounded to f32 once.
pub fn matrix_to_tensor(m: &Matrix4<f64>, batch: usize) -> Tensor {
    let mut d = Vec::with_capacity(16 * batch);
    for _ in 0..batch {
        for i in 0..4 {
            for j in 0..4 {
                d.push(m[(i, j)] as f32);
            }
        }
    }
    Tensor::from_vec(&[batch, 4, 4], d)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn kitti_fx_at_640x192_rounds_as_the_float32_reference() {
        let k = Intrinsics::from_normalised(&KITTI_NORMALISED, 640, 192);
        // numpy: np.float32(0.58) * 640 in float32.
        let reference = 0.58f32 * 640.0f32;
        assert_eq!(reference.to_bits(), 371.199_98_f32.to_bits());
        assert_eq!(k.fx, f64::from(reference));
        // Scaling in f64 and rounding afterwards lands one ulp higher: not the reference.
        let f64_then_f32 = (0.58f64 * 640.0) as f32;
        assert_eq!(f64_then_f32.to_bits(), reference.to_bits() + 1);
        let kt = k.k_tensor(2);
        assert_eq!(kt.shape(), &[2, 4, 4]);
        assert_eq!(kt.data()[16].to_bits(), reference.to_bits());
        assert_eq!(kt.data()[5], 1.92f32 * 192.0);
        assert_eq!((kt.data()[2], kt.data()[6]), (320.0, 96.0));
        // K⁻¹ is computed in f64 from those f32 values and rounded once.
        let ik = k.inv_k_tensor(1);
        assert_eq!(ik.data()[0], (1.0 / f64::from(reference)) as f32);
        assert_eq!(ik.data()[2], (-320.0 / f64::from(reference)) as f32);
    }

    #[test]
    fn pyramid_uses_the_floored_sizes() {
        let p = Intrinsics::pyramid(&KITTI_NORMALISED, 640, 192, 4);
        assert_eq!(p.len(), 4);
        assert!((p[3].fx - 46.4).abs() < 1e-4 && (p[3].fy - 46.08).abs() < 1e-4);
        assert_eq!((p[3].cx, p[3].cy), (40.0, 12.0));
        // 100 × 50 at scale 2 is 25 × 12 (not 25 × 12.5).
        let q = Intrinsics::pyramid(&Intrinsics::new(1.0, 1.0, 0.5, 0.5), 100, 50, 3);
        assert_eq!((q[2].cx, q[2].cy), (12.5, 6.0));
        let k = p[0];
        let prod = k.matrix() * k.inverse_matrix();
        assert!((prod - Matrix4::identity()).abs().max() < 1e-12);
    }

    #[test]
    fn normalised_flipped_and_agreement() {
        let k = Intrinsics::new(700.0, 700.0, 320.0, 240.0);
        let n = k.normalised(640, 480);
        assert_eq!((n.fx, n.cx, n.cy), (1.09375, 0.5, 0.5));
        assert_eq!(Intrinsics::from_normalised(&n, 640, 480), k);
        let f = Intrinsics::new(0.5, 1.0, 0.25, 0.5).flipped_normalised();
        assert_eq!(f.cx, 0.75);
        assert!(n.agrees_with(&n.flipped_normalised(), 1e-12));
        assert!(!f.agrees_with(&f.flipped_normalised(), 1e-3));
    }

    #[test]
    fn matrices_become_batched_tensors() {
        let m = Matrix4::from_fn(|i, j| (i * 4 + j) as f64 * 0.5 + 0.1);
        let t = matrix_to_tensor(&m, 3);
        assert_eq!(t.shape(), &[3, 4, 4]);
        assert_eq!(t.data()[32 + 6], (6.0 * 0.5 + 0.1f64) as f32);
    }
}
