//! Softmax along an axis.
//!
//! Forward `y = exp(x − max) / Σ exp(x − max)` (max-subtracted, so large inputs do not overflow).
//! VJP `dx += y ⊙ (g − Σ(g ⊙ y))`, the sum along the same axis. PyTorch: `torch.softmax(x, dim)`.

use num_traits::Float;
use rayon::prelude::*;

use crate::autograd::Op;
use crate::tensor::Tensor;
use crate::tensor::kernels::elementwise::exp_f32;

/// Softmax along `axis`.
pub struct Softmax(pub usize);

fn softmax_rows(x: &[f32], y: &mut [f32]) {
    let m = x.iter().fold(f32::NEG_INFINITY, |m, &v| m.max(v));
    let mut s = 0.0f32;
    for (o, &v) in y.iter_mut().zip(x) {
        *o = exp_f32(v - m);
        s += *o;
    }
    let inv = 1.0 / s;
    for o in y.iter_mut() {
        *o *= inv;
    }
}

impl Op for Softmax {
    fn name(&self) -> &'static str {
        "softmax"
    }
    #[track_caller]
    fn forward(&mut self, x: &[&Tensor]) -> Tensor {
        let (outer, n, inner) = Tensor::split_at_axis(x[0].shape(), self.0, "softmax");
        let xd = x[0].data();
        let mut y = vec![0.0f32; xd.len()];
        if inner == 1 {
            if xd.len() >= 1 << 15 {
                y.par_chunks_mut(n)
                    .zip(xd.par_chunks(n))
                    .for_each(|(y, x)| softmax_rows(x, y));
            } else {
                y.chunks_mut(n)
                    .zip(xd.chunks(n))
                    .for_each(|(y, x)| softmax_rows(x, y));
            }
        } else {
            let mut col = vec![0.0f32; n];
            let mut out = vec![0.0f32; n];
            for o in 0..outer {
                for i in 0..inner {
                    for k in 0..n {
                        col[k] = xd[(o * n + k) * inner + i];
                    }
                    softmax_rows(&col, &mut out);
                    for k in 0..n {
                        y[(o * n + k) * inner + i] = out[k];
                    }
                }
            }
        }
        Tensor::from_vec(x[0].shape(), y)
    }
    fn backward(&self, x: &[&Tensor], y: &Tensor, g: &Tensor, dx: &mut [Option<&mut Tensor>]) {
        let Some(dx) = dx[0].as_deref_mut() else {
            return;
        };
        let (outer, n, inner) = Tensor::split_at_axis(x[0].shape(), self.0, "softmax");
        let (yd, gd) = (y.data(), g.data());
        let dd = dx.data_mut();
        if inner == 1 {
            let row = |((d, y), g): ((&mut [f32], &[f32]), &[f32])| {
                let dot: f32 = y.iter().zip(g).map(|(a, b)| a * b).sum();
                for k in 0..d.len() {
                    d[k] += y[k] * (g[k] - dot);
                }
            };
            if dd.len() >= 1 << 15 {
                dd.par_chunks_mut(n)
                    .zip(yd.par_chunks(n))
                    .zip(gd.par_chunks(n))
                    .for_each(row);
            } else {
                dd.chunks_mut(n)
                    .zip(yd.chunks(n))
                    .zip(gd.chunks(n))
                    .for_each(row);
            }
        } else {
            for o in 0..outer {
                for i in 0..inner {
                    let at = |k: usize| (o * n + k) * inner + i;
                    let dot: f32 = (0..n).map(|k| yd[at(k)] * gd[at(k)]).sum();
                    for k in 0..n {
                        dd[at(k)] += yd[at(k)] * (gd[at(k)] - dot);
                    }
                }
            }
        }
    }
}

/// Reference softmax along the middle axis of `(outer, n, inner)`, generic over the float type.
pub fn softmax_reference<F: Float>(x: &[F], outer: usize, n: usize, inner: usize) -> Vec<F> {
    let mut y = vec![F::zero(); x.len()];
    for o in 0..outer {
        for i in 0..inner {
            let at = |k: usize| (o * n + k) * inner + i;
            let m = (0..n).map(|k| x[at(k)]).fold(F::neg_infinity(), F::max);
            let s = (0..n)
                .map(|k| (x[at(k)] - m).exp())
                .fold(F::zero(), |a, b| a + b);
            for k in 0..n {
                y[at(k)] = (x[at(k)] - m).exp() / s;
            }
        }
    }
    y
}
