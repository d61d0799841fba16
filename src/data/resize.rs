//! Image resampling for the data pipeline: Lanczos-3 with the kernel widened by the downscale
//! factor (PIL's `ANTIALIAS`, spec §3.5; not bit-exact, not required), and nearest-neighbour for
//! sparse depth maps. Pixel centres are at half-integers (`src = (dst + 0.5)·in/out − 0.5`).

use crate::tensor::Tensor;

fn lanczos3(x: f64) -> f64 {
    if x == 0.0 {
        return 1.0;
    }
    if x.abs() >= 3.0 {
        return 0.0;
    }
    let px = std::f64::consts::PI * x;
    3.0 * px.sin() * (px / 3.0).sin() / (px * px)
}

/// Per output index: first input index and normalised weights.
fn weights(n_in: usize, n_out: usize) -> Vec<(usize, Vec<f32>)> {
    let scale = n_in as f64 / n_out as f64;
    let filter_scale = scale.max(1.0);
    let support = 3.0 * filter_scale;
    (0..n_out)
        .map(|o| {
            let centre = (o as f64 + 0.5) * scale;
            let lo = ((centre - support).floor().max(0.0)) as usize;
            let hi = ((centre + support).ceil() as usize).min(n_in);
            let mut w: Vec<f64> = (lo..hi)
                .map(|i| lanczos3((i as f64 + 0.5 - centre) / filter_scale))
                .collect();
            let s: f64 = w.iter().sum();
            if s != 0.0 {
                w.iter_mut().for_each(|x| *x /= s);
            }
            (lo, w.into_iter().map(|x| x as f32).collect())
        })
        .collect()
}

/// Resizes a `[C, H, W]` image to `[C, out_h, out_w]` with Lanczos-3 (separable, horizontal first),
/// clamping to [0, 1].
///
/// # Panics
/// If the tensor is not 3-d or a target size is 0.
#[track_caller]
pub fn resize_lanczos(img: &Tensor, out_h: usize, out_w: usize) -> Tensor {
    assert!(
        img.ndim() == 3 && out_h > 0 && out_w > 0,
        "resize_lanczos: input {:?} → {out_h}×{out_w}",
        img.shape()
    );
    let (c, h, w) = (img.shape()[0], img.shape()[1], img.shape()[2]);
    if (h, w) == (out_h, out_w) {
        return img.clone();
    }
    let d = img.data();
    let wx = weights(w, out_w);
    let wy = weights(h, out_h);
    let mut tmp = vec![0f32; c * h * out_w];
    for ch in 0..c {
        for y in 0..h {
            let row = &d[(ch * h + y) * w..(ch * h + y + 1) * w];
            let out = &mut tmp[(ch * h + y) * out_w..(ch * h + y + 1) * out_w];
            for (o, (lo, ws)) in wx.iter().enumerate() {
                out[o] = ws.iter().zip(&row[*lo..]).map(|(a, b)| a * b).sum();
            }
        }
    }
    let mut out = vec![0f32; c * out_h * out_w];
    for ch in 0..c {
        for (oy, (lo, ws)) in wy.iter().enumerate() {
            let dst = &mut out[(ch * out_h + oy) * out_w..(ch * out_h + oy + 1) * out_w];
            for (k, wk) in ws.iter().enumerate() {
                let src = &tmp[(ch * h + lo + k) * out_w..(ch * h + lo + k + 1) * out_w];
                for (a, b) in dst.iter_mut().zip(src) {
                    *a += wk * b;
                }
            }
            dst.iter_mut().for_each(|v| *v = v.clamp(0.0, 1.0));
        }
    }
    Tensor::from_vec(&[c, out_h, out_w], out)
}

/// The image pyramid of the reference loader: scale 0 resized from the native image, scale s from
/// scale s − 1 (spec §3.5).
pub fn pyramid(img: &Tensor, height: usize, width: usize, scales: usize) -> Vec<Tensor> {
    let mut v = Vec::with_capacity(scales);
    let mut cur = resize_lanczos(img, height, width);
    for s in 0..scales {
        if s > 0 {
            cur = resize_lanczos(&cur, height >> s, width >> s);
        }
        v.push(cur.clone());
    }
    v
}

/// Nearest-neighbour resize of a `[H, W]` depth map (keeps invalid zeros as zeros, never blends
/// across depth edges).
///
/// # Panics
/// If the tensor is not 2-d.
#[track_caller]
pub fn resize_nearest(depth: &Tensor, out_h: usize, out_w: usize) -> Tensor {
    assert_eq!(
        depth.ndim(),
        2,
        "resize_nearest: expected [H, W], got {:?}",
        depth.shape()
    );
    let (h, w) = (depth.shape()[0], depth.shape()[1]);
    let d = depth.data();
    let mut out = Vec::with_capacity(out_h * out_w);
    for y in 0..out_h {
        let sy = (((y as f64 + 0.5) * h as f64 / out_h as f64) as usize).min(h - 1);
        for x in 0..out_w {
            let sx = (((x as f64 + 0.5) * w as f64 / out_w as f64) as usize).min(w - 1);
            out.push(d[sy * w + sx]);
        }
    }
    Tensor::from_vec(&[out_h, out_w], out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn constant_stays_constant_and_sizes_are_right() {
        let t = Tensor::full(&[3, 37, 121], 0.4);
        let r = resize_lanczos(&t, 12, 40);
        assert_eq!(r.shape(), &[3, 12, 40]);
        assert!(r.data().iter().all(|&v| (v - 0.4).abs() < 1e-5));
        let p = pyramid(&t, 16, 48, 4);
        assert_eq!(p[3].shape(), &[3, 2, 6]);
    }

    #[test]
    fn downscale_by_two_averages_a_ramp() {
        let w = 64;
        let t = Tensor::from_vec(&[1, 1, w], (0..w).map(|i| i as f32 / w as f32).collect());
        let r = resize_lanczos(&t, 1, w / 2);
        // Interior output o sits at input position 2o + 0.5.
        for o in 4..28 {
            let want = (2.0 * o as f32 + 0.5) / w as f32;
            assert!(
                (r.data()[o] - want).abs() < 2e-3,
                "{o}: {} vs {want}",
                r.data()[o]
            );
        }
    }

    #[test]
    fn nearest_and_flip() {
        let d = Tensor::from_vec(&[2, 4], vec![1., 2., 3., 4., 5., 6., 7., 8.]);
        assert_eq!(resize_nearest(&d, 1, 2).data(), &[6.0, 8.0]);
        assert_eq!(d.flip_last_axis().data(), &[4., 3., 2., 1., 8., 7., 6., 5.]);
    }
}
