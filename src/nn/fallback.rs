//! Stand-in CNN ops used by the layers until the kernel branches (`conv`, `geom`) are merged.
//!
//! They follow the API those branches promised (`Var::conv2d`, `Var::batch_norm`, …) as an
//! extension trait: once the real ops exist as inherent methods of `Var`, method resolution picks
//! the inherent ones and this module becomes dead code to delete. Correct and simple (im2col +
//! GEMM for the convolution), not fast.
//!
//! Formulas follow PyTorch: `F.conv2d` (cross-correlation, zero padding, dilation),
//! `F.batch_norm` (biased batch variance in training, running statistics in eval),
//! `F.max_pool2d`, `F.interpolate(mode="bilinear")`, `nn.ReflectionPad2d`.

use crate::autograd::{Op, Var};
use crate::tensor::Tensor;
use crate::tensor::kernels::gemm::{Operand, gemm};

/// Stride, zero padding and dilation of a square 2-D convolution.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Conv2dParams {
    /// Stride.
    pub stride: usize,
    /// Zero padding on every side.
    pub padding: usize,
    /// Dilation.
    pub dilation: usize,
}

impl Conv2dParams {
    /// The three numbers, in PyTorch's argument order.
    pub fn new(stride: usize, padding: usize, dilation: usize) -> Self {
        Conv2dParams {
            stride,
            padding,
            dilation,
        }
    }
}

/// BatchNorm mode.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum BnMode {
    /// Batch statistics (biased variance); running statistics are updated by the caller.
    Train,
    /// Running statistics.
    Eval,
}

/// Per-channel statistics of one training-mode BatchNorm call.
#[derive(Clone, Debug)]
pub struct BnBatchStats {
    /// Batch mean.
    pub mean: Vec<f32>,
    /// Biased batch variance.
    pub var: Vec<f32>,
    /// Elements per channel (N·H·W).
    pub count: usize,
}

/// `running ← (1 − m)·running + m·batch`, with the unbiased variance (PyTorch).
pub fn update_running_stats(
    running_mean: &mut Tensor,
    running_var: &mut Tensor,
    stats: &BnBatchStats,
    momentum: f32,
) {
    let n = stats.count as f32;
    let unbias = if stats.count > 1 { n / (n - 1.0) } else { 1.0 };
    for (r, &m) in running_mean.data_mut().iter_mut().zip(&stats.mean) {
        *r = (1.0 - momentum) * *r + momentum * m;
    }
    for (r, &v) in running_var.data_mut().iter_mut().zip(&stats.var) {
        *r = (1.0 - momentum) * *r + momentum * v * unbias;
    }
}

fn out_size(i: usize, k: usize, p: Conv2dParams) -> usize {
    (i + 2 * p.padding - p.dilation * (k - 1) - 1) / p.stride + 1
}

/// im2col of one image `[C, H, W]` into `[C·kh·kw, Ho·Wo]`.
#[allow(clippy::too_many_arguments)]
fn im2col(x: &[f32], c: usize, h: usize, w: usize, kh: usize, kw: usize, p: Conv2dParams, cols: &mut [f32]) {
    let (ho, wo) = (out_size(h, kh, p), out_size(w, kw, p));
    for ci in 0..c {
        for ky in 0..kh {
            for kx in 0..kw {
                let row = (ci * kh + ky) * kw + kx;
                let dst = &mut cols[row * ho * wo..(row + 1) * ho * wo];
                for oy in 0..ho {
                    let iy = (oy * p.stride + ky * p.dilation) as isize - p.padding as isize;
                    let d = &mut dst[oy * wo..(oy + 1) * wo];
                    if iy < 0 || iy >= h as isize {
                        d.fill(0.0);
                        continue;
                    }
                    let src = &x[(ci * h + iy as usize) * w..(ci * h + iy as usize + 1) * w];
                    for (ox, v) in d.iter_mut().enumerate() {
                        let ix = (ox * p.stride + kx * p.dilation) as isize - p.padding as isize;
                        *v = if ix < 0 || ix >= w as isize { 0.0 } else { src[ix as usize] };
                    }
                }
            }
        }
    }
}

#[allow(clippy::too_many_arguments)]
fn col2im(cols: &[f32], c: usize, h: usize, w: usize, kh: usize, kw: usize, p: Conv2dParams, dx: &mut [f32]) {
    let (ho, wo) = (out_size(h, kh, p), out_size(w, kw, p));
    for ci in 0..c {
        for ky in 0..kh {
            for kx in 0..kw {
                let row = (ci * kh + ky) * kw + kx;
                let src = &cols[row * ho * wo..(row + 1) * ho * wo];
                for oy in 0..ho {
                    let iy = (oy * p.stride + ky * p.dilation) as isize - p.padding as isize;
                    if iy < 0 || iy >= h as isize {
                        continue;
                    }
                    let d = &mut dx[(ci * h + iy as usize) * w..(ci * h + iy as usize + 1) * w];
                    for (ox, &v) in src[oy * wo..(oy + 1) * wo].iter().enumerate() {
                        let ix = (ox * p.stride + kx * p.dilation) as isize - p.padding as isize;
                        if ix >= 0 && ix < w as isize {
                            d[ix as usize] += v;
                        }
                    }
                }
            }
        }
    }
}

struct Conv2d {
    p: Conv2dParams,
}

impl Op for Conv2d {
    fn name(&self) -> &'static str {
        "conv2d"
    }
    fn forward(&mut self, x: &[&Tensor]) -> Tensor {
        let (xs, ws) = (x[0].shape(), x[1].shape());
        assert!(
            xs.len() == 4 && ws.len() == 4 && xs[1] == ws[1],
            "conv2d: input {xs:?} and weight {ws:?} do not match"
        );
        let (n, c, h, w) = (xs[0], xs[1], xs[2], xs[3]);
        let (o, kh, kw) = (ws[0], ws[2], ws[3]);
        let (ho, wo) = (out_size(h, kh, self.p), out_size(w, kw, self.p));
        let k = c * kh * kw;
        let mut out = Tensor::zeros(&[n, o, ho, wo]);
        let mut cols = vec![0.0; k * ho * wo];
        for b in 0..n {
            im2col(&x[0].data()[b * c * h * w..(b + 1) * c * h * w], c, h, w, kh, kw, self.p, &mut cols);
            let dst = &mut out.data_mut()[b * o * ho * wo..(b + 1) * o * ho * wo];
            gemm(dst, o, ho * wo, Operand::n(x[1].data(), o, k), Operand::n(&cols, k, ho * wo), 1.0, false);
            if let Some(bias) = x.get(2) {
                for (oc, chunk) in dst.chunks_mut(ho * wo).enumerate() {
                    let bv = bias.data()[oc];
                    chunk.iter_mut().for_each(|v| *v += bv);
                }
            }
        }
        out
    }
    fn backward(&self, x: &[&Tensor], y: &Tensor, g: &Tensor, dx: &mut [Option<&mut Tensor>]) {
        let (xs, ws) = (x[0].shape(), x[1].shape());
        let (n, c, h, w) = (xs[0], xs[1], xs[2], xs[3]);
        let (o, kh, kw) = (ws[0], ws[2], ws[3]);
        let (ho, wo) = (y.shape()[2], y.shape()[3]);
        let k = c * kh * kw;
        let mut cols = vec![0.0; k * ho * wo];
        let (d0, rest) = dx.split_at_mut(1);
        let (d1, d2) = rest.split_at_mut(1);
        for b in 0..n {
            let gb = &g.data()[b * o * ho * wo..(b + 1) * o * ho * wo];
            if let Some(dw) = d1[0].as_deref_mut() {
                im2col(&x[0].data()[b * c * h * w..(b + 1) * c * h * w], c, h, w, kh, kw, self.p, &mut cols);
                gemm(dw.data_mut(), o, k, Operand::n(gb, o, ho * wo), Operand::t(&cols, k, ho * wo), 1.0, true);
            }
            if let Some(dxx) = d0[0].as_deref_mut() {
                gemm(&mut cols, k, ho * wo, Operand::t(x[1].data(), o, k), Operand::n(gb, o, ho * wo), 1.0, false);
                col2im(&cols, c, h, w, kh, kw, self.p, &mut dxx.data_mut()[b * c * h * w..(b + 1) * c * h * w]);
            }
            if let Some(Some(db)) = d2.get_mut(0).map(|d| d.as_deref_mut()) {
                for (oc, chunk) in gb.chunks(ho * wo).enumerate() {
                    db.data_mut()[oc] += chunk.iter().sum::<f32>();
                }
            }
        }
    }
}

struct BatchNorm {
    mode: BnMode,
    eps: f32,
    rm: Vec<f32>,
    rv: Vec<f32>,
    // Saved for backward: per-channel mean and 1/σ actually used.
    mean: Vec<f32>,
    inv_std: Vec<f32>,
}

impl Op for BatchNorm {
    fn name(&self) -> &'static str {
        "batch_norm"
    }
    fn forward(&mut self, x: &[&Tensor]) -> Tensor {
        let s = x[0].shape();
        assert!(
            s.len() == 4 && x[1].numel() == s[1] && x[2].numel() == s[1],
            "batch_norm: input {s:?}, gamma {:?}, beta {:?}",
            x[1].shape(),
            x[2].shape()
        );
        let (n, c, hw) = (s[0], s[1], s[2] * s[3]);
        let xd = x[0].data();
        let (mean, inv_std): (Vec<f32>, Vec<f32>) = (0..c)
            .map(|ci| match self.mode {
                BnMode::Eval => (self.rm[ci], 1.0 / (self.rv[ci] + self.eps).sqrt()),
                BnMode::Train => {
                    let mut s1 = 0.0f64;
                    for b in 0..n {
                        s1 += xd[(b * c + ci) * hw..(b * c + ci + 1) * hw].iter().map(|&v| v as f64).sum::<f64>();
                    }
                    let m = s1 / (n * hw) as f64;
                    let mut s2 = 0.0f64;
                    for b in 0..n {
                        s2 += xd[(b * c + ci) * hw..(b * c + ci + 1) * hw]
                            .iter()
                            .map(|&v| (v as f64 - m).powi(2))
                            .sum::<f64>();
                    }
                    let var = (s2 / (n * hw) as f64) as f32;
                    (m as f32, 1.0 / (var + self.eps).sqrt())
                }
            })
            .unzip();
        let mut out = x[0].clone();
        for b in 0..n {
            for ci in 0..c {
                let (m, is, ga, be) = (mean[ci], inv_std[ci], x[1].data()[ci], x[2].data()[ci]);
                out.data_mut()[(b * c + ci) * hw..(b * c + ci + 1) * hw]
                    .iter_mut()
                    .for_each(|v| *v = (*v - m) * is * ga + be);
            }
        }
        self.mean = mean;
        self.inv_std = inv_std;
        out
    }
    fn backward(&self, x: &[&Tensor], _y: &Tensor, g: &Tensor, dx: &mut [Option<&mut Tensor>]) {
        let s = x[0].shape();
        let (n, c, hw) = (s[0], s[1], s[2] * s[3]);
        let (xd, gd) = (x[0].data(), g.data());
        for ci in 0..c {
            let (m, is) = (self.mean[ci], self.inv_std[ci]);
            let (mut sg, mut sgx) = (0.0f64, 0.0f64);
            for b in 0..n {
                let r = (b * c + ci) * hw..(b * c + ci + 1) * hw;
                for (&gv, &xv) in gd[r.clone()].iter().zip(&xd[r]) {
                    sg += gv as f64;
                    sgx += gv as f64 * ((xv - m) * is) as f64;
                }
            }
            if let Some(dg) = dx[1].as_deref_mut() {
                dg.data_mut()[ci] += sgx as f32;
            }
            if let Some(db) = dx[2].as_deref_mut() {
                db.data_mut()[ci] += sg as f32;
            }
            if let Some(dxx) = dx[0].as_deref_mut() {
                let ga = x[1].data()[ci];
                let cnt = (n * hw) as f64;
                let (mg, mgx) = ((sg / cnt) as f32, (sgx / cnt) as f32);
                for b in 0..n {
                    let r = (b * c + ci) * hw..(b * c + ci + 1) * hw;
                    let d = &mut dxx.data_mut()[r.clone()];
                    for ((dv, &gv), &xv) in d.iter_mut().zip(&gd[r.clone()]).zip(&xd[r]) {
                        *dv += match self.mode {
                            BnMode::Eval => gv * ga * is,
                            BnMode::Train => ga * is * (gv - mg - (xv - m) * is * mgx),
                        };
                    }
                }
            }
        }
    }
}

struct MaxPool {
    k: usize,
    stride: usize,
    pad: usize,
    arg: Vec<usize>,
}

impl Op for MaxPool {
    fn name(&self) -> &'static str {
        "max_pool2d"
    }
    fn forward(&mut self, x: &[&Tensor]) -> Tensor {
        let s = x[0].shape();
        let (nc, h, w) = (s[0] * s[1], s[2], s[3]);
        let ho = (h + 2 * self.pad - self.k) / self.stride + 1;
        let wo = (w + 2 * self.pad - self.k) / self.stride + 1;
        let mut out = Tensor::zeros(&[s[0], s[1], ho, wo]);
        self.arg = vec![0; nc * ho * wo];
        let xd = x[0].data();
        for p in 0..nc {
            for oy in 0..ho {
                for ox in 0..wo {
                    let (mut best, mut bi) = (f32::NEG_INFINITY, 0);
                    for ky in 0..self.k {
                        let iy = (oy * self.stride + ky) as isize - self.pad as isize;
                        if iy < 0 || iy >= h as isize {
                            continue;
                        }
                        for kx in 0..self.k {
                            let ix = (ox * self.stride + kx) as isize - self.pad as isize;
                            if ix < 0 || ix >= w as isize {
                                continue;
                            }
                            let idx = (p * h + iy as usize) * w + ix as usize;
                            if xd[idx] > best || xd[idx].is_nan() {
                                best = xd[idx];
                                bi = idx;
                            }
                        }
                    }
                    let o = (p * ho + oy) * wo + ox;
                    out.data_mut()[o] = best;
                    self.arg[o] = bi;
                }
            }
        }
        out
    }
    fn backward(&self, _x: &[&Tensor], _y: &Tensor, g: &Tensor, dx: &mut [Option<&mut Tensor>]) {
        if let Some(d) = dx[0].as_deref_mut() {
            for (o, &i) in self.arg.iter().enumerate() {
                d.data_mut()[i] += g.data()[o];
            }
        }
    }
}

/// Source index pair and weight for a bilinear resize along one axis.
fn taps(out: usize, inp: usize, align_corners: bool) -> Vec<(usize, usize, f32)> {
    (0..out)
        .map(|o| {
            let src = if align_corners {
                if out > 1 { o as f32 * (inp - 1) as f32 / (out - 1) as f32 } else { 0.0 }
            } else {
                ((o as f32 + 0.5) * (inp as f32 / out as f32) - 0.5).max(0.0)
            };
            let i0 = (src.floor() as usize).min(inp - 1);
            let i1 = (i0 + 1).min(inp - 1);
            (i0, i1, src - i0 as f32)
        })
        .collect()
}

struct Resize {
    h: usize,
    w: usize,
    align_corners: bool,
}

impl Op for Resize {
    fn name(&self) -> &'static str {
        "resize_bilinear"
    }
    fn forward(&mut self, x: &[&Tensor]) -> Tensor {
        let s = x[0].shape();
        let (nc, h, w) = (s[0] * s[1], s[2], s[3]);
        let (ty, tx) = (taps(self.h, h, self.align_corners), taps(self.w, w, self.align_corners));
        let mut out = Tensor::zeros(&[s[0], s[1], self.h, self.w]);
        let xd = x[0].data();
        for p in 0..nc {
            let img = &xd[p * h * w..(p + 1) * h * w];
            for (oy, &(y0, y1, ly)) in ty.iter().enumerate() {
                for (ox, &(x0, x1, lx)) in tx.iter().enumerate() {
                    let v = (1.0 - ly) * ((1.0 - lx) * img[y0 * w + x0] + lx * img[y0 * w + x1])
                        + ly * ((1.0 - lx) * img[y1 * w + x0] + lx * img[y1 * w + x1]);
                    out.data_mut()[(p * self.h + oy) * self.w + ox] = v;
                }
            }
        }
        out
    }
    fn backward(&self, x: &[&Tensor], _y: &Tensor, g: &Tensor, dx: &mut [Option<&mut Tensor>]) {
        let Some(d) = dx[0].as_deref_mut() else { return };
        let s = x[0].shape();
        let (nc, h, w) = (s[0] * s[1], s[2], s[3]);
        let (ty, tx) = (taps(self.h, h, self.align_corners), taps(self.w, w, self.align_corners));
        for p in 0..nc {
            let img = &mut d.data_mut()[p * h * w..(p + 1) * h * w];
            for (oy, &(y0, y1, ly)) in ty.iter().enumerate() {
                for (ox, &(x0, x1, lx)) in tx.iter().enumerate() {
                    let gv = g.data()[(p * self.h + oy) * self.w + ox];
                    img[y0 * w + x0] += (1.0 - ly) * (1.0 - lx) * gv;
                    img[y0 * w + x1] += (1.0 - ly) * lx * gv;
                    img[y1 * w + x0] += ly * (1.0 - lx) * gv;
                    img[y1 * w + x1] += ly * lx * gv;
                }
            }
        }
    }
}

struct ReflectPad(usize);

fn reflect(i: isize, n: usize) -> usize {
    let n = n as isize;
    let r = if i < 0 { -i } else if i >= n { 2 * (n - 1) - i } else { i };
    r as usize
}

impl Op for ReflectPad {
    fn name(&self) -> &'static str {
        "reflection_pad2d"
    }
    fn forward(&mut self, x: &[&Tensor]) -> Tensor {
        let s = x[0].shape();
        let p = self.0;
        assert!(s.len() == 4 && s[2] > p && s[3] > p, "reflection_pad2d: pad {p} too large for input {s:?}");
        let (nc, h, w) = (s[0] * s[1], s[2], s[3]);
        let (ho, wo) = (h + 2 * p, w + 2 * p);
        let mut out = Tensor::zeros(&[s[0], s[1], ho, wo]);
        for q in 0..nc {
            for oy in 0..ho {
                let iy = reflect(oy as isize - p as isize, h);
                for ox in 0..wo {
                    let ix = reflect(ox as isize - p as isize, w);
                    out.data_mut()[(q * ho + oy) * wo + ox] = x[0].data()[(q * h + iy) * w + ix];
                }
            }
        }
        out
    }
    fn backward(&self, x: &[&Tensor], _y: &Tensor, g: &Tensor, dx: &mut [Option<&mut Tensor>]) {
        let Some(d) = dx[0].as_deref_mut() else { return };
        let s = x[0].shape();
        let p = self.0;
        let (nc, h, w) = (s[0] * s[1], s[2], s[3]);
        let (ho, wo) = (h + 2 * p, w + 2 * p);
        for q in 0..nc {
            for oy in 0..ho {
                let iy = reflect(oy as isize - p as isize, h);
                for ox in 0..wo {
                    let ix = reflect(ox as isize - p as isize, w);
                    d.data_mut()[(q * h + iy) * w + ix] += g.data()[(q * ho + oy) * wo + ox];
                }
            }
        }
    }
}

/// The promised CNN ops as an extension trait (see the module docs).
pub trait FallbackOps<'t> {
    /// `F.conv2d(x, weight, bias, stride, padding, dilation)`.
    fn conv2d(&self, weight: Var<'t>, bias: Option<Var<'t>>, p: Conv2dParams) -> Var<'t>;
    /// `F.batch_norm` in `mode`; returns the batch statistics in train mode.
    fn batch_norm(
        &self,
        gamma: Var<'t>,
        beta: Var<'t>,
        running_mean: &Tensor,
        running_var: &Tensor,
        mode: BnMode,
        eps: f32,
    ) -> (Var<'t>, Option<BnBatchStats>);
    /// `F.max_pool2d(x, k, stride, pad)`.
    fn max_pool2d(&self, k: usize, stride: usize, pad: usize) -> Var<'t>;
    /// `F.interpolate(x, (h, w), mode="bilinear", align_corners)`.
    fn resize_bilinear(&self, h: usize, w: usize, align_corners: bool) -> Var<'t>;
    /// `nn.ReflectionPad2d(pad)`.
    fn reflection_pad2d(&self, pad: usize) -> Var<'t>;
}

impl<'t> FallbackOps<'t> for Var<'t> {
    fn conv2d(&self, weight: Var<'t>, bias: Option<Var<'t>>, p: Conv2dParams) -> Var<'t> {
        match bias {
            Some(b) => self.apply(Box::new(Conv2d { p }), &[weight, b]),
            None => self.apply(Box::new(Conv2d { p }), &[weight]),
        }
    }
    fn batch_norm(
        &self,
        gamma: Var<'t>,
        beta: Var<'t>,
        running_mean: &Tensor,
        running_var: &Tensor,
        mode: BnMode,
        eps: f32,
    ) -> (Var<'t>, Option<BnBatchStats>) {
        let op = BatchNorm {
            mode,
            eps,
            rm: running_mean.data().to_vec(),
            rv: running_var.data().to_vec(),
            mean: vec![],
            inv_std: vec![],
        };
        let y = self.apply(Box::new(op), &[gamma, beta]);
        let stats = (mode == BnMode::Train).then(|| {
            let x = self.value();
            let s = x.shape();
            let (n, c, hw) = (s[0], s[1], s[2] * s[3]);
            let mut mean = vec![0.0; c];
            let mut var = vec![0.0; c];
            for ci in 0..c {
                let (mut s1, mut s2) = (0.0f64, 0.0f64);
                for b in 0..n {
                    for &v in &x.data()[(b * c + ci) * hw..(b * c + ci + 1) * hw] {
                        s1 += v as f64;
                        s2 += (v as f64) * (v as f64);
                    }
                }
                let cnt = (n * hw) as f64;
                let m = s1 / cnt;
                mean[ci] = m as f32;
                var[ci] = (s2 / cnt - m * m).max(0.0) as f32;
            }
            BnBatchStats { mean, var, count: n * hw }
        });
        (y, stats)
    }
    fn max_pool2d(&self, k: usize, stride: usize, pad: usize) -> Var<'t> {
        self.apply(Box::new(MaxPool { k, stride, pad, arg: vec![] }), &[])
    }
    fn resize_bilinear(&self, h: usize, w: usize, align_corners: bool) -> Var<'t> {
        self.apply(Box::new(Resize { h, w, align_corners }), &[])
    }
    fn reflection_pad2d(&self, pad: usize) -> Var<'t> {
        self.apply(Box::new(ReflectPad(pad)), &[])
    }
}
