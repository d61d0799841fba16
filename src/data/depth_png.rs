//! Depth maps as 16-bit grey PNG: `depth = value / scale`, 0 = invalid. KITTI's depth benchmark
//! (and `tcdepth synth`) use `scale = 256` (spec §6.3 "eigen_benchmark").

use std::path::Path;

use image::{DynamicImage, ImageBuffer, Luma};

use crate::error::{Error, Result};
use crate::tensor::Tensor;

/// KITTI depth-completion convention: metres · 256.
pub const KITTI_DEPTH_SCALE: f64 = 256.0;

/// Reads a 16-bit grey PNG as a `[H, W]` depth tensor (`value / scale`, 0 stays 0).
pub fn read_depth_png(path: &Path, scale: f64) -> Result<Tensor> {
    let img = image::open(path).map_err(|e| Error::Image {
        path: path.to_path_buf(),
        reason: e.to_string(),
    })?;
    let img = match img {
        DynamicImage::ImageLuma16(i) => i,
        other => {
            return Err(Error::Image {
                path: path.to_path_buf(),
                reason: format!("depth PNG must be 16-bit grey, got {:?}", other.color()),
            });
        }
    };
    let (w, h) = (img.width() as usize, img.height() as usize);
    let data = img
        .pixels()
        .map(|p| (p.0[0] as f64 / scale) as f32)
        .collect();
    Ok(Tensor::from_vec(&[h, w], data))
}

/// Writes a `[H, W]` (or `[1, H, W]`) depth tensor as 16-bit PNG: `round(depth · scale)` clamped to
/// 65535; non-positive or non-finite depths are written as 0 (invalid).
///
/// # Panics
/// If the tensor is not `[H, W]` or `[1, H, W]`.
#[track_caller]
pub fn write_depth_png(path: &Path, depth: &Tensor, scale: f64) -> Result<()> {
    let (h, w) = match depth.shape() {
        [h, w] | [1, h, w] => (*h, *w),
        s => panic!("write_depth_png: expected [H, W] or [1, H, W], got {s:?}"),
    };
    let d = depth.data();
    let img: ImageBuffer<Luma<u16>, Vec<u16>> = ImageBuffer::from_fn(w as u32, h as u32, |x, y| {
        let v = d[y as usize * w + x as usize] as f64;
        let q = if v.is_finite() && v > 0.0 {
            (v * scale).round().clamp(0.0, 65535.0) as u16
        } else {
            0
        };
        Luma([q])
    });
    img.save(path).map_err(|e| Error::Image {
        path: path.to_path_buf(),
        reason: e.to_string(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn roundtrip_quantises_to_one_over_scale() {
        let scratch = tempfile::tempdir().unwrap();
        let dir = scratch.path();
        let p = dir.join("d.png");
        let t = Tensor::from_vec(&[2, 3], vec![0.0, 1.0, 12.3456, 80.0, -1.0, 300.0]);
        write_depth_png(&p, &t, 256.0).unwrap();
        let r = read_depth_png(&p, 256.0).unwrap();
        assert_eq!(r.shape(), &[2, 3]);
        assert_eq!(r.data()[0], 0.0);
        assert!((r.data()[2] - 12.3456).abs() <= 0.5 / 256.0 + 1e-6);
        assert_eq!(r.data()[4], 0.0);
        assert!((r.data()[5] - 65535.0 / 256.0).abs() < 1e-4, "clamped");
        // 8-bit PNGs are refused with the path.
        Tensor::zeros(&[3, 2, 2]).to_rgb_image().save(&p).unwrap();
        let e = read_depth_png(&p, 256.0).unwrap_err().to_string();
        assert!(e.contains("d.png") && e.contains("16-bit"), "{e}");
    }
}
