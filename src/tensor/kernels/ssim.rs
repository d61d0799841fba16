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

/// Lanes per register-resident block of the row kernels.
const L: usize = 16;

/// The five 3×3 means (x, y, xx, yy, xy) of output pixels `(i, j0 .. j0+N)`, summed in PyTorch's
/// order (row-major over the window, from 0) and then `÷ 9`. With `N` fixed the accumulators
/// stay in registers.
#[inline(always)]
fn means<const N: usize>(xp: &[f32], yp: &[f32], wp: usize, i: usize, j0: usize) -> [[f32; N]; 5] {
    let mut acc = [[0.0f32; N]; 5];
    for a in 0..3 {
        let o = (i + a) * wp + j0;
        let xr = &xp[o..o + N + 2];
        let yr = &yp[o..o + N + 2];
        for b in 0..3 {
            for l in 0..N {
                let (xv, yv) = (xr[b + l], yr[b + l]);
                acc[0][l] += xv;
                acc[1][l] += yv;
                acc[2][l] += xv * xv;
                acc[3][l] += yv * yv;
                acc[4][l] += xv * yv;
            }
        }
    }
    for m in acc.iter_mut() {
        for v in m.iter_mut() {
            *v /= 9.0;
        }
    }
    acc
}

#[inline(always)]
fn forward_lanes<const N: usize>(
    xp: &[f32],
    yp: &[f32],
    wp: usize,
    i: usize,
    j0: usize,
    out: &mut [f32],
) {
    let m = means::<N>(xp, yp, wp, i, j0);
    let out = &mut out[j0..j0 + N];
    for l in 0..N {
        let (mx, my) = (m[0][l], m[1][l]);
        let sig_x = m[2][l] - mx * mx;
        let sig_y = m[3][l] - my * my;
        let sig_xy = m[4][l] - mx * my;
        let n = (2.0 * mx * my + C1) * (2.0 * sig_xy + C2);
        let d = (mx * mx + my * my + C1) * (sig_x + sig_y + C2);
        let v = (-(n / d) + 1.0) * 0.5;
        out[l] = v.clamp(0.0, 1.0);
    }
}

#[inline(always)]
fn forward_row_body(xp: &[f32], yp: &[f32], wp: usize, i: usize, out: &mut [f32]) {
    let w = wp - 2;
    let mut j0 = 0;
    while j0 + L <= w {
        forward_lanes::<L>(xp, yp, wp, i, j0, out);
        j0 += L;
    }
    while j0 < w {
        forward_lanes::<1>(xp, yp, wp, i, j0, out);
        j0 += 1;
    }
}
multiversion!(fn forward_row_isa(xp: &[f32], yp: &[f32], wp: usize, i: usize, out: &mut [f32]) => forward_row_body);

/// Gradients of pixels `(i, j0 .. j0+N)` with respect to the five pooled means, already `÷ 9`
/// (the pool adjoint's factor), into `gs[k·w + j]` (order μx, μy, m_xx, m_yy, m_xy).
#[inline(always)]
fn grad_lanes<const N: usize>(
    xp: &[f32],
    yp: &[f32],
    wp: usize,
    i: usize,
    j0: usize,
    g: &[f32],
    gs: &mut [f32],
) {
    let w = wp - 2;
    let m = means::<N>(xp, yp, wp, i, j0);
    let g = &g[j0..j0 + N];
    let mut out = [[0.0f32; N]; 5];
    for l in 0..N {
        let (mx, my) = (m[0][l], m[1][l]);
        let sig_x = m[2][l] - mx * mx;
        let sig_y = m[3][l] - my * my;
        let sig_xy = m[4][l] - mx * my;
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
            g[l]
        } else {
            0.0
        };
        let g_s = -0.5 * gpre;
        let ga1 = g_s * a2 / d;
        let ga2 = g_s * a1 / d;
        let gb1 = -g_s * ssim / b1;
        let gb2 = -g_s * ssim / b2;
        out[0][l] = (2.0 * my * (ga1 - ga2) + 2.0 * mx * (gb1 - gb2)) / 9.0;
        out[1][l] = (2.0 * mx * (ga1 - ga2) + 2.0 * my * (gb1 - gb2)) / 9.0;
        out[2][l] = gb2 / 9.0;
        out[3][l] = gb2 / 9.0;
        out[4][l] = 2.0 * ga2 / 9.0;
    }
    for (k, o) in out.iter().enumerate() {
        gs[k * w + j0..k * w + j0 + N].copy_from_slice(o);
    }
}

/// Gradients of output row `i` with respect to the five pooled means into `gs[0..5w]`.
#[inline(always)]
fn grad_row_body(xp: &[f32], yp: &[f32], wp: usize, i: usize, g: &[f32], gs: &mut [f32]) {
    let w = wp - 2;
    let mut j0 = 0;
    while j0 + L <= w {
        grad_lanes::<L>(xp, yp, wp, i, j0, g, gs);
        j0 += L;
    }
    while j0 < w {
        grad_lanes::<1>(xp, yp, wp, i, j0, g, gs);
        j0 += 1;
    }
}
multiversion!(fn grad_row_isa(xp: &[f32], yp: &[f32], wp: usize, i: usize, g: &[f32], gs: &mut [f32]) => grad_row_body);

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
        let xpp = &xp[pl * hp * wp..(pl + 1) * hp * wp];
        let ypp = &yp[pl * hp * wp..(pl + 1) * hp * wp];
        forward_row_isa(isa, xpp, ypp, wp, i, o);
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
    let mut s = vec![0.0f32; 5 * w];
    for i in 0..h {
        grad_row_isa(isa, &xp, &yp, wp, i, &g[i * w..(i + 1) * w], &mut s);
        for k in 0..5 {
            let dst = k * map + (i + 2) * wg + 2;
            gm[dst..dst + w].copy_from_slice(&s[k * w..(k + 1) * w]);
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
