//! Writing results: colour-mapped disparity PNGs, 16-bit depth PNGs, `.npy` depth, coloured point
//! clouds (`.ply`) per frame and fused over frames.
//!
//! | item | what |
//! |---|---|
//! | [`colormap`] | magma from its published anchor colours, luminance helper |
//! | [`disparity_to_rgb`], [`write_disparity_png`] | disparity → magma image, normalised like Monodepth2's demo (`vmin` = min, `vmax` = 95th percentile) |
//! | [`write_depth_png16`] | `round(depth · scale)` as 16-bit grey (0 = invalid); KITTI scale 256 |
//! | [`write_depth_npy`], [`read_depth_npy`] | float32 `.npy` `[H, W]` |
//! | [`colorize`] | any map → colour image over a fixed `[min, max]` (so a colour bar can tell the values) |
//! | [`plot`] | report figures: line plots, bar charts with error bars, image grids with a colour bar, flicker slices |
//! | [`gif`] | looping animated GIF89a of same-size frames (fixed 256-colour palette, LZW), for flicker views |
//! | [`ply`] | [`PointCloud`](ply::PointCloud), back-projection from depth + K + image, fusion with 4×4 poses, PLY writer/reader |

pub mod colormap;
pub mod gif;
pub mod plot;
pub mod ply;

use std::path::Path;

use image::RgbImage;

use crate::data::npy::{NpyArray, read_npy, write_npy};
use crate::error::{Error, Result};
use crate::metrics::plane_dims;
use crate::tensor::Tensor;

pub use colormap::{MAGMA_ANCHORS, magma, magma_table, relative_luminance};
pub use ply::{PlyFormat, PointCloud, backproject, fuse, read_ply, write_ply};

/// Colour-maps a disparity map (`[H, W]`, leading unit axes allowed) with magma: `t = (d − vmin) /
/// (vmax − vmin)` with `vmin` = the minimum and `vmax` = the 95th percentile of the finite values
/// (Monodepth2's `test_simple.py` convention), clamped to [0, 1]. Non-finite values are black.
pub fn disparity_to_rgb(disp: &Tensor) -> Result<RgbImage> {
    plane_dims(disp, "disparity")?;
    let d = disp.data();
    let mut finite: Vec<f32> = d.iter().copied().filter(|v| v.is_finite()).collect();
    if finite.is_empty() {
        return Err(Error::Data(
            "disparity: no finite value to colour-map".into(),
        ));
    }
    finite.sort_by(f32::total_cmp);
    let vmin = finite[0] as f64;
    // numpy percentile (linear interpolation between closest ranks)
    let pos = 0.95 * (finite.len() - 1) as f64;
    let (lo, hi) = (pos.floor() as usize, pos.ceil() as usize);
    let vmax = finite[lo] as f64 + (pos - lo as f64) * (finite[hi] as f64 - finite[lo] as f64);
    let span = if vmax > vmin { vmax - vmin } else { 1.0 };
    colorize(disp, magma, vmin, vmin + span)
}

/// Colour-maps a map (`[H, W]`, leading unit axes allowed) with `cmap` at `t = (v − min) / (max −
/// min)`, clamped to [0, 1]; non-finite values are black. Unlike [`disparity_to_rgb`] the range is
/// the caller's, so several maps (and a colour bar) share one scale.
///
/// # Errors
/// [`Error::Data`] for a shape that is not one map, or a range without finite `min < max`.
pub fn colorize(map: &Tensor, cmap: fn(f64) -> [u8; 3], min: f64, max: f64) -> Result<RgbImage> {
    let (h, w) = plane_dims(map, "colorize")?;
    if !(min.is_finite() && max.is_finite() && min < max) {
        return Err(Error::Data(format!(
            "colorize: range [{min}, {max}] is not finite min < max"
        )));
    }
    let d = map.data();
    Ok(RgbImage::from_fn(w as u32, h as u32, |x, y| {
        let v = d[y as usize * w + x as usize];
        if v.is_finite() {
            image::Rgb(cmap((v as f64 - min) / (max - min)))
        } else {
            image::Rgb([0, 0, 0])
        }
    }))
}

/// Writes [`disparity_to_rgb`] of `disp` as a PNG.
pub fn write_disparity_png(path: &Path, disp: &Tensor) -> Result<()> {
    disparity_to_rgb(disp)?
        .save(path)
        .map_err(|e| Error::Image {
            path: path.to_path_buf(),
            reason: e.to_string(),
        })
}

/// Writes depth (`[H, W]`, leading unit axes allowed) as 16-bit PNG, `round(depth · scale)`
/// clamped to 65535, non-positive / non-finite = 0 (see [`crate::data::depth_png`]; `scale` 256 is
/// KITTI's convention, i.e. 1/256 m steps up to 256 m).
pub fn write_depth_png16(path: &Path, depth: &Tensor, scale: f64) -> Result<()> {
    let (h, w) = plane_dims(depth, "depth")?;
    crate::data::depth_png::write_depth_png(path, &depth.reshape(&[h, w]), scale)
}

/// Writes depth (`[H, W]`, leading unit axes allowed) as a float32 `[H, W]` `.npy`.
pub fn write_depth_npy(path: &Path, depth: &Tensor) -> Result<()> {
    let (h, w) = plane_dims(depth, "depth")?;
    write_npy(path, &NpyArray::f32(&[h, w], depth.data().to_vec()))
}

/// Reads a `.npy` holding one map (`[H, W]` or with leading unit axes) as an `[H, W]` tensor.
pub fn read_depth_npy(path: &Path) -> Result<Tensor> {
    let a = read_npy(path)?;
    let v = a.to_f32().ok_or_else(|| {
        Error::Data(format!(
            "{}: object array, expected a numeric map",
            path.display()
        ))
    })?;
    let t = Tensor::from_vec(&[v.len()], v);
    let s = &a.shape;
    if s.len() < 2 || s[..s.len() - 2].iter().any(|&d| d != 1) {
        return Err(Error::Data(format!(
            "{}: shape {s:?}, expected one map [H, W] (optionally with leading 1-axes)",
            path.display()
        )));
    }
    Ok(t.into_reshape(&[s[s.len() - 2], s[s.len() - 1]]))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn disparity_png_uses_magma_ends() {
        let disp = Tensor::from_vec(&[2, 3], vec![0.0, 0.1, 0.2, 0.3, 0.4, 10.0]);
        let img = disparity_to_rgb(&disp).unwrap();
        assert_eq!(img.get_pixel(0, 0).0, magma(0.0));
        assert_eq!(img.get_pixel(2, 1).0, magma(1.0)); // above the 95th percentile → clamped
        let scratch = tempfile::tempdir().unwrap();
        let p = scratch.path().join("d.png");
        write_disparity_png(&p, &disp).unwrap();
        let back = image::open(&p).unwrap().to_rgb8();
        assert_eq!(back, img);
        assert!(disparity_to_rgb(&Tensor::full(&[1, 2], f32::NAN)).is_err());
    }

    #[test]
    fn depth_npy_and_png_round_trip() {
        let d = Tensor::from_vec(&[1, 2, 3], vec![0.0, 1.5, 2.25, 80.0, 3.0, 7.0]);
        let scratch = tempfile::tempdir().unwrap();
        let p = scratch.path().join("d.npy");
        write_depth_npy(&p, &d).unwrap();
        assert_eq!(read_depth_npy(&p).unwrap(), d.reshape(&[2, 3]));
        let q = scratch.path().join("d16.png");
        write_depth_png16(&q, &d, 256.0).unwrap();
        let r = crate::data::depth_png::read_depth_png(&q, 256.0).unwrap();
        assert_eq!(r, d.reshape(&[2, 3]));
        write_npy(&p, &NpyArray::f32(&[2, 2, 3], vec![0.0; 12])).unwrap();
        let e = read_depth_npy(&p).unwrap_err().to_string();
        assert!(e.contains("d.npy") && e.contains("[2, 2, 3]"), "{e}");
    }
}
