//! Reductions: total sum and mean, sum/mean over a set of axes, and min/max along one axis.
//!
//! | op | forward | VJP | PyTorch |
//! |---|---|---|---|
//! | sum | Σx | dx += g (broadcast) | `x.sum()` |
//! | mean | Σx / n | dx += g / n | `x.mean()` |
//! | sum_axes | Σ over `axes` | dx += g broadcast back | `x.sum(dim=axes, keepdim)` |
//! | mean_axes | mean over `axes` | dx += g / count | `x.mean(dim=axes, keepdim)` |
//! | min_axis / max_axis | value at the arg-min / arg-max | dx[argmin] += g, 0 elsewhere | `x.min(dim)` / `x.max(dim)` |
//!
//! min/max along an axis route the whole gradient to the selected element only (like PyTorch),
//! never splitting it among ties; ties pick the first index. The indices are returned to the
//! caller (non-differentiable).

use num_traits::Float;

use crate::autograd::Op;
use crate::tensor::kernels::{elementwise as ek, reduce as rk};
use crate::tensor::{Tensor, numel};

/// Total sum or mean of all elements, as a 0-dimensional tensor.
pub struct SumAll {
    /// `true` for the mean.
    pub mean: bool,
}

impl Op for SumAll {
    fn name(&self) -> &'static str {
        if self.mean { "mean" } else { "sum" }
    }
    fn forward(&mut self, x: &[&Tensor]) -> Tensor {
        let s = rk::sum(x[0].data());
        let n = x[0].numel().max(1) as f32;
        Tensor::scalar(if self.mean { s / n } else { s })
    }
    fn backward(&self, x: &[&Tensor], _y: &Tensor, g: &Tensor, dx: &mut [Option<&mut Tensor>]) {
        if let Some(dx) = dx[0].as_deref_mut() {
            let mut gv = g.item();
            if self.mean {
                gv /= x[0].numel().max(1) as f32;
            }
            for d in dx.data_mut() {
                *d += gv;
            }
        }
    }
}

/// Sum or mean over `axes` (sorted, distinct), keeping them as size-1 axes if `keepdim`.
pub struct SumAxes {
    /// Axes to reduce.
    pub axes: Vec<usize>,
    /// Keep reduced axes with size 1.
    pub keepdim: bool,
    /// `true` for the mean.
    pub mean: bool,
}

/// Output shape of a reduction over `axes` with `keepdim`.
#[track_caller]
pub fn reduced_shape(op: &str, shape: &[usize], axes: &[usize], keepdim: bool) -> Vec<usize> {
    for (i, &a) in axes.iter().enumerate() {
        assert!(
            a < shape.len() && !axes[..i].contains(&a),
            "{op}: axes {axes:?} invalid for shape {shape:?}"
        );
    }
    let mut out = Vec::new();
    for (i, &d) in shape.iter().enumerate() {
        if axes.contains(&i) {
            if keepdim {
                out.push(1);
            }
        } else {
            out.push(d);
        }
    }
    out
}

impl Op for SumAxes {
    fn name(&self) -> &'static str {
        if self.mean { "mean_axes" } else { "sum_axes" }
    }
    #[track_caller]
    fn forward(&mut self, x: &[&Tensor]) -> Tensor {
        let shape = x[0].shape().to_vec();
        let out_shape = reduced_shape(self.name(), &shape, &self.axes, self.keepdim);
        let mut cur = x[0].clone();
        let mut count = 1usize;
        for &a in &self.axes {
            let (outer, n, inner) = Tensor::split_at_axis(cur.shape(), a, "sum_axes");
            let data = rk::sum_axis(cur.data(), outer, n, inner);
            let mut s = cur.shape().to_vec();
            s[a] = 1;
            cur = Tensor::from_vec(&s, data);
            count *= n;
        }
        if self.mean {
            let d = ek::affine(cur.data(), 1.0 / count.max(1) as f32, 0.0);
            cur = Tensor::from_vec(cur.shape(), d);
        }
        cur.into_reshape(&out_shape)
    }
    fn backward(&self, x: &[&Tensor], _y: &Tensor, g: &Tensor, dx: &mut [Option<&mut Tensor>]) {
        if let Some(dx) = dx[0].as_deref_mut() {
            let shape = x[0].shape();
            let keep = reduced_shape(self.name(), shape, &self.axes, true);
            let count: usize = self.axes.iter().map(|&a| shape[a]).product();
            let scale = if self.mean {
                1.0 / count.max(1) as f32
            } else {
                1.0
            };
            let gb = g.reshape(&keep).broadcast_to(shape);
            ek::mul_acc(dx.data_mut(), scale, gb.data(), &[]);
        }
    }
}

/// Reference sum over `axes` (keepdim layout), generic over the float type.
pub fn sum_axes_reference<F: Float>(
    x: &[F],
    shape: &[usize],
    axes: &[usize],
    mean: bool,
) -> Vec<F> {
    let keep = reduced_shape("sum_axes", shape, axes, true);
    let mut out = vec![F::zero(); numel(&keep)];
    let st = crate::tensor::strides(shape);
    let kst = crate::tensor::strides(&keep);
    for (i, &v) in x.iter().enumerate() {
        let mut o = 0;
        for ax in 0..shape.len() {
            let c = (i / st[ax]) % shape[ax];
            if !axes.contains(&ax) {
                o += c * kst[ax];
            }
        }
        out[o] = out[o] + v;
    }
    if mean {
        let c: usize = axes.iter().map(|&a| shape[a]).product();
        let c = F::from(c).unwrap();
        out.iter_mut().for_each(|v| *v = *v / c);
    }
    out
}

/// Gathers `x` at precomputed arg-extremum `indices` along `axis` (min_axis / max_axis).
pub struct GatherAxis {
    /// The reduced axis.
    pub axis: usize,
    /// Index along `axis` for each output element (`(outer, inner)` order).
    pub indices: Vec<usize>,
    /// Keep the axis with size 1.
    pub keepdim: bool,
    /// `"min_axis"` or `"max_axis"`.
    pub name: &'static str,
}

impl Op for GatherAxis {
    fn name(&self) -> &'static str {
        self.name
    }
    fn forward(&mut self, x: &[&Tensor]) -> Tensor {
        let (outer, n, inner) = Tensor::split_at_axis(x[0].shape(), self.axis, self.name);
        let d = x[0].data();
        let mut out = Vec::with_capacity(outer * inner);
        for o in 0..outer {
            for i in 0..inner {
                out.push(d[(o * n + self.indices[o * inner + i]) * inner + i]);
            }
        }
        let shape = reduced_shape(self.name, x[0].shape(), &[self.axis], self.keepdim);
        Tensor::from_vec(&shape, out)
    }
    fn backward(&self, x: &[&Tensor], _y: &Tensor, g: &Tensor, dx: &mut [Option<&mut Tensor>]) {
        if let Some(dx) = dx[0].as_deref_mut() {
            let (outer, n, inner) = Tensor::split_at_axis(x[0].shape(), self.axis, self.name);
            let gd = g.data();
            let dd = dx.data_mut();
            for o in 0..outer {
                for i in 0..inner {
                    dd[(o * n + self.indices[o * inner + i]) * inner + i] += gd[o * inner + i];
                }
            }
        }
    }
}

/// Arg-extremum along `axis` (shared by the op wrapper and tests).
pub fn arg_extremum(x: &Tensor, axis: usize, max: bool) -> Vec<usize> {
    let (outer, n, inner) =
        Tensor::split_at_axis(x.shape(), axis, if max { "max_axis" } else { "min_axis" });
    rk::arg_extremum_axis(x.data(), outer, n, inner, max).1
}

/// Reference min/max along `axis` (output `(outer, inner)` order), generic over the float type.
pub fn extremum_axis_reference<F: Float>(
    x: &[F],
    shape: &[usize],
    axis: usize,
    max: bool,
) -> Vec<F> {
    let outer: usize = shape[..axis].iter().product();
    let n = shape[axis];
    let inner: usize = shape[axis + 1..].iter().product();
    let mut out = Vec::with_capacity(outer * inner);
    for o in 0..outer {
        for i in 0..inner {
            let mut best = x[o * n * inner + i];
            for k in 1..n {
                let v = x[(o * n + k) * inner + i];
                best = if max { best.max(v) } else { best.min(v) };
            }
            out.push(best);
        }
    }
    out
}
