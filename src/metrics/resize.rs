//! Bilinear resize with half-pixel centres and clamped (replicated) edges, for evaluation.
//!
//! Forward formula, per axis (in → out samples, scale = in / out):
//! `src = (dst + 0.5)·scale − 0.5`; `i0 = ⌊src⌋`, `λ = src − i0`; if `i0 < 0` then `i0 = 0, λ = 0`;
//! if `i0 ≥ in − 1` then `i0 = in − 1, λ = 0`; `i1 = min(i0 + 1, in − 1)`;
//! `y = (1 − λ)·x[i0] + λ·x[i1]`. Separable: a horizontal pass over the needed source rows, then a
//! vertical blend of two horizontally resized rows, both in `f32` with `f32` weights.
//!
//! This is OpenCV's `cv2.resize(src, (W, H), interpolation=cv2.INTER_LINEAR)` for float32 images
//! (Eigen evaluation, spec §7.1; OpenCV computes the same taps, clamps the same way, and blends
//! horizontally first) and PyTorch's `F.interpolate(x, (H, W), mode="bilinear",
//! align_corners=False)` without a `scale_factor` (TCM, spec §3.5, §7.2). The two agree for up-
//! and down-sampling: neither low-pass filters when shrinking (no antialias). Only the last
//! float32 rounding can differ from either library (their weights are rounded slightly differently).
//! Same-size resizing returns the input exactly (λ = 0 everywhere).

use crate::error::Result;
use crate::metrics::plane_dims;
use crate::tensor::Tensor;

/// One output sample's taps along an axis: `(i0, i1, w0, w1)`.
fn taps(n_in: usize, n_out: usize) -> Vec<(usize, usize, f32, f32)> {
    let scale = n_in as f64 / n_out as f64;
    (0..n_out)
        .map(|d| {
            let src = ((d as f64 + 0.5) * scale - 0.5) as f32;
            let mut i0 = src.floor() as i64;
            let mut lambda = src - i0 as f32;
            if i0 < 0 {
                i0 = 0;
                lambda = 0.0;
            }
            if i0 >= n_in as i64 - 1 {
                i0 = n_in as i64 - 1;
                lambda = 0.0;
            }
            let i0 = i0 as usize;
            let i1 = (i0 + 1).min(n_in - 1);
            (i0, i1, 1.0 - lambda, lambda)
        })
        .collect()
}

/// Resizes one row-major `h × w` plane to `out_h × out_w` (see the module doc for the formula).
///
/// # Panics
/// If `src.len() != h·w` or any size is zero.
#[track_caller]
pub fn resize_plane(src: &[f32], h: usize, w: usize, out_h: usize, out_w: usize) -> Vec<f32> {
    assert!(
        h > 0 && w > 0 && out_h > 0 && out_w > 0,
        "resize_plane: zero size (in {h}x{w}, out {out_h}x{out_w})"
    );
    assert_eq!(
        src.len(),
        h * w,
        "resize_plane: input has {} values but is declared {h}x{w}",
        src.len()
    );
    if h == out_h && w == out_w {
        return src.to_vec();
    }
    let tx = taps(w, out_w);
    let ty = taps(h, out_h);
    // Horizontal pass, row by row, cached for the (at most two) source rows each output row needs.
    let hrow = |r: usize, buf: &mut Vec<f32>| {
        buf.clear();
        let row = &src[r * w..(r + 1) * w];
        buf.extend(
            tx.iter()
                .map(|&(i0, i1, a0, a1)| row[i0] * a0 + row[i1] * a1),
        );
    };
    let mut out = Vec::with_capacity(out_h * out_w);
    let (mut r0, mut r1) = (usize::MAX, usize::MAX);
    let (mut b0, mut b1) = (Vec::with_capacity(out_w), Vec::with_capacity(out_w));
    for &(i0, i1, w0, w1) in &ty {
        if r0 != i0 {
            if r1 == i0 {
                std::mem::swap(&mut b0, &mut b1);
                r0 = r1;
                r1 = usize::MAX;
            } else {
                hrow(i0, &mut b0);
                r0 = i0;
            }
        }
        if r1 != i1 {
            hrow(i1, &mut b1);
            r1 = i1;
        }
        out.extend(b0.iter().zip(&b1).map(|(&p, &q)| p * w0 + q * w1));
    }
    out
}

/// Resizes a single map (`[H, W]` or with leading unit axes) to `[out_h, out_w]`, keeping the
/// leading unit axes. See the module doc for the exact convention.
pub fn resize_bilinear(src: &Tensor, out_h: usize, out_w: usize) -> Result<Tensor> {
    let (h, w) = plane_dims(src, "resize_bilinear input")?;
    if out_h == 0 || out_w == 0 {
        return Err(crate::error::Error::Data(format!(
            "resize_bilinear: output size {out_h}x{out_w} is empty"
        )));
    }
    let mut shape = src.shape().to_vec();
    let n = shape.len();
    shape[n - 2] = out_h;
    shape[n - 1] = out_w;
    Ok(Tensor::from_vec(
        &shape,
        resize_plane(src.data(), h, w, out_h, out_w),
    ))
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The textbook formula evaluated directly per output pixel in f64.
    fn reference(src: &[f32], h: usize, w: usize, oh: usize, ow: usize) -> Vec<f64> {
        let coord = |d: usize, n_in: usize, n_out: usize| {
            let s = (d as f64 + 0.5) * n_in as f64 / n_out as f64 - 0.5;
            let s = s.clamp(0.0, (n_in - 1) as f64);
            let i0 = s.floor() as usize;
            let i1 = (i0 + 1).min(n_in - 1);
            (i0, i1, s - i0 as f64)
        };
        let mut out = vec![];
        for y in 0..oh {
            let (y0, y1, ly) = coord(y, h, oh);
            for x in 0..ow {
                let (x0, x1, lx) = coord(x, w, ow);
                let v = |r: usize, c: usize| src[r * w + c] as f64;
                let top = v(y0, x0) * (1.0 - lx) + v(y0, x1) * lx;
                let bot = v(y1, x0) * (1.0 - lx) + v(y1, x1) * lx;
                out.push(top * (1.0 - ly) + bot * ly);
            }
        }
        out
    }

    #[test]
    fn hand_values_upsample_2x() {
        // 1×2 → 1×4: src = (d+0.5)/2 − 0.5 = −0.25, 0.25, 0.75, 1.25 → clamped 0, 0.25, 0.75, 1.
        let out = resize_plane(&[0.0, 4.0], 1, 2, 1, 4);
        assert_eq!(out, vec![0.0, 1.0, 3.0, 4.0]);
    }

    #[test]
    fn hand_values_downsample_2x_is_box_average() {
        let out = resize_plane(&[1.0, 3.0, 5.0, 7.0], 1, 4, 1, 2);
        assert_eq!(out, vec![2.0, 6.0]);
    }

    #[test]
    fn identity_and_constant() {
        let src: Vec<f32> = (0..12).map(|i| i as f32 * 0.37).collect();
        assert_eq!(resize_plane(&src, 3, 4, 3, 4), src);
        let c = vec![2.5f32; 35];
        assert!(resize_plane(&c, 5, 7, 13, 3).iter().all(|&v| v == 2.5));
    }

    #[test]
    fn matches_direct_formula() {
        for &(h, w, oh, ow) in &[
            (5, 7, 13, 3),
            (192, 64, 375, 124),
            (9, 9, 4, 17),
            (1, 5, 3, 2),
        ] {
            let src: Vec<f32> = (0..h * w)
                .map(|i| ((i * 7919) % 101) as f32 * 0.1)
                .collect();
            let got = resize_plane(&src, h, w, oh, ow);
            let want = reference(&src, h, w, oh, ow);
            for (g, r) in got.iter().zip(&want) {
                assert!(
                    (*g as f64 - r).abs() < 1e-4,
                    "{h}x{w}->{oh}x{ow}: {g} vs {r}"
                );
            }
        }
    }
}
