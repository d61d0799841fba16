//! The SSIM term of the photometric error (spec §5.3; `layers.SSIM` of Monodepth2 / TC-Depth).
//!
//! `ssim(x, y) = clamp((1 − S)/2, 0, 1)` per pixel and channel of `[N, C, H, W]` inputs, with
//! `S = ((2μxμy + C1)(2σxy + C2)) / ((μx² + μy² + C1)(σx + σy + C2))`, `μ` = 3×3 means of the
//! reflection-padded (pad 1) images, `σx = mean(x²) − μx²`, `σxy = mean(xy) − μxμy`,
//! `C1 = 0.01²`, `C2 = 0.03²`.
//!
//! | | |
//! |---|---|
//! | [`ssim_composite`] | the definition, recorded as `reflection_pad2d`, `avg_pool3x3`, `mul`, `sub`, `affine`, `div`, `clamp` |
//! | `ssim` (op, [`Var::ssim`](crate::Var::ssim)) | the fused kernel ([`crate::tensor::kernels::ssim`]); `tests/ssim.rs` checks value and gradient against the composite |
//! | VJP | hand-derived chain rule through the five pooled means, the pool adjoint and the reflection fold |
//! | kinks | the clamp at 0 and 1 (gradient passed on the closed interval, as PyTorch) |
//! | PyTorch | `SSIM()(x, y)` of `layers.py` |

use num_traits::Float;

use crate::autograd::{Op, Var};
use crate::tensor::Tensor;
use crate::tensor::kernels::ssim as k;

pub use crate::tensor::kernels::ssim::{C1, C2};

/// The fused SSIM op.
pub struct Ssim;

#[track_caller]
fn dims(a: &[usize], b: &[usize]) -> (usize, usize) {
    assert!(
        a == b && a.len() == 4 && a[2] >= 2 && a[3] >= 2,
        "ssim: x {a:?} and y {b:?} must be one [N, C, H, W] shape with H, W ≥ 2"
    );
    (a[2], a[3])
}

impl Op for Ssim {
    fn name(&self) -> &'static str {
        "ssim"
    }
    #[track_caller]
    fn forward(&mut self, x: &[&Tensor]) -> Tensor {
        let (h, w) = dims(x[0].shape(), x[1].shape());
        Tensor::from_vec(x[0].shape(), k::forward(x[0].data(), x[1].data(), h, w))
    }
    fn backward(&self, x: &[&Tensor], _y: &Tensor, g: &Tensor, dx: &mut [Option<&mut Tensor>]) {
        let (h, w) = dims(x[0].shape(), x[1].shape());
        let (a, b) = dx.split_at_mut(1);
        k::backward(
            x[0].data(),
            x[1].data(),
            g.data(),
            h,
            w,
            a[0].as_deref_mut().map(|t| t.data_mut()),
            b[0].as_deref_mut().map(|t| t.data_mut()),
        );
    }
}

/// SSIM composed from checked primitives, op for op as `layers.SSIM.forward`.
///
/// # Panics
/// If `x` and `y` differ in shape or are not `[N, C, H, W]` with `H, W ≥ 2`.
#[track_caller]
pub fn ssim_composite<'t>(x: Var<'t>, y: Var<'t>) -> Var<'t> {
    dims(&x.shape(), &y.shape());
    let x = x.reflection_pad2d(1);
    let y = y.reflection_pad2d(1);
    let mu_x = x.avg_pool3x3();
    let mu_y = y.avg_pool3x3();
    let sigma_x = (x * x).avg_pool3x3() - mu_x * mu_x;
    let sigma_y = (y * y).avg_pool3x3() - mu_y * mu_y;
    let sigma_xy = (x * y).avg_pool3x3() - mu_x * mu_y;
    let n = ((mu_x * 2.0) * mu_y + C1) * (sigma_xy * 2.0 + C2);
    let d = (mu_x * mu_x + mu_y * mu_y + C1) * (sigma_x + sigma_y + C2);
    (n / d).affine(-1.0, 1.0).scale(0.5).clamp(0.0, 1.0)
}

/// Reference SSIM of `[planes, h, w]` buffers (simplest loops, any float type).
pub fn reference<F: Float>(x: &[F], y: &[F], planes: usize, h: usize, w: usize) -> Vec<F> {
    use super::pad::reflect;
    let c1 = F::from(C1).unwrap();
    let c2 = F::from(C2).unwrap();
    let nine = F::from(9.0).unwrap();
    let two = F::from(2.0).unwrap();
    let mut out = vec![F::zero(); planes * h * w];
    for pl in 0..planes {
        for i in 0..h {
            for j in 0..w {
                let (mut sx, mut sy, mut sxx, mut syy, mut sxy) =
                    (F::zero(), F::zero(), F::zero(), F::zero(), F::zero());
                for a in 0..3 {
                    for b in 0..3 {
                        let ii = reflect(i as isize + a as isize - 1, h);
                        let jj = reflect(j as isize + b as isize - 1, w);
                        let (xv, yv) = (x[(pl * h + ii) * w + jj], y[(pl * h + ii) * w + jj]);
                        sx = sx + xv;
                        sy = sy + yv;
                        sxx = sxx + xv * xv;
                        syy = syy + yv * yv;
                        sxy = sxy + xv * yv;
                    }
                }
                let (mx, my) = (sx / nine, sy / nine);
                let sig_x = sxx / nine - mx * mx;
                let sig_y = syy / nine - my * my;
                let sig_xy = sxy / nine - mx * my;
                let n = (two * mx * my + c1) * (two * sig_xy + c2);
                let d = (mx * mx + my * my + c1) * (sig_x + sig_y + c2);
                let v = (F::one() - n / d) / two;
                out[(pl * h + i) * w + j] = v.max(F::zero()).min(F::one());
            }
        }
    }
    out
}
