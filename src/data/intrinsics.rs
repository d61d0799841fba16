//! Camera intrinsics in Monodepth2's normalised form and their scaling to any image size (spec §4.2,
//! §6.4).
//!
//! Convention: the normalised K has `fx/W, fy/H, cx/W, cy/H` and is scaled to a size `W'×H'` by
//! multiplying row 0 by `W'` and row 1 by `H'` — exactly what the reference loader does for every
//! scale (`W // 2^s`, `H // 2^s`). Pixel coordinates are integer (no +0.5, spec §0); the half-pixel
//! correction `(c + 0.5)·s − 0.5` of an exact resize is deliberately *not* applied, to match the
//! reference.

use nalgebra::Matrix4;

use crate::tensor::Tensor;

/// Pinhole intrinsics in pixels (or normalised units when `normalised` is documented).
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Intrinsics {
    pub fx: f64,
    pub fy: f64,
    pub cx: f64,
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
    /// Pixel intrinsics from a normalised K at size `width × height` (row 0 × W, row 1 × H).
    pub fn from_normalised(n: &Intrinsics, width: usize, height: usize) -> Intrinsics {
        Intrinsics {
            fx: n.fx * width as f64,
            fy: n.fy * height as f64,
            cx: n.cx * width as f64,
            cy: n.cy * height as f64,
        }
    }

    /// The focal lengths and principal point of a pixel camera matrix `K` (3×3 or the top-left of
    /// a larger matrix, row-major indexing `k[(r, c)]`).
    pub fn from_matrix(k: &nalgebra::Matrix3<f64>) -> Intrinsics {
        Intrinsics {
            fx: k[(0, 0)],
            fy: k[(1, 1)],
            cx: k[(0, 2)],
            cy: k[(1, 2)],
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

    /// These pixel intrinsics (valid at `width × height`) in normalised form.
    pub fn normalised(&self, width: usize, height: usize) -> Intrinsics {
        Intrinsics {
            fx: self.fx / width as f64,
            fy: self.fy / height as f64,
            cx: self.cx / width as f64,
            cy: self.cy / height as f64,
        }
    }

    /// Pixel intrinsics valid at `from` (W, H) rescaled to an image resized to `to` (W, H).
    pub fn rescaled(&self, from: (usize, usize), to: (usize, usize)) -> Intrinsics {
        Intrinsics::from_normalised(&self.normalised(from.0, from.1), to.0, to.1)
    }

    /// Normalised intrinsics of the left-right mirrored image (`cx → 1 − cx`; the identity for
    /// KITTI's `cx = 0.5`, so the reference's "intrinsics are not changed" holds there).
    pub fn flipped_normalised(&self) -> Intrinsics {
        Intrinsics {
            cx: 1.0 - self.cx,
            ..*self
        }
    }

    /// The same numbers as the geometry module's intrinsics (which own the 4×4 matrices).
    fn geometry(&self) -> crate::geometry::Intrinsics {
        crate::geometry::Intrinsics::new(self.fx, self.fy, self.cx, self.cy)
    }

    /// The 4×4 K of the reference code: `[[fx,0,cx,0],[0,fy,cy,0],[0,0,1,0],[0,0,0,1]]`.
    pub fn matrix4(&self) -> Matrix4<f64> {
        self.geometry().matrix()
    }

    /// K⁻¹ (4×4), computed in closed form (equals the pseudo-inverse the reference uses, since K is
    /// invertible whenever fx, fy ≠ 0).
    pub fn inverse4(&self) -> Matrix4<f64> {
        self.geometry().inverse_matrix()
    }

    /// Per-scale pixel intrinsics for a normalised K and training size (W, H): scale `s` uses
    /// `W // 2^s × H // 2^s` (spec §4.2).
    pub fn pyramid(n: &Intrinsics, width: usize, height: usize, scales: usize) -> Vec<Intrinsics> {
        (0..scales)
            .map(|s| Intrinsics::from_normalised(n, width >> s, height >> s))
            .collect()
    }
}

/// A 4×4 f64 matrix as a `[4, 4]` f32 tensor.
pub fn matrix4_tensor(m: &Matrix4<f64>) -> Tensor {
    let mut d = Vec::with_capacity(16);
    for i in 0..4 {
        for j in 0..4 {
            d.push(m[(i, j)] as f32);
        }
    }
    Tensor::from_vec(&[4, 4], d)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn kitti_default_at_640x192() {
        let k = Intrinsics::from_normalised(&KITTI_NORMALISED, 640, 192);
        assert!((k.fx - 371.2).abs() < 1e-9 && (k.fy - 368.64).abs() < 1e-9);
        assert_eq!((k.cx, k.cy), (320.0, 96.0));
        let p = Intrinsics::pyramid(&KITTI_NORMALISED, 640, 192, 4);
        assert!((p[3].fx - 46.4).abs() < 1e-9 && (p[3].fy - 46.08).abs() < 1e-9);
        let prod = k.matrix4() * k.inverse4();
        assert!((prod - Matrix4::identity()).abs().max() < 1e-12);
    }

    #[test]
    fn rescale_roundtrip() {
        let k = Intrinsics {
            fx: 700.0,
            fy: 700.0,
            cx: 320.0,
            cy: 240.0,
        };
        let r = k.rescaled((640, 480), (320, 96));
        assert_eq!((r.fx, r.fy, r.cx, r.cy), (350.0, 140.0, 160.0, 48.0));
        let back = r.rescaled((320, 96), (640, 480));
        assert!((back.fy - 700.0).abs() < 1e-9);
    }
}
