//! Pooling: `max_pool2d` (square kernel, stride, −∞ padding) and `global_avg_pool`.
//!
//! | op | forward | VJP | kinks / convention | PyTorch |
//! |---|---|---|---|---|
//! | max_pool2d | `y[b,c,i,j] = max_{p,q<k} x[b,c, i·s+p−pad, j·s+q−pad]` (−∞ outside) | `dx[arg] += g` | ties: gradient to the **first** maximum in row-major window order (PyTorch's CPU kernel); NaN wins | `F.max_pool2d(x, k, s, pad)` (dilation 1, ceil_mode False) |
//! | global_avg_pool | `y[b,c,0,0] = mean_{i,j} x[b,c,i,j]` | `dx += g / (H·W)` | | `F.adaptive_avg_pool2d(x, 1)` |

use num_traits::Float;

use crate::autograd::Op;
use crate::tensor::Tensor;
use crate::tensor::kernels::pool::{self as k, PoolGeom};

/// The geometry of a max-pool on an NCHW shape.
///
/// # Panics
/// If the shape is not 4-D or PyTorch would reject the window (zero kernel or stride, padding
/// above half the kernel, window larger than the padded input).
#[track_caller]
pub fn max_pool_geom(s: &[usize], kernel: usize, stride: usize, padding: usize) -> PoolGeom {
    assert!(
        s.len() == 4,
        "max_pool2d: expected an [N,C,H,W] input, got {s:?}"
    );
    PoolGeom::new(s[2], s[3], kernel, stride, padding).unwrap_or_else(|| {
        panic!(
            "max_pool2d: kernel {kernel}, stride {stride}, padding {padding} is invalid for input {s:?} (need kernel, stride > 0, padding ≤ kernel/2, window within the padded input)"
        )
    })
}

/// The `max_pool2d` op. Saves the arg-max indices in forward.
pub struct MaxPool2d {
    /// Kernel size.
    pub kernel: usize,
    /// Stride.
    pub stride: usize,
    /// Padding.
    pub padding: usize,
    /// Arg-max per output element (flat index within its plane), set by forward.
    pub arg: Vec<u32>,
}

impl Op for MaxPool2d {
    fn name(&self) -> &'static str {
        "max_pool2d"
    }
    #[track_caller]
    fn forward(&mut self, x: &[&Tensor]) -> Tensor {
        let s = x[0].shape();
        let g = max_pool_geom(s, self.kernel, self.stride, self.padding);
        let (y, arg) = k::max_pool(&g, x[0].data(), s[0] * s[1]);
        self.arg = arg;
        Tensor::from_vec(&[s[0], s[1], g.oh, g.ow], y)
    }
    fn backward(&self, x: &[&Tensor], _y: &Tensor, gy: &Tensor, dx: &mut [Option<&mut Tensor>]) {
        if let Some(d) = dx[0].as_deref_mut() {
            let g = max_pool_geom(x[0].shape(), self.kernel, self.stride, self.padding);
            k::max_pool_backward(&g, gy.data(), &self.arg, d.data_mut());
        }
    }
    fn backward_reads_output(&self) -> bool {
        false
    }
    fn backward_reads_input(&self, _j: usize) -> bool {
        false
    }
}

/// Reference max-pool on flat NCHW data of shape `s`, generic over the float type.
pub fn max_pool_reference<F: Float>(
    x: &[F],
    s: &[usize],
    kernel: usize,
    stride: usize,
    padding: usize,
) -> Vec<F> {
    let g = max_pool_geom(s, kernel, stride, padding);
    let mut y = Vec::with_capacity(s[0] * s[1] * g.oh * g.ow);
    for plane in 0..s[0] * s[1] {
        for i in 0..g.oh {
            for j in 0..g.ow {
                let mut best = F::neg_infinity();
                for p in 0..kernel {
                    for q in 0..kernel {
                        let (r, c) = (
                            (i * stride + p) as isize - padding as isize,
                            (j * stride + q) as isize - padding as isize,
                        );
                        if r >= 0 && c >= 0 && (r as usize) < g.h && (c as usize) < g.w {
                            let v = x[(plane * g.h + r as usize) * g.w + c as usize];
                            if v > best {
                                best = v;
                            }
                        }
                    }
                }
                y.push(best);
            }
        }
    }
    y
}

/// The `global_avg_pool` op: `[N,C,H,W] → [N,C,1,1]`.
pub struct GlobalAvgPool;

#[track_caller]
fn gap_dims(s: &[usize]) -> (usize, usize) {
    assert!(
        s.len() == 4 && s[2] * s[3] > 0,
        "global_avg_pool: expected a non-empty [N,C,H,W] input, got {s:?}"
    );
    (s[0] * s[1], s[2] * s[3])
}

impl Op for GlobalAvgPool {
    fn name(&self) -> &'static str {
        "global_avg_pool"
    }
    #[track_caller]
    fn forward(&mut self, x: &[&Tensor]) -> Tensor {
        let s = x[0].shape();
        let (_, p) = gap_dims(s);
        Tensor::from_vec(&[s[0], s[1], 1, 1], k::global_avg(x[0].data(), p))
    }
    fn backward(&self, x: &[&Tensor], _y: &Tensor, gy: &Tensor, dx: &mut [Option<&mut Tensor>]) {
        if let Some(d) = dx[0].as_deref_mut() {
            let (_, p) = gap_dims(x[0].shape());
            k::global_avg_backward(gy.data(), p, d.data_mut());
        }
    }
}

/// Reference global average pool over planes of `plane` elements.
pub fn global_avg_pool_reference<F: Float>(x: &[F], plane: usize) -> Vec<F> {
    x.chunks(plane)
        .map(|c| c.iter().fold(F::zero(), |a, &b| a + b) / F::from(plane).unwrap())
        .collect()
}
