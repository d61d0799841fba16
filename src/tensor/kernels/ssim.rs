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
//! The backward streams the five gradient maps through a three-row ring (nothing of plane size
//! but the two padded inputs), in two bands of rows per plane. Rows are computed in parallel
//! in the forward, planes and bands in the backward; no reduction depends on the split, so
//! results do not depend on the thread count.

use rayon::prelude::*;

use super::simd::{Isa, isa, multiversion};

/// `C1 = 0.01²` (rounded to f32 as PyTorch does with the Python constant).
pub const C1: f32 = (0.01f64 * 0.01f64) as f32;
/// `C2 = 0.03²`.
pub const C2: f32 = (0.03f64 * 0.03f64) as f32;

/// The optional `dx`, `dy` slices of one plane.
type GradSlots<'a> = (Option<&'a mut [f32]>, Option<&'a mut [f32]>);

/// Read-only inputs of the pool-adjoint pass of one padded row.
#[derive(Clone, Copy)]
struct AdjointIn<'a> {
    /// Reflection-padded x, `(h+2)×(w+2)`.
    xp: &'a [f32],
    /// Reflection-padded y.
    yp: &'a [f32],
    /// Rows `q, q+1, q+2` of the five zero-bordered gradient maps (`(h+4)×(w+4)` each; map
    /// row `i + 2`, column `j + 2` holds output pixel `(i, j)`), `5·(w+4)` floats per row.
    rows: [&'a [f32]; 3],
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
        // Two divisions instead of nine (`ssim` itself stays `n / d`, as in the forward, so
        // the clamp mask is the forward's): 1/b1 = b2/d, 1/b2 = b1/d, ÷ 9 as × (1/9).
        let g_s = -0.5 * gpre;
        let inv_d = 1.0 / d;
        let ga1 = g_s * a2 * inv_d;
        let ga2 = g_s * a1 * inv_d;
        let t = -g_s * ssim * inv_d;
        let gb1 = t * b2;
        let gb2 = t * b1;
        const NINTH: f32 = 1.0 / 9.0;
        out[0][l] = (2.0 * my * (ga1 - ga2) + 2.0 * mx * (gb1 - gb2)) * NINTH;
        out[1][l] = (2.0 * mx * (ga1 - ga2) + 2.0 * my * (gb1 - gb2)) * NINTH;
        out[2][l] = gb2 * NINTH;
        out[3][l] = gb2 * NINTH;
        out[4][l] = 2.0 * ga2 * NINTH;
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

/// Padded-domain gradient of padded row `q` from rows `q, q+1, q+2` of the zero-bordered maps
/// (`rows[a]` holds the 5 maps' row `q + a`, `w + 4` each): `dxp`, `dyp` of length `w+2`.
#[inline(always)]
fn adjoint_row_body(a_in: &AdjointIn, q: usize, acc: &mut [f32], dxp: &mut [f32], dyp: &mut [f32]) {
    let AdjointIn { xp, yp, rows, w } = *a_in;
    let (wp, wg) = (w + 2, w + 4);
    // Separable 3×3 box sum: column sums of the three rows, then three adjacent columns.
    // `acc` holds the five `w + 2` sums, then the five `w + 4` column sums.
    let (acc, col) = acc.split_at_mut(5 * wp);
    for (((c, &r0), &r1), &r2) in col.iter_mut().zip(rows[0]).zip(rows[1]).zip(rows[2]) {
        *c = r0 + r1 + r2;
    }
    for k in 0..5 {
        let a_k = &mut acc[k * wp..(k + 1) * wp];
        let c = &col[k * wg..(k + 1) * wg];
        for (j, o) in a_k.iter_mut().enumerate() {
            *o = c[j] + c[j + 1] + c[j + 2];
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

/// Forward at the level in use ([`isa`]): the SSIM term per pixel, same layout as `x`.
///
/// # Panics
/// If the slices are not whole `h × w` planes of equal length, or `h < 2` / `w < 2`.
#[track_caller]
pub fn forward(x: &[f32], y: &[f32], h: usize, w: usize) -> Vec<f32> {
    check(x, y, h, w);
    let isa = isa();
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

/// Padded rows `q0..q1` of one plane's backward: accumulates into the rows of `dx`, `dy` (where
/// given) that these padded rows fold onto — `d_rows` is rows `first_row..` of the plane.
///
/// The five gradient maps are streamed through a ring of three rows (the pool adjoint of padded
/// row `q` reads map rows `q..q+3`), so nothing of plane size is stored; a band recomputes its
/// two halo rows. Each gradient element receives its contributions in padded-row order (e.g.
/// row 1: reflected row 0, then row 2), whatever the bands, so the result does not depend on
/// the split.
fn backward_band(
    isa: Isa,
    plane: &PaddedPlane,
    (q0, q1): (usize, usize),
    first_row: usize,
    (mut dx, mut dy): GradSlots<'_>,
) {
    let PaddedPlane { xp, yp, g, h, w } = *plane;
    let wp = w + 2;
    let wg = w + 4;
    // Ring slot r % 3 holds map row r: 5 maps × (w + 4), borders stay zero.
    let mut ring = vec![0.0f32; 3 * 5 * wg];
    let mut s = vec![0.0f32; 5 * w];
    let mut acc = vec![0.0f32; 5 * wp + 5 * wg];
    let mut dxp = vec![0.0f32; wp];
    let mut dyp = vec![0.0f32; wp];
    let mut fill = |ring: &mut [f32], r: usize| {
        let slot = &mut ring[(r % 3) * 5 * wg..(r % 3 + 1) * 5 * wg];
        if (2..h + 2).contains(&r) {
            let i = r - 2;
            grad_row_isa(isa, xp, yp, wp, i, &g[i * w..(i + 1) * w], &mut s);
            for k in 0..5 {
                slot[k * wg + 2..k * wg + 2 + w].copy_from_slice(&s[k * w..(k + 1) * w]);
            }
        } else {
            slot.fill(0.0);
        }
    };
    fill(&mut ring, q0);
    fill(&mut ring, q0 + 1);
    for q in q0..q1 {
        fill(&mut ring, q + 2);
        let slot = |r: usize| &ring[(r % 3) * 5 * wg..(r % 3 + 1) * 5 * wg];
        let a_in = AdjointIn {
            xp,
            yp,
            rows: [slot(q), slot(q + 1), slot(q + 2)],
            w,
        };
        adjoint_row_isa(isa, &a_in, q, &mut acc, &mut dxp, &mut dyp);
        // Fold padded row q back onto the plane (reflection: row 0 → 1, row h+1 → h−2).
        let i = if q == 0 {
            1
        } else if q == h + 1 {
            h - 2
        } else {
            q - 1
        };
        for (d, src) in [(dx.as_deref_mut(), &dxp), (dy.as_deref_mut(), &dyp)] {
            let Some(d) = d else { continue };
            let row = &mut d[(i - first_row) * w..(i - first_row + 1) * w];
            for (o, &v) in row.iter_mut().zip(&src[1..=w]) {
                *o += v;
            }
            row[1] += src[0];
            row[w - 2] += src[w + 1];
        }
    }
}

/// One plane's inputs for [`backward_band`]: `x` and `y` reflection-padded by one (`xp`, `yp`,
/// `(h + 2) × (w + 2)`), and the cotangent `g` (`h × w`).
#[derive(Clone, Copy)]
struct PaddedPlane<'a> {
    xp: &'a [f32],
    yp: &'a [f32],
    g: &'a [f32],
    h: usize,
    w: usize,
}

/// Backward of one `h × w` plane: accumulates into `dx`, `dy` where given, in two bands of
/// padded rows (run in parallel when `parallel`; the result is the same either way, see
/// [`backward_band`]).
fn backward_plane(
    isa: Isa,
    (x, y, g): (&[f32], &[f32], &[f32]),
    (h, w): (usize, usize),
    (dx, dy): GradSlots<'_>,
    parallel: bool,
) {
    let (hp, wp) = (h + 2, w + 2);
    let mut xp = vec![0.0f32; hp * wp];
    let mut yp = vec![0.0f32; hp * wp];
    pad1(x, h, w, &mut xp);
    pad1(y, h, w, &mut yp);
    // Band split at padded row k: band 0 folds onto rows 0..k−1 (incl. the reflected row 1),
    // band 1 onto rows k−1..h (incl. the reflected row h−2); needs 3 ≤ k ≤ h − 1.
    let k = hp / 2;
    let plane = PaddedPlane {
        xp: &xp,
        yp: &yp,
        g,
        h,
        w,
    };
    if h < 8 {
        backward_band(isa, &plane, (0, hp), 0, (dx, dy));
        return;
    }
    fn split(d: Option<&mut [f32]>, at: usize) -> GradSlots<'_> {
        match d {
            Some(d) => {
                let (a, b) = d.split_at_mut(at);
                (Some(a), Some(b))
            }
            None => (None, None),
        }
    }
    let ((dx0, dx1), (dy0, dy1)) = (split(dx, (k - 1) * w), split(dy, (k - 1) * w));
    let plane = &plane;
    let band0 = || backward_band(isa, plane, (0, k), 0, (dx0, dy0));
    let band1 = || backward_band(isa, plane, (k, hp), k - 1, (dx1, dy1));
    if parallel {
        rayon::join(band0, band1);
    } else {
        band0();
        band1();
    }
}

/// Backward at the level in use ([`isa`]): `dx += ∂/∂x ⟨g, ssim(x, y)⟩`, likewise `dy`.
///
/// # Panics
/// If the slices are not whole `h × w` planes of equal length.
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
    check(x, y, h, w);
    assert_eq!(g.len(), x.len(), "ssim backward: gradient length");
    let isa = isa();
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
    let parallel = x.len() >= super::PAR_MIN_ELEMS;
    let run = |(pl, (a, b)): (usize, GradSlots<'_>)| {
        let r = pl * hw..(pl + 1) * hw;
        let maps = (&x[r.clone()], &y[r.clone()], &g[r]);
        backward_plane(isa, maps, (h, w), (a, b), parallel);
    };
    if parallel {
        jobs.into_par_iter().for_each(run);
    } else {
        jobs.into_iter().for_each(run);
    }
}
