//! Pooling kernels on NCHW planes: max-pool with arg-max indices, global average pool.
//!
//! Work is split over the `N·C` planes (one plane per task, in order), so results never depend
//! on the thread count.

use rayon::prelude::*;

/// Geometry of a square max-pool: kernel `k`, stride `s`, padding `p` (ceil_mode off, dilation 1).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct PoolGeom {
    /// Input height.
    pub h: usize,
    /// Input width.
    pub w: usize,
    /// Kernel size.
    pub k: usize,
    /// Stride.
    pub s: usize,
    /// Padding (−∞).
    pub p: usize,
    /// Output height `⌊(h + 2p − k)/s⌋ + 1`.
    pub oh: usize,
    /// Output width.
    pub ow: usize,
}

impl PoolGeom {
    /// The geometry, or `None` if PyTorch would reject it (`k = 0`, `s = 0`, `p > k/2`, or the
    /// window larger than the padded input).
    pub fn new(h: usize, w: usize, k: usize, s: usize, p: usize) -> Option<PoolGeom> {
        if k == 0 || s == 0 || 2 * p > k || h + 2 * p < k || w + 2 * p < k {
            return None;
        }
        Some(PoolGeom {
            h,
            w,
            k,
            s,
            p,
            oh: (h + 2 * p - k) / s + 1,
            ow: (w + 2 * p - k) / s + 1,
        })
    }
}

/// Max over each window of one plane; `arg` receives the flat in-plane index of the winner (the
/// first in row-major window order on ties; NaN wins, as in PyTorch).
fn max_pool_plane(g: &PoolGeom, x: &[f32], y: &mut [f32], arg: &mut [u32]) {
    for oy in 0..g.oh {
        let y0 = (oy * g.s) as isize - g.p as isize;
        let (ylo, yhi) = (y0.max(0) as usize, ((y0 + g.k as isize) as usize).min(g.h));
        for ox in 0..g.ow {
            let x0 = (ox * g.s) as isize - g.p as isize;
            let (xlo, xhi) = (x0.max(0) as usize, ((x0 + g.k as isize) as usize).min(g.w));
            let mut best = f32::NEG_INFINITY;
            let mut bi = ylo * g.w + xlo;
            for iy in ylo..yhi {
                for ix in xlo..xhi {
                    let v = x[iy * g.w + ix];
                    if v > best || v.is_nan() {
                        best = v;
                        bi = iy * g.w + ix;
                        if v.is_nan() {
                            break;
                        }
                    }
                }
            }
            y[oy * g.ow + ox] = best;
            arg[oy * g.ow + ox] = bi as u32;
        }
    }
}

/// Max-pool of `planes` planes: returns the output and the arg-max indices (flat, per plane).
pub fn max_pool(g: &PoolGeom, x: &[f32], planes: usize) -> (Vec<f32>, Vec<u32>) {
    let (ip, op) = (g.h * g.w, g.oh * g.ow);
    let mut y = vec![0.0f32; planes * op];
    let mut arg = vec![0u32; planes * op];
    let f = |(i, (yp, ap)): (usize, (&mut [f32], &mut [u32]))| {
        max_pool_plane(g, &x[i * ip..(i + 1) * ip], yp, ap)
    };
    if x.len() >= 1 << 15 {
        y.par_chunks_mut(op)
            .zip(arg.par_chunks_mut(op))
            .enumerate()
            .for_each(f);
    } else {
        y.chunks_mut(op)
            .zip(arg.chunks_mut(op))
            .enumerate()
            .for_each(f);
    }
    (y, arg)
}

/// `dx[plane, arg] += g` for every output element.
pub fn max_pool_backward(g: &PoolGeom, gy: &[f32], arg: &[u32], dx: &mut [f32]) {
    let (ip, op) = (g.h * g.w, g.oh * g.ow);
    let f = |(i, d): (usize, &mut [f32])| {
        for (gv, &a) in gy[i * op..(i + 1) * op]
            .iter()
            .zip(&arg[i * op..(i + 1) * op])
        {
            d[a as usize] += gv;
        }
    };
    if dx.len() >= 1 << 15 {
        dx.par_chunks_mut(ip).enumerate().for_each(f);
    } else {
        dx.chunks_mut(ip).enumerate().for_each(f);
    }
}

/// Mean of each plane of `plane` elements.
pub fn global_avg(x: &[f32], plane: usize) -> Vec<f32> {
    let f = |c: &[f32]| (super::reduce::sum(c) as f64 / plane as f64) as f32;
    if x.len() >= 1 << 15 {
        x.par_chunks(plane).map(f).collect()
    } else {
        x.chunks(plane).map(f).collect()
    }
}

/// `dx[plane i] += g[i] / plane`.
pub fn global_avg_backward(gy: &[f32], plane: usize, dx: &mut [f32]) {
    let f = |(d, &gv): (&mut [f32], &f32)| {
        let v = gv / plane as f32;
        d.iter_mut().for_each(|e| *e += v);
    };
    if dx.len() >= 1 << 15 {
        dx.par_chunks_mut(plane).zip(gy.par_iter()).for_each(f);
    } else {
        dx.chunks_mut(plane).zip(gy.iter()).for_each(f);
    }
}
