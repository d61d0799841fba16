//! Bilinear grid sampling: `F.grid_sample(input, grid, mode="bilinear", padding_mode, align_corners)`.
//!
//! | | |
//! |---|---|
//! | inputs | image `[N, C, Hi, Wi]`, grid `[N, Ho, Wo, 2]` (last axis = (x, y) in [−1, 1]) |
//! | output | `[N, C, Ho, Wo]` |
//! | forward | `out = Σ_taps w_tap · I[tap]` with the bilinear weights of the unnormalised (and, for `Border`, clamped) coordinate (spec §3.4) |
//! | VJP image | `dI[tap] += w_tap · g` (taps outside the image under `Zeros` get nothing) |
//! | VJP grid | `dgx += m_x · Σ_c g·((I_ne − I_nw)(1 − dy) + (I_se − I_sw)dy)`, `dgy` likewise; `m = (W−1)/2` (align_corners) or `W/2`, times 0 where `Border` clamps (bounds included) |
//! | kinks | integer sample coordinates (the bilinear weights switch cells), the `Border` clamp bounds |
//! | NaN / ∞ | `Border`: NaN → coordinate 0; `Zeros`: NaN/∞ → NaN output; huge finite → 0 (PyTorch CPU) |
//!
//! Both flags are explicit on purpose (spec §3.4 lists which call site uses which). The kernel lives
//! in [`crate::tensor::kernels::grid_sample`].

use num_traits::Float;

use crate::autograd::Op;
use crate::tensor::Tensor;
pub use crate::tensor::kernels::grid_sample::Padding;
use crate::tensor::kernels::grid_sample::{self as k, Dims};

/// The `grid_sample` op.
pub struct GridSample {
    /// Padding rule.
    pub padding: Padding,
    /// `align_corners` flag.
    pub align_corners: bool,
}

/// Checks the shapes and returns the sizes.
///
/// # Panics
/// If `input` is not 4-D, `grid` is not `[N, Ho, Wo, 2]` with the same `N`.
#[track_caller]
pub fn dims(input: &[usize], grid: &[usize]) -> Dims {
    assert!(
        input.len() == 4 && grid.len() == 4 && grid[3] == 2 && grid[0] == input[0],
        "grid_sample: input {input:?} must be [N, C, H, W] and grid {grid:?} [N, Ho, Wo, 2] with the same N"
    );
    assert!(
        input[2] > 0 && input[3] > 0,
        "grid_sample: input {input:?} has an empty plane"
    );
    Dims {
        n: input[0],
        c: input[1],
        hi: input[2],
        wi: input[3],
        ho: grid[1],
        wo: grid[2],
    }
}

impl Op for GridSample {
    fn name(&self) -> &'static str {
        "grid_sample"
    }
    #[track_caller]
    fn forward(&mut self, x: &[&Tensor]) -> Tensor {
        let d = dims(x[0].shape(), x[1].shape());
        let out = k::forward(
            &d,
            x[0].data(),
            x[1].data(),
            self.padding,
            self.align_corners,
        );
        Tensor::from_vec(&[d.n, d.c, d.ho, d.wo], out)
    }
    fn backward(&self, x: &[&Tensor], _y: &Tensor, g: &Tensor, dx: &mut [Option<&mut Tensor>]) {
        let d = dims(x[0].shape(), x[1].shape());
        let (a, b) = dx.split_at_mut(1);
        k::backward(
            &d,
            x[0].data(),
            x[1].data(),
            g.data(),
            self.padding,
            self.align_corners,
            a[0].as_deref_mut().map(|t| t.data_mut()),
            b[0].as_deref_mut().map(|t| t.data_mut()),
        );
    }
}

/// The simplest definition (the test oracle): per output pixel and channel, the four taps.
/// `input` `[N, C, Hi, Wi]` and `grid` `[N, Ho, Wo, 2]` row-major; returns `[N, C, Ho, Wo]`.
pub fn reference<F: Float>(
    d: &Dims,
    input: &[F],
    grid: &[F],
    padding: Padding,
    align_corners: bool,
) -> Vec<F> {
    let one = F::one();
    let two = one + one;
    let unnorm = |g: F, size: usize| -> F {
        let s = F::from(size).unwrap();
        let x = if align_corners {
            (g + one) / two * (s - one)
        } else {
            ((g + one) * s - one) / two
        };
        match padding {
            Padding::Zeros => x,
            Padding::Border => {
                if x.is_nan() {
                    F::zero()
                } else {
                    x.max(F::zero()).min(s - one)
                }
            }
        }
    };
    let mut out = vec![F::zero(); d.n * d.c * d.ho * d.wo];
    for b in 0..d.n {
        for i in 0..d.ho {
            for j in 0..d.wo {
                let gi = ((b * d.ho + i) * d.wo + j) * 2;
                let x = unnorm(grid[gi], d.wi);
                let y = unnorm(grid[gi + 1], d.hi);
                let (x0, y0) = (x.floor(), y.floor());
                let (dx, dy) = (x - x0, y - y0);
                for c in 0..d.c {
                    let mut acc = F::zero();
                    for (oy, wy) in [(0, one - dy), (1, dy)] {
                        for (ox, wx) in [(0, one - dx), (1, dx)] {
                            let xx = x0 + F::from(ox).unwrap();
                            let yy = y0 + F::from(oy).unwrap();
                            let inside = xx >= F::zero()
                                && yy >= F::zero()
                                && xx < F::from(d.wi).unwrap()
                                && yy < F::from(d.hi).unwrap();
                            let v = if inside {
                                let (xi, yi) = (xx.to_usize().unwrap(), yy.to_usize().unwrap());
                                input[((b * d.c + c) * d.hi + yi) * d.wi + xi]
                            } else {
                                F::zero()
                            };
                            acc = acc + v * wx * wy;
                        }
                    }
                    out[((b * d.c + c) * d.ho + i) * d.wo + j] = acc;
                }
            }
        }
    }
    out
}
