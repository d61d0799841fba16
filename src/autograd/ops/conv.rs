//! 2-D convolution (`conv2d`), PyTorch cross-correlation, NCHW, groups 1.
//!
//! | | |
//! |---|---|
//! | forward | `y[b,o,i,j] = bias[o] + Σ_{c,p,q} w[o,c,p,q] · x[b, c, i·sh + p·dh − ph, j·sw + q·dw − pw]`, zero outside `x` |
//! | output size | `OH = ⌊(H + 2ph − dh(kh−1) − 1) / sh⌋ + 1` (same for W) |
//! | VJP x | `dx[b,c,y,x] += Σ_{o,p,q,i,j : y = i·sh+p·dh−ph, x = j·sw+q·dw−pw} w[o,c,p,q] · g[b,o,i,j]` (transposed conv) |
//! | VJP w | `dw[o,c,p,q] += Σ_{b,i,j} g[b,o,i,j] · x[b, c, i·sh+p·dh−ph, j·sw+q·dw−pw]` |
//! | VJP bias | `db[o] += Σ_{b,i,j} g[b,o,i,j]` |
//! | kinks | none (bilinear in x and w) |
//! | PyTorch | `F.conv2d(x, w, bias, stride, padding, dilation, groups=1)` (zero padding) |
//!
//! Each gradient is computed only when the engine asks for it. Kernels: [`crate::tensor::kernels::conv`].

use crate::autograd::Op;
use crate::tensor::Tensor;
use crate::tensor::kernels::conv::{self as k, Geom};

/// Stride, zero padding and dilation of a convolution, each `(rows, cols)`.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Conv2dParams {
    /// Stride `(sh, sw)`.
    pub stride: (usize, usize),
    /// Zero padding `(ph, pw)` on each side.
    pub padding: (usize, usize),
    /// Dilation `(dh, dw)`.
    pub dilation: (usize, usize),
}

impl Conv2dParams {
    /// Square stride, padding and dilation.
    pub fn new(stride: usize, padding: usize, dilation: usize) -> Self {
        Conv2dParams {
            stride: (stride, stride),
            padding: (padding, padding),
            dilation: (dilation, dilation),
        }
    }
}

impl Default for Conv2dParams {
    /// Stride 1, no padding, dilation 1 (PyTorch's defaults).
    fn default() -> Self {
        Conv2dParams::new(1, 0, 1)
    }
}

/// The geometry of `x` convolved with `w`, checking every shape.
///
/// # Panics
/// If `x` is not 4-D, `w` is not 4-D, the channel counts differ, `bias` has the wrong shape, a
/// stride or dilation is zero, or the dilated kernel is larger than the padded input.
#[track_caller]
pub fn conv2d_geom(x: &[usize], w: &[usize], bias: Option<&[usize]>, p: Conv2dParams) -> Geom {
    assert!(
        x.len() == 4 && w.len() == 4,
        "conv2d: expected input [N,C,H,W] and weight [O,C,kh,kw], got input {x:?} and weight {w:?}"
    );
    assert_eq!(
        x[1], w[1],
        "conv2d: input {x:?} has {} channels but weight {w:?} expects {}",
        x[1], w[1]
    );
    if let Some(b) = bias {
        assert!(
            b == [w[0]],
            "conv2d: bias {b:?} does not match the {} output channels of weight {w:?}",
            w[0]
        );
    }
    Geom::new(
        [x[0], x[1], x[2], x[3]],
        [w[0], w[1], w[2], w[3]],
        p.stride,
        p.padding,
        p.dilation,
    )
    .unwrap_or_else(|| {
        panic!(
            "conv2d: weight {w:?} with {p:?} does not fit input {x:?} (zero stride/dilation, or dilated kernel larger than the padded input)"
        )
    })
}

/// The `conv2d` op; inputs `[x, w]` or `[x, w, bias]`.
pub struct Conv2d {
    /// Stride, padding, dilation.
    pub params: Conv2dParams,
}

impl Op for Conv2d {
    fn name(&self) -> &'static str {
        "conv2d"
    }
    #[track_caller]
    fn forward(&mut self, x: &[&Tensor]) -> Tensor {
        let bias = x.get(2).map(|b| b.shape());
        let g = conv2d_geom(x[0].shape(), x[1].shape(), bias, self.params);
        let y = k::forward(&g, x[0].data(), x[1].data(), x.get(2).map(|b| b.data()));
        Tensor::from_vec(&[g.n, g.o, g.oh, g.ow], y)
    }
    fn backward(&self, x: &[&Tensor], _y: &Tensor, gy: &Tensor, dx: &mut [Option<&mut Tensor>]) {
        let bias = x.get(2).map(|b| b.shape());
        let g = conv2d_geom(x[0].shape(), x[1].shape(), bias, self.params);
        if let Some(d) = dx[0].as_deref_mut() {
            k::backward_input(&g, gy.data(), x[1].data(), d.data_mut());
        }
        if let Some(d) = dx[1].as_deref_mut() {
            k::backward_weight(&g, gy.data(), x[0].data(), d.data_mut());
        }
        if let Some(Some(d)) = dx.get_mut(2) {
            k::backward_bias(&g, gy.data(), d.data_mut());
        }
    }
    fn backward_reads_output(&self) -> bool {
        false
    }
}

/// Reference convolution on flat row-major data (see the module table), generic over the float
/// type; returns `[N, O, OH, OW]` data.
///
/// # Panics
/// On inconsistent shapes, like [`conv2d_geom`].
pub fn reference<F: num_traits::Float>(
    x: &[F],
    xs: &[usize],
    w: &[F],
    ws: &[usize],
    bias: Option<&[F]>,
    p: Conv2dParams,
) -> Vec<F> {
    let bs = bias.map(|b| vec![b.len()]);
    let g = conv2d_geom(xs, ws, bs.as_deref(), p);
    k::reference(&g, x, w, bias)
}
