//! Fused SSIM term of Monodepth2 / TC-Depth (spec §5.3) on `[planes, H, W]` slices:
//! `clamp((1 − SSIM)/2, 0, 1)` with a reflection pad of 1 and 3×3 means.
//!
//! The forward performs the same f32 operations in the same order as the composite of
//! `reflection_pad2d → avg_pool3x3 → elementwise` (row-major 9-tap sums, `÷ 9`, then the
//! formula term by term), so it matches it to the last bit or so. The backward applies the chain
//! rule by hand:
//!
//! * per output pixel, the gradients with respect to the five pooled means
//!   `μx, μy, m_xx = mean(x²), m_yy, m_xy` (see [`grad_row_body`]);
//! * the pool adjoint (a 3×3 box sum of those maps on a zero-bordered buffer, `÷ 9`);
//! * `dx_pad = Gμx + 2·x·G_xx + y·G_xy`, `dy_pad = Gμy + 2·y·G_yy + x·G_xy`;
//! * the reflection fold back onto the unpadded planes.
//!
//! Rows are computed in parallel in the forward, planes in the backward; no reduction depends
//! on the split, so results do not depend on the thread count.

use rayon::prelude::*;

use super::simd::{Isa, isa, multiversion};

/// `C1 = 0.01²` (rounded to f32 as PyTorch does with the Python constant).
pub const C1: f32 = (0.01f64 * 0.01f64) as f32;
/// `C2 = 0.03²`.
pub const C2: f32 = (0.03f64 * 0.03f64) as f32;

/// The optional `dx`, `dy` slices of one plane.
type GradSlots<'a> = (Option<&'a mut [f32]>, Option<&'a mut [f32]>);

/// Read-only inputs of the pool-adjoint pass of one plane.
struct AdjointIn<'a> {
    /// Reflection-padded x, `(h+2)×(w+2)`.
    xp: &'a [f32],
    /// Reflection-padded y.
    yp: &'a [f32],
    /// The five zero-bordered gradient maps, `(h+4)×(w+4)` each.
    gm: &'a [f32],
    h: usize,
    w: usize,
}

/// Reflection-pads one plane by 1: `(h, w) → (h+2, w+2)`.
fn pad1(x: &[f32], h: usize, w: usize, out: &mut [f32]) {
    let wp = w + 2;
    for i in 0..h + 2 {
        let si = if i == 0 {
            1
        } else if i == h + 1 {
            h - 2
        } else {
            i - 1
        };
        let src = &x[si * w..(si + 1) * w];
        let row = &mut out[i * wp..(i + 1) * wp];
        row[1..=w].copy_from_slice(src);
        row[0] = src[1];
        row[w + 1] = src[w - 2];
    }
}

/// The five 3×3 sums of output row `i` into `s[0..5·w]` (x, y, xx, yy, xy), in PyTorch's order.
#[inline(always)]
fn sums_row(xp: &[f32], yp: &[f32], wp: usize, i: usize, s: &mut [f32]) {
    let w = wp - 2;
    let (sx, rest) = s.split_at_mut(w);
    let (sy, rest) = rest.split_at_mut(w);
    let (sxx, rest) = rest.split_at_mut(w);
    let (syy, sxy) = rest.split_at_mut(w);
    let sxy = &mut sxy[..w];
    for v in [&mut *sx, &mut *sy, &mut *sxx, &mut *syy, &mut *sxy] {
        v.fill(0.0);
    }
    for a in 0..3 {
        let xr = &xp[(i + a) * wp..(i + a + 1) * wp];
        let yr = &yp[(i + a) * wp..(i + a + 1) * wp];
        for b in 0..3 {
            let xs = &xr[b..b + w];
            let ys = &yr[b..b + w];
            for j in 0..w {
                let (xv, yv) = (xs[j], ys[j]);
                sx[j] += xv;
                sy[j] += yv;
                sxx[j] += xv * xv;
                syy[j] += yv * yv;
                sxy[j] += xv * yv;
            }
        }
    }
    for v in [sx, sy, sxx, syy, sxy] {
        for e in v.iter_mut() {
            *e /= 9.0;
        }
    }
}

#[inline(always)]
fn forward_row_body(xp: &[f32], yp: &[f32], wp: usize, i: usize, s: &mut [f32], out: &mut [f32]) {
    sums_row(xp, yp, wp, i, s);
    let w = wp - 2;
    for j in 0..w {
        let (mx, my) = (s[j], s[w + j]);
        let sig_x = s[2 * w + j] - mx * mx;
        let sig_y = s[3 * w + j] - my * my;
        let sig_xy = s[4 * w + j] - mx * my;
        let n = (2.0 * mx * my + C1) * (2.0 * sig_xy + C2);
        let d = (mx * mx + my * my + C1) * (sig_x + sig_y + C2);
        let v = (-(n / d) + 1.0) * 0.5;
        out[j] = v.clamp(0.0, 1.0);
    }
}
multiversion!(fn forward_row_isa(xp: &[f32], yp: &[f32], wp: usize, i: usize, s: &mut [f32], out: &mut [f32]) => forward_row_body);

/// Gradients of output row `i` with respect to the five pooled means, already `÷ 9` (the pool
/// adjoint's factor), into `s[5w..10w]` (order μx, μy, m_xx, m_yy, m_xy). `s[0..5w]` is scratch.
#[inline(always)]
fn grad_row_body(xp: &[f32], yp: &[f32], wp: usize, i: usize, g: &[f32], s: &mut [f32]) {
    sums_row(xp, yp, wp, i, s);
    let w = wp - 2;
    let (st, gs) = s.split_at_mut(5 * w);
    for j in 0..w {
        let (mx, my) = (st[j], st[w + j]);
        let sig_x = st[2 * w + j] - mx * mx;
        let sig_y = st[3 * w + j] - my * my;
        let sig_xy = st[4 * w + j] - mx * my;
        let a1 = 2.0 * mx * my + C1;
        let a2 = 2.0 * sig_xy + C2;
        let b1 = mx * mx + my * my + C1;
        let b2 = sig_x + sig_y + C2;
        let n = a1 * a2;
        let d = b1 * b2;
        let ssim = n / d;
        let pre = (-ssim + 1.0) * 0.5;
        // clamp passes the gradient on [0, 1] inclusive (PyTorch).
        let gpre = if (0.0..=1.0).contains(&pre) {
            g[j]
        } else {
            0.0
        };
        let g_s = -0.5 * gpre;
        let ga1 = g_s * a2 / d;
        let ga2 = g_s * a1 / d;
        let gb1 = -g_s * ssim / b1;
        let gb2 = -g_s * ssim / b2;
        let gmx = 2.0 * my * (ga1 - ga2) + 2.0 * mx * (gb1 - gb2);
        let gmy = 2.0 * mx * (ga1 - ga2) + 2.0 * my * (gb1 - gb2);
        gs[j] = gmx / 9.0;
        gs[w + j] = gmy / 9.0;
        gs[2 * w + j] = gb2 / 9.0;
        gs[3 * w + j] = gb2 / 9.0;
        gs[4 * w + j] = 2.0 * ga2 / 9.0;
    }
}
multiversion!(fn grad_row_isa(xp: &[f32], yp: &[f32], wp: usize, i: usize, g: &[f32], s: &mut [f32]) => grad_row_body);

/// Padded-domain gradient of padded row `q` from the zero-bordered maps `gm` (5 maps of
/// `(h+4)×(w+4)`): `dxp`, `dyp` of length `w+2`.
#[inline(always)]
fn adjoint_row_body(a_in: &AdjointIn, q: usize, acc: &mut [f32], dxp: &mut [f32], dyp: &mut [f32]) {
    let AdjointIn { xp, yp, gm, h, w } = *a_in;
    let (wp, wg) = (w + 2, w + 4);
    let map = (h + 4) * wg;
    for k in 0..5 {
        let a_k = &mut acc[k * wp..(k + 1) * wp];
        a_k.fill(0.0);
        for a in 0..3 {
            let r = &gm[k * map + (q + a) * wg..k * map + (q + a + 1) * wg];
            for b in 0..3 {
                for (o, &v) in a_k.iter_mut().zip(&r[b..b + wp]) {
                    *o += v;
                }
            }
        }
    }
    let xr = &xp[q * wp..(q + 1) * wp];
    let yr = &yp[q * wp..(q + 1) * wp];
    for j in 0..wp {
        let (gmx, gmy) = (acc[j], acc[wp + j]);
        let (gxx, gyy, gxy) = (acc[2 * wp + j], acc[3 * wp + j], acc[4 * wp + j]);
        dxp[j] = gmx + 2.0 * xr[j] * gxx + yr[j] * gxy;
        dyp[j] = gmy + 2.0 * yr[j] * gyy + xr[j] * gxy;
    }
}
multiversion!(fn adjoint_row_isa(a_in: &AdjointIn, q: usize, acc: &mut [f32], dxp: &mut [f32], dyp: &mut [f32]) => adjoint_row_body);

#[track_caller]
fn check(x: &[f32], y: &[f32], h: usize, w: usize) {
    assert!(
        h >= 2 && w >= 2 && x.len() == y.len() && x.len().is_multiple_of(h * w),
        "ssim: slices of {} and {} elements are not whole {h}×{w} planes (at least 2×2)",
        x.len(),
        y.len()
    );
}

/// Forward at instruction set `isa`: the SSIM term per pixel, same layout as `x`.
///
/// # Panics
/// If the slices are not whole `h × w` planes of equal length, or `h < 2` / `w < 2`.
#[track_caller]
pub fn forward_with(isa: Isa, x: &[f32], y: &[f32], h: usize, w: usize) -> Vec<f32> {
    check(x, y, h, w);
    let planes = x.len() / (h * w);
    let (hp, wp) = (h + 2, w + 2);
    let mut xp = vec![0.0f32; planes * hp * wp];
    let mut yp = vec![0.0f32; planes * hp * wp];
    for pl in 0..planes {
        pad1(
            &x[pl * h * w..(pl + 1) * h * w],
            h,
            w,
            &mut xp[pl * hp * wp..(pl + 1) * hp * wp],
        );
        pad1(
            &y[pl * h * w..(pl + 1) * h * w],
            h,
            w,
            &mut yp[pl * hp * wp..(pl + 1) * hp * wp],
        );
    }
    let mut out = vec![0.0f32; x.len()];
    let row = |(r, o): (usize, &mut [f32])| {
        let (pl, i) = (r / h, r % h);
        let mut s = vec![0.0f32; 5 * w];
        let xpp = &xp[pl * hp * wp..(pl + 1) * hp * wp];
        let ypp = &yp[pl * hp * wp..(pl + 1) * hp * wp];
        forward_row_isa(isa, xpp, ypp, wp, i, &mut s, o);
    };
    if x.len() >= super::PAR_MIN_ELEMS {
        out.par_chunks_mut(w)
            .enumerate()
            .with_min_len(8)
            .for_each(row);
    } else {
        out.chunks_mut(w).enumerate().for_each(row);
    }
    out
}

/// Forward at the default instruction set.
#[track_caller]
pub fn forward(x: &[f32], y: &[f32], h: usize, w: usize) -> Vec<f32> {
    forward_with(isa(), x, y, h, w)
}

/// Backward of one plane: accumulates into `dx`, `dy` where given.
#[allow(clippy::too_many_arguments)]
fn backward_plane(
    isa: Isa,
    x: &[f32],
    y: &[f32],
    g: &[f32],
    h: usize,
    w: usize,
    dx: Option<&mut [f32]>,
    dy: Option<&mut [f32]>,
) {
    let (hp, wp) = (h + 2, w + 2);
    let wg = w + 4;
    let map = (h + 4) * wg;
    let mut xp = vec![0.0f32; hp * wp];
    let mut yp = vec![0.0f32; hp * wp];
    pad1(x, h, w, &mut xp);
    pad1(y, h, w, &mut yp);
    // Zero-bordered gradient maps: map k, row i+2, column j+2 holds output pixel (i, j).
    let mut gm = vec![0.0f32; 5 * map];
    let mut s = vec![0.0f32; 10 * w];
    for i in 0..h {
        grad_row_isa(isa, &xp, &yp, wp, i, &g[i * w..(i + 1) * w], &mut s);
        for k in 0..5 {
            let dst = k * map + (i + 2) * wg + 2;
            gm[dst..dst + w].copy_from_slice(&s[(5 + k) * w..(6 + k) * w]);
        }
    }
    let mut acc = vec![0.0f32; 5 * wp];
    let mut dxp = vec![0.0f32; hp * wp];
    let mut dyp = vec![0.0f32; hp * wp];
    let a_in = AdjointIn {
        xp: &xp,
        yp: &yp,
        gm: &gm,
        h,
        w,
    };
    for q in 0..hp {
        let (a, b) = (
            &mut dxp[q * wp..(q + 1) * wp],
            &mut dyp[q * wp..(q + 1) * wp],
        );
        adjoint_row_isa(isa, &a_in, q, &mut acc, a, b);
    }
    for (d, dp) in [(dx, &dxp), (dy, &dyp)] {
        let Some(d) = d else { continue };
        for q in 0..hp {
            let i = if q == 0 {
                1
            } else if q == h + 1 {
                h - 2
            } else {
                q - 1
            };
            let src = &dp[q * wp..(q + 1) * wp];
            let row = &mut d[i * w..(i + 1) * w];
            for (o, &v) in row.iter_mut().zip(&src[1..=w]) {
                *o += v;
            }
            row[1] += src[0];
            row[w - 2] += src[w + 1];
        }
    }
}

/// Backward at instruction set `isa`: `dx += ∂/∂x ⟨g, ssim(x, y)⟩`, likewise `dy`.
///
/// # Panics
/// If the slices are not whole `h × w` planes of equal length.
#[allow(clippy::too_many_arguments)]
#[track_caller]
pub fn backward_with(
    isa: Isa,
    x: &[f32],
    y: &[f32],
    g: &[f32],
    h: usize,
    w: usize,
    dx: Option<&mut [f32]>,
    dy: Option<&mut [f32]>,
) {
    check(x, y, h, w);
    assert_eq!(g.len(), x.len(), "ssim backward: gradient length");
    let hw = h * w;
    let planes = x.len() / hw;
    let dxs: Vec<Option<&mut [f32]>> = match dx {
        Some(d) => d.chunks_mut(hw).map(Some).collect(),
        None => (0..planes).map(|_| None).collect(),
    };
    let dys: Vec<Option<&mut [f32]>> = match dy {
        Some(d) => d.chunks_mut(hw).map(Some).collect(),
        None => (0..planes).map(|_| None).collect(),
    };
    let jobs: Vec<_> = dxs.into_iter().zip(dys).enumerate().collect();
    let run = |(pl, (a, b)): (usize, GradSlots<'_>)| {
        let r = pl * hw..(pl + 1) * hw;
        backward_plane(isa, &x[r.clone()], &y[r.clone()], &g[r], h, w, a, b);
    };
    if x.len() >= super::PAR_MIN_ELEMS {
        jobs.into_par_iter().for_each(run);
    } else {
        jobs.into_iter().for_each(run);
    }
}

/// Backward at the default instruction set.
#[allow(clippy::too_many_arguments)]
#[track_caller]
pub fn backward(
    x: &[f32],
    y: &[f32],
    g: &[f32],
    h: usize,
    w: usize,
    dx: Option<&mut [f32]>,
    dy: Option<&mut [f32]>,
) {
    backward_with(isa(), x, y, g, h, w, dx, dy);
}
