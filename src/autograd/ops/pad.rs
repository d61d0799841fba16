//! Spatial padding and the 3×3 mean pool used by SSIM, on `[N, C, H, W]` tensors.
//!
//! | op | forward | VJP | kinks | PyTorch |
//! |---|---|---|---|---|
//! | reflection_pad2d | `y[i, j] = x[r(i − p), r(j − p)]`, `r(k) = |k|` below 0, `2(H−1) − k` above `H−1` (edge not repeated) | `dx[r(i−p), r(j−p)] += g[i, j]` | none | `nn.ReflectionPad2d(p)` |
//! | zero_pad2d | `y = x` inside, 0 in the `p`-wide frame | `dx += g` inside | none | `nn.ZeroPad2d(p)` / `F.pad(x, (p,p,p,p))` |
//! | avg_pool3x3 | `y[i, j] = (Σ_{a,b<3} x[i+a, j+b]) / 9` (row-major sum, then ÷ 9), output `[N, C, H−2, W−2]` | `dx[i+a, j+b] += g[i, j] / 9` | none | `nn.AvgPool2d(3, 1)` |
//!
//! # Panics
//! Recording these ops panics (naming the op and shape) on a non-4-D input, on
//! `reflection_pad2d` with `p ≥ H` or `p ≥ W` (PyTorch's limit), and on `avg_pool3x3` of a plane
//! smaller than 3×3.

use num_traits::Float;
use rayon::prelude::*;

use crate::autograd::Op;
use crate::tensor::Tensor;

/// Reflection index of `k ∈ [−(n−1), 2n−2]` into `0..n` (edge not repeated).
#[inline]
pub fn reflect(k: isize, n: usize) -> usize {
    let n = n as isize;
    let r = if k < 0 {
        -k
    } else if k >= n {
        2 * (n - 1) - k
    } else {
        k
    };
    r as usize
}

#[track_caller]
fn nchw(op: &str, s: &[usize]) -> (usize, usize, usize) {
    assert!(s.len() == 4, "{op}: input {s:?} must be [N, C, H, W]");
    (s[0] * s[1], s[2], s[3])
}

/// `nn.ReflectionPad2d(pad)` / `nn.ZeroPad2d(pad)`.
pub struct Pad2d {
    /// Padding on every side.
    pub pad: usize,
    /// Reflect (`true`) or zero (`false`).
    pub reflect: bool,
}

impl Pad2d {
    #[track_caller]
    fn check(&self, s: &[usize]) -> (usize, usize, usize) {
        let (planes, h, w) = nchw(self.name(), s);
        if self.reflect {
            assert!(
                self.pad < h && self.pad < w,
                "reflection_pad2d: padding {} must be smaller than the plane of input {s:?}",
                self.pad
            );
        }
        (planes, h, w)
    }
}

impl Op for Pad2d {
    fn name(&self) -> &'static str {
        if self.reflect {
            "reflection_pad2d"
        } else {
            "zero_pad2d"
        }
    }
    #[track_caller]
    fn forward(&mut self, x: &[&Tensor]) -> Tensor {
        let s = x[0].shape();
        let (planes, h, w) = self.check(s);
        let p = self.pad;
        let (ho, wo) = (h + 2 * p, w + 2 * p);
        let mut out = vec![0.0f32; planes * ho * wo];
        let xd = x[0].data();
        let fill = |(o, xp): (&mut [f32], &[f32])| {
            for i in 0..ho {
                let row = &mut o[i * wo..(i + 1) * wo];
                if self.reflect {
                    let si = reflect(i as isize - p as isize, h);
                    let src = &xp[si * w..(si + 1) * w];
                    row[p..p + w].copy_from_slice(src);
                    for j in 0..p {
                        row[j] = src[p - j];
                        row[p + w + j] = src[w - 2 - j];
                    }
                } else if i >= p && i < p + h {
                    row[p..p + w].copy_from_slice(&xp[(i - p) * w..(i - p + 1) * w]);
                }
            }
        };
        if out.len() >= 1 << 15 {
            out.par_chunks_mut(ho * wo)
                .zip(xd.par_chunks(h * w))
                .for_each(fill);
        } else {
            out.chunks_mut(ho * wo).zip(xd.chunks(h * w)).for_each(fill);
        }
        let mut shape = s.to_vec();
        shape[2] = ho;
        shape[3] = wo;
        Tensor::from_vec(&shape, out)
    }
    fn backward(&self, x: &[&Tensor], _y: &Tensor, g: &Tensor, dx: &mut [Option<&mut Tensor>]) {
        let Some(dx) = dx[0].as_deref_mut() else {
            return;
        };
        let (_, h, w) = self.check(x[0].shape());
        let p = self.pad;
        let (ho, wo) = (h + 2 * p, w + 2 * p);
        let fold = |(d, gp): (&mut [f32], &[f32])| {
            for i in 0..ho {
                let grow = &gp[i * wo..(i + 1) * wo];
                if self.reflect {
                    let si = reflect(i as isize - p as isize, h);
                    let drow = &mut d[si * w..(si + 1) * w];
                    for (dv, gv) in drow.iter_mut().zip(&grow[p..p + w]) {
                        *dv += gv;
                    }
                    for j in 0..p {
                        drow[p - j] += grow[j];
                        drow[w - 2 - j] += grow[p + w + j];
                    }
                } else if i >= p && i < p + h {
                    let drow = &mut d[(i - p) * w..(i - p + 1) * w];
                    for (dv, gv) in drow.iter_mut().zip(&grow[p..p + w]) {
                        *dv += gv;
                    }
                }
            }
        };
        if g.numel() >= 1 << 15 {
            dx.data_mut()
                .par_chunks_mut(h * w)
                .zip(g.data().par_chunks(ho * wo))
                .for_each(fold);
        } else {
            dx.data_mut()
                .chunks_mut(h * w)
                .zip(g.data().chunks(ho * wo))
                .for_each(fold);
        }
    }
    fn backward_reads_output(&self) -> bool {
        false
    }
    fn backward_reads_input(&self, _j: usize) -> bool {
        false
    }
}

/// `nn.AvgPool2d(3, stride=1)` without padding.
pub struct AvgPool3x3;

/// 3×3 box sums of one plane, `(h, w) → (h−2, w−2)`, summed row-major over the window then ÷ 9
/// (PyTorch's order).
pub fn box3_plane(x: &[f32], h: usize, w: usize, out: &mut [f32]) {
    let (ho, wo) = (h - 2, w - 2);
    for i in 0..ho {
        let o = &mut out[i * wo..(i + 1) * wo];
        o.fill(0.0);
        for a in 0..3 {
            let r = &x[(i + a) * w..(i + a + 1) * w];
            for b in 0..3 {
                for (ov, &v) in o.iter_mut().zip(&r[b..b + wo]) {
                    *ov += v;
                }
            }
        }
        for ov in o.iter_mut() {
            *ov /= 9.0;
        }
    }
}

impl Op for AvgPool3x3 {
    fn name(&self) -> &'static str {
        "avg_pool3x3"
    }
    #[track_caller]
    fn forward(&mut self, x: &[&Tensor]) -> Tensor {
        let s = x[0].shape();
        let (planes, h, w) = nchw("avg_pool3x3", s);
        assert!(
            h >= 3 && w >= 3,
            "avg_pool3x3: input {s:?} is smaller than the 3×3 window"
        );
        let (ho, wo) = (h - 2, w - 2);
        let mut out = vec![0.0f32; planes * ho * wo];
        let xd = x[0].data();
        if out.len() >= 1 << 15 {
            out.par_chunks_mut(ho * wo)
                .zip(xd.par_chunks(h * w))
                .for_each(|(o, xp)| box3_plane(xp, h, w, o));
        } else {
            out.chunks_mut(ho * wo)
                .zip(xd.chunks(h * w))
                .for_each(|(o, xp)| box3_plane(xp, h, w, o));
        }
        Tensor::from_vec(&[s[0], s[1], ho, wo], out)
    }
    fn backward(&self, x: &[&Tensor], _y: &Tensor, g: &Tensor, dx: &mut [Option<&mut Tensor>]) {
        let Some(dx) = dx[0].as_deref_mut() else {
            return;
        };
        let (_, h, w) = nchw("avg_pool3x3", x[0].shape());
        let (ho, wo) = (h - 2, w - 2);
        let fold = |(d, gp): (&mut [f32], &[f32])| {
            for i in 0..ho {
                let gr = &gp[i * wo..(i + 1) * wo];
                for a in 0..3 {
                    let dr = &mut d[(i + a) * w..(i + a + 1) * w];
                    for b in 0..3 {
                        for (dv, &gv) in dr[b..b + wo].iter_mut().zip(gr) {
                            *dv += gv / 9.0;
                        }
                    }
                }
            }
        };
        if g.numel() >= 1 << 15 {
            dx.data_mut()
                .par_chunks_mut(h * w)
                .zip(g.data().par_chunks(ho * wo))
                .for_each(fold);
        } else {
            dx.data_mut()
                .chunks_mut(h * w)
                .zip(g.data().chunks(ho * wo))
                .for_each(fold);
        }
    }
    fn backward_reads_output(&self) -> bool {
        false
    }
    fn backward_reads_input(&self, _j: usize) -> bool {
        false
    }
}

/// Reference padding of one `[planes, h, w]` buffer.
pub fn pad_reference<F: Float>(
    x: &[F],
    planes: usize,
    h: usize,
    w: usize,
    pad: usize,
    reflect_mode: bool,
) -> Vec<F> {
    let (ho, wo) = (h + 2 * pad, w + 2 * pad);
    let mut out = vec![F::zero(); planes * ho * wo];
    for pl in 0..planes {
        for i in 0..ho {
            for j in 0..wo {
                let (si, sj) = (i as isize - pad as isize, j as isize - pad as isize);
                let v = if reflect_mode {
                    x[(pl * h + reflect(si, h)) * w + reflect(sj, w)]
                } else if si >= 0 && sj >= 0 && (si as usize) < h && (sj as usize) < w {
                    x[(pl * h + si as usize) * w + sj as usize]
                } else {
                    F::zero()
                };
                out[(pl * ho + i) * wo + j] = v;
            }
        }
    }
    out
}

/// Reference 3×3 mean pool of one `[planes, h, w]` buffer.
pub fn avg_pool3x3_reference<F: Float>(x: &[F], planes: usize, h: usize, w: usize) -> Vec<F> {
    let (ho, wo) = (h - 2, w - 2);
    let nine = F::from(9.0).unwrap();
    let mut out = vec![F::zero(); planes * ho * wo];
    for pl in 0..planes {
        for i in 0..ho {
            for j in 0..wo {
                let mut s = F::zero();
                for a in 0..3 {
                    for b in 0..3 {
                        s = s + x[(pl * h + i + a) * w + j + b];
                    }
                }
                out[(pl * ho + i) * wo + j] = s / nine;
            }
        }
    }
    out
}
