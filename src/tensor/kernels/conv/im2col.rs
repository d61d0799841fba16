//! The **Im2col** algorithm: patches copied out, then one faer GEMM per image; col2im for the
//! input gradient (see the [module docs](super)).

use rayon::prelude::*;

use super::geom::{Geom, is_pointwise};
use crate::tensor::kernels::gemm::{Operand, gemm};

/// `col[(c·kh + ky)·kw + kx][oy·ow + ox] = x[c, iy, ix]` (0 in the padding) for one image.
fn im2col(g: &Geom, x: &[f32], col: &mut [f32]) {
    let p = g.out_plane();
    let fill = |(row, dst): (usize, &mut [f32])| {
        let c = row / (g.kh * g.kw);
        let ky = (row / g.kw) % g.kh;
        let kx = row % g.kw;
        let xc = &x[c * g.in_plane()..(c + 1) * g.in_plane()];
        let (lo, hi) = g.valid_ox(kx);
        for oy in 0..g.oh {
            let d = &mut dst[oy * g.ow..(oy + 1) * g.ow];
            let iy = g.iy(oy, ky);
            if iy < 0 || iy >= g.h as isize {
                d.fill(0.0);
                continue;
            }
            let src = &xc[iy as usize * g.w..(iy as usize + 1) * g.w];
            d[..lo].fill(0.0);
            d[hi..].fill(0.0);
            let x0 = g.ix(lo, kx) as usize;
            if g.stride.1 == 1 {
                d[lo..hi].copy_from_slice(&src[x0..x0 + (hi - lo)]);
            } else {
                for (i, v) in d[lo..hi].iter_mut().enumerate() {
                    *v = src[x0 + i * g.stride.1];
                }
            }
        }
    };
    if col.len() >= 1 << 15 && rayon::current_num_threads() > 1 {
        col.par_chunks_mut(p).enumerate().for_each(fill);
    } else {
        col.chunks_mut(p).enumerate().for_each(fill);
    }
}

/// The adjoint of [`im2col`]: `dx[c, iy, ix] += col[(c,ky,kx), (oy,ox)]` for one image.
fn col2im(g: &Geom, col: &[f32], dx: &mut [f32]) {
    let p = g.out_plane();
    let kk = g.kh * g.kw;
    let add = |(c, dxc): (usize, &mut [f32])| {
        for ky in 0..g.kh {
            for kx in 0..g.kw {
                let src = &col[(c * kk + ky * g.kw + kx) * p..][..p];
                let (lo, hi) = g.valid_ox(kx);
                if lo >= hi {
                    continue;
                }
                let x0 = g.ix(lo, kx) as usize;
                for oy in 0..g.oh {
                    let iy = g.iy(oy, ky);
                    if iy < 0 || iy >= g.h as isize {
                        continue;
                    }
                    let d = &mut dxc[iy as usize * g.w..(iy as usize + 1) * g.w];
                    let s = &src[oy * g.ow + lo..oy * g.ow + hi];
                    if g.stride.1 == 1 {
                        for (a, b) in d[x0..x0 + (hi - lo)].iter_mut().zip(s) {
                            *a += b;
                        }
                    } else {
                        for (i, b) in s.iter().enumerate() {
                            d[x0 + i * g.stride.1] += b;
                        }
                    }
                }
            }
        }
    };
    if dx.len() >= 1 << 14 && rayon::current_num_threads() > 1 {
        dx.par_chunks_mut(g.in_plane()).enumerate().for_each(add);
    } else {
        dx.chunks_mut(g.in_plane()).enumerate().for_each(add);
    }
}

/// The im2col buffer for `g` (empty for pointwise convolutions, which use the image itself).
fn col_buffer(g: &Geom) -> Vec<f32> {
    if is_pointwise(g) {
        Vec::new()
    } else {
        vec![0.0f32; g.k() * g.out_plane()]
    }
}

/// The `[k, p]` patch matrix of image `xb`: the image itself for pointwise convolutions, else
/// its im2col copy in `col`.
fn patches<'a>(g: &Geom, xb: &'a [f32], col: &'a mut [f32]) -> &'a [f32] {
    if is_pointwise(g) {
        xb
    } else {
        im2col(g, xb, col);
        col
    }
}

pub(super) fn forward(g: &Geom, x: &[f32], wt: &[f32], bias: Option<&[f32]>) -> Vec<f32> {
    let (p, k) = (g.out_plane(), g.k());
    let mut out = vec![0.0f32; g.n * g.o * p];
    let mut col = col_buffer(g);
    for b in 0..g.n {
        let xb = &x[b * g.c * g.in_plane()..(b + 1) * g.c * g.in_plane()];
        let ob = &mut out[b * g.o * p..(b + 1) * g.o * p];
        let cm = patches(g, xb, &mut col);
        gemm(
            ob,
            g.o,
            p,
            Operand::n(wt, g.o, k),
            Operand::n(cm, k, p),
            1.0,
            false,
        );
        if let Some(bias) = bias {
            for (row, &bv) in ob.chunks_mut(p.max(1)).zip(bias) {
                row.iter_mut().for_each(|v| *v += bv);
            }
        }
    }
    out
}

pub(super) fn backward_input(g: &Geom, gy: &[f32], wt: &[f32], dx: &mut [f32]) {
    let (p, k) = (g.out_plane(), g.k());
    let mut col = col_buffer(g);
    for b in 0..g.n {
        let gb = &gy[b * g.o * p..(b + 1) * g.o * p];
        let db = &mut dx[b * g.c * g.in_plane()..(b + 1) * g.c * g.in_plane()];
        if is_pointwise(g) {
            gemm(
                db,
                k,
                p,
                Operand::t(wt, g.o, k),
                Operand::n(gb, g.o, p),
                1.0,
                true,
            );
        } else {
            gemm(
                &mut col,
                k,
                p,
                Operand::t(wt, g.o, k),
                Operand::n(gb, g.o, p),
                1.0,
                false,
            );
            col2im(g, &col, db);
        }
    }
}

pub(super) fn backward_weight(g: &Geom, gy: &[f32], x: &[f32], dw: &mut [f32]) {
    let (p, k) = (g.out_plane(), g.k());
    let mut col = col_buffer(g);
    for b in 0..g.n {
        let xb = &x[b * g.c * g.in_plane()..(b + 1) * g.c * g.in_plane()];
        let gb = &gy[b * g.o * p..(b + 1) * g.o * p];
        let cm = patches(g, xb, &mut col);
        gemm(
            dw,
            g.o,
            k,
            Operand::n(gb, g.o, p),
            Operand::t(cm, k, p),
            1.0,
            true,
        );
    }
}
