//! Resizing kernels on NCHW planes: bilinear (PyTorch `F.interpolate(mode='bilinear')`, both
//! `align_corners` values, any scale) and nearest ×2 upsampling.
//!
//! Source coordinate of destination index `d` (input size `n_in`, output `n_out`):
//! * `align_corners = true`: `s = d·(n_in − 1)/(n_out − 1)` (0 when `n_out = 1`);
//! * `align_corners = false`: `s = max(0, (d + 0.5)·n_in/n_out − 0.5)`.
//!
//! Then `i0 = ⌊s⌋`, `i1 = min(i0 + 1, n_in − 1)`, `λ = s − i0` and the value is
//! `(1−λ)·x[i0] + λ·x[i1]`, separably in rows and columns (rows outer, as PyTorch).
//! Work is split over planes, so results never depend on the thread count.

use rayon::prelude::*;

/// One axis of a bilinear resize: for each output index, `(i0, i1, λ)`.
pub fn bilinear_taps(n_in: usize, n_out: usize, align_corners: bool) -> Vec<(usize, usize, f32)> {
    (0..n_out)
        .map(|d| {
            let s = if align_corners {
                if n_out > 1 {
                    d as f32 * ((n_in as f32 - 1.0) / (n_out as f32 - 1.0))
                } else {
                    0.0
                }
            } else {
                ((d as f32 + 0.5) * (n_in as f32 / n_out as f32) - 0.5).max(0.0)
            };
            let i0 = (s as usize).min(n_in - 1);
            let i1 = (i0 + 1).min(n_in - 1);
            (i0, i1, s - i0 as f32)
        })
        .collect()
}

/// Planes for `planes` of `ih×iw` resized to `oh×ow`.
pub fn bilinear(
    x: &[f32],
    planes: usize,
    (ih, iw): (usize, usize),
    (oh, ow): (usize, usize),
    align_corners: bool,
) -> Vec<f32> {
    let rows = bilinear_taps(ih, oh, align_corners);
    let cols = bilinear_taps(iw, ow, align_corners);
    let mut y = vec![0.0f32; planes * oh * ow];
    let f = |(i, yp): (usize, &mut [f32])| {
        let xp = &x[i * ih * iw..(i + 1) * ih * iw];
        for (oy, &(r0, r1, ly)) in rows.iter().enumerate() {
            let (a, b) = (&xp[r0 * iw..(r0 + 1) * iw], &xp[r1 * iw..(r1 + 1) * iw]);
            let ky = 1.0 - ly;
            for (v, &(c0, c1, lx)) in yp[oy * ow..(oy + 1) * ow].iter_mut().zip(&cols) {
                let kx = 1.0 - lx;
                *v = ky * (kx * a[c0] + lx * a[c1]) + ly * (kx * b[c0] + lx * b[c1]);
            }
        }
    };
    if y.len() >= 1 << 15 {
        y.par_chunks_mut(oh * ow).enumerate().for_each(f);
    } else {
        y.chunks_mut(oh * ow).enumerate().for_each(f);
    }
    y
}

/// `dx += bilinearᵀ(gy)`: each output gradient is scattered to its four taps.
pub fn bilinear_backward(
    gy: &[f32],
    planes: usize,
    (ih, iw): (usize, usize),
    (oh, ow): (usize, usize),
    align_corners: bool,
    dx: &mut [f32],
) {
    let rows = bilinear_taps(ih, oh, align_corners);
    let cols = bilinear_taps(iw, ow, align_corners);
    let f = |(i, dp): (usize, &mut [f32])| {
        let gp = &gy[i * oh * ow..(i + 1) * oh * ow];
        for (oy, &(r0, r1, ly)) in rows.iter().enumerate() {
            let ky = 1.0 - ly;
            for (&gv, &(c0, c1, lx)) in gp[oy * ow..(oy + 1) * ow].iter().zip(&cols) {
                let kx = 1.0 - lx;
                let (ga, gb) = (ky * gv, ly * gv);
                dp[r0 * iw + c0] += kx * ga;
                dp[r0 * iw + c1] += lx * ga;
                dp[r1 * iw + c0] += kx * gb;
                dp[r1 * iw + c1] += lx * gb;
            }
        }
    };
    let _ = planes;
    if dx.len() >= 1 << 15 {
        dx.par_chunks_mut(ih * iw).enumerate().for_each(f);
    } else {
        dx.chunks_mut(ih * iw).enumerate().for_each(f);
    }
}

/// Nearest ×2 upsampling: `y[2i+a, 2j+b] = x[i, j]`.
pub fn nearest2x(x: &[f32], planes: usize, (h, w): (usize, usize)) -> Vec<f32> {
    let mut y = vec![0.0f32; planes * 4 * h * w];
    let f = |(r, yr): (usize, &mut [f32])| {
        // r indexes input rows over all planes; yr holds the two output rows.
        let src = &x[r * w..(r + 1) * w];
        let (top, bot) = yr.split_at_mut(2 * w);
        for (j, &v) in src.iter().enumerate() {
            top[2 * j] = v;
            top[2 * j + 1] = v;
        }
        bot.copy_from_slice(top);
    };
    if y.len() >= 1 << 15 {
        y.par_chunks_mut(4 * w).enumerate().for_each(f);
    } else {
        y.chunks_mut(4 * w).enumerate().for_each(f);
    }
    y
}

/// `dx[i, j] += Σ_{a,b} gy[2i+a, 2j+b]`.
pub fn nearest2x_backward(gy: &[f32], (_h, w): (usize, usize), dx: &mut [f32]) {
    let f = |(r, dr): (usize, &mut [f32])| {
        let g = &gy[r * 4 * w..(r + 1) * 4 * w];
        let (top, bot) = g.split_at(2 * w);
        for (j, d) in dr.iter_mut().enumerate() {
            *d += (top[2 * j] + top[2 * j + 1]) + (bot[2 * j] + bot[2 * j + 1]);
        }
    };
    if dx.len() >= 1 << 15 {
        dx.par_chunks_mut(w).enumerate().for_each(f);
    } else {
        dx.chunks_mut(w).enumerate().for_each(f);
    }
}
