//! Resizing: `resize_bilinear` (explicit `align_corners`) and `upsample_nearest2x`.
//!
//! | op | forward | VJP | convention | PyTorch |
//! |---|---|---|---|---|
//! | resize_bilinear | `y[i,j] = Σ_{r∈{r0,r1}, c∈{c0,c1}} w_r(i) w_c(j) x[r,c]`, taps from [`bilinear_taps`] | `dx[r,c] += w_r(i) w_c(j) g[i,j]` (scatter) | `align_corners=False`: `s = max(0, (d+0.5)·in/out − 0.5)`; `True`: `s = d·(in−1)/(out−1)`; `i0 = ⌊s⌋`, `i1 = min(i0+1, in−1)`, `λ = s − i0`. Any scale, up or down (no antialiasing) | `F.interpolate(x, size=(h,w), mode='bilinear', align_corners=…)` |
//! | upsample_nearest2x | `y[2i+a, 2j+b] = x[i,j]` | `dx[i,j] += Σ_{a,b} g[2i+a, 2j+b]` | | `F.interpolate(x, scale_factor=2, mode='nearest')` |
//!
//! Linear in `x`: no kinks. Spec §3.5 (the decoder's "upsample ×2" is bilinear, `align_corners=False`).

use num_traits::Float;

pub use crate::tensor::kernels::resize::bilinear_taps;

use crate::autograd::Op;
use crate::tensor::Tensor;
use crate::tensor::kernels::resize as k;

#[track_caller]
fn nchw(s: &[usize], op: &str) -> (usize, usize, usize) {
    assert!(
        s.len() == 4 && s[2] > 0 && s[3] > 0,
        "{op}: expected a non-empty [N,C,H,W] input, got {s:?}"
    );
    (s[0] * s[1], s[2], s[3])
}

/// The `resize_bilinear` op.
pub struct ResizeBilinear {
    /// Output height.
    pub out_h: usize,
    /// Output width.
    pub out_w: usize,
    /// PyTorch's `align_corners`.
    pub align_corners: bool,
}

impl Op for ResizeBilinear {
    fn name(&self) -> &'static str {
        "resize_bilinear"
    }
    #[track_caller]
    fn forward(&mut self, x: &[&Tensor]) -> Tensor {
        let s = x[0].shape();
        let (planes, h, w) = nchw(s, "resize_bilinear");
        assert!(
            self.out_h > 0 && self.out_w > 0,
            "resize_bilinear: output size {}×{} for input {s:?} must be positive",
            self.out_h,
            self.out_w
        );
        let y = k::bilinear(
            x[0].data(),
            planes,
            (h, w),
            (self.out_h, self.out_w),
            self.align_corners,
        );
        Tensor::from_vec(&[s[0], s[1], self.out_h, self.out_w], y)
    }
    fn backward(&self, x: &[&Tensor], _y: &Tensor, gy: &Tensor, dx: &mut [Option<&mut Tensor>]) {
        if let Some(d) = dx[0].as_deref_mut() {
            let (planes, h, w) = nchw(x[0].shape(), "resize_bilinear");
            k::bilinear_backward(
                gy.data(),
                planes,
                (h, w),
                (self.out_h, self.out_w),
                self.align_corners,
                d.data_mut(),
            );
        }
    }
    fn backward_reads_output(&self) -> bool {
        false
    }
    fn backward_reads_input(&self, _j: usize) -> bool {
        false
    }
}

/// Reference bilinear resize of `planes` planes of `h×w`, generic over the float type (source
/// coordinates computed in `F`).
pub fn resize_bilinear_reference<F: Float>(
    x: &[F],
    planes: usize,
    (h, w): (usize, usize),
    (oh, ow): (usize, usize),
    align_corners: bool,
) -> Vec<F> {
    let src = |d: usize, n_in: usize, n_out: usize| -> (usize, usize, F) {
        let f = |v: usize| F::from(v).unwrap();
        let s = if align_corners {
            if n_out > 1 {
                f(d) * (f(n_in) - F::one()) / (f(n_out) - F::one())
            } else {
                F::zero()
            }
        } else {
            let half = F::from(0.5).unwrap();
            ((f(d) + half) * f(n_in) / f(n_out) - half).max(F::zero())
        };
        let i0 = s.floor().to_usize().unwrap().min(n_in - 1);
        (i0, (i0 + 1).min(n_in - 1), s - f(i0))
    };
    let mut y = Vec::with_capacity(planes * oh * ow);
    for p in 0..planes {
        let at = |r: usize, c: usize| x[(p * h + r) * w + c];
        for i in 0..oh {
            let (r0, r1, ly) = src(i, h, oh);
            for j in 0..ow {
                let (c0, c1, lx) = src(j, w, ow);
                let top = at(r0, c0) * (F::one() - lx) + at(r0, c1) * lx;
                let bot = at(r1, c0) * (F::one() - lx) + at(r1, c1) * lx;
                y.push(top * (F::one() - ly) + bot * ly);
            }
        }
    }
    y
}

/// The `upsample_nearest2x` op.
pub struct UpsampleNearest2x;

impl Op for UpsampleNearest2x {
    fn name(&self) -> &'static str {
        "upsample_nearest2x"
    }
    #[track_caller]
    fn forward(&mut self, x: &[&Tensor]) -> Tensor {
        let s = x[0].shape();
        let (planes, h, w) = nchw(s, "upsample_nearest2x");
        let y = k::nearest2x(x[0].data(), planes, (h, w));
        Tensor::from_vec(&[s[0], s[1], 2 * h, 2 * w], y)
    }
    fn backward(&self, x: &[&Tensor], _y: &Tensor, gy: &Tensor, dx: &mut [Option<&mut Tensor>]) {
        if let Some(d) = dx[0].as_deref_mut() {
            let (_, h, w) = nchw(x[0].shape(), "upsample_nearest2x");
            k::nearest2x_backward(gy.data(), (h, w), d.data_mut());
        }
    }
    fn backward_reads_output(&self) -> bool {
        false
    }
    fn backward_reads_input(&self, _j: usize) -> bool {
        false
    }
}

/// Reference nearest ×2 upsampling of `planes` planes of `h×w`.
pub fn upsample_nearest2x_reference<F: Float>(
    x: &[F],
    planes: usize,
    (h, w): (usize, usize),
) -> Vec<F> {
    let mut y = Vec::with_capacity(planes * 4 * h * w);
    for p in 0..planes {
        for i in 0..2 * h {
            for j in 0..2 * w {
                y.push(x[(p * h + i / 2) * w + j / 2]);
            }
        }
    }
    y
}
