//! Conversion between [`Tensor`]s and `image` buffers, and image files on disk.
//!
//! Colour images become `[3, H, W]` tensors in `[0, 1]` (uint8 / 255, as the reference loader does);
//! grey images become `[1, H, W]`. Writing clamps to `[0, 1]` and rounds to the nearest level.

use std::path::Path;

use image::{GrayImage, ImageBuffer, Luma, RgbImage};

use super::Tensor;
use crate::error::{Error, Result};

impl Tensor {
    /// An RGB image as a `[3, H, W]` tensor in `[0, 1]`.
    pub fn from_rgb_image(img: &RgbImage) -> Tensor {
        let (w, h) = (img.width() as usize, img.height() as usize);
        let mut data = vec![0.0f32; 3 * h * w];
        for (i, p) in img.pixels().enumerate() {
            for c in 0..3 {
                data[c * h * w + i] = p.0[c] as f32 / 255.0;
            }
        }
        Tensor::from_vec(&[3, h, w], data)
    }

    /// A grey image as a `[1, H, W]` tensor in `[0, 1]`.
    pub fn from_gray_image(img: &GrayImage) -> Tensor {
        let (w, h) = (img.width() as usize, img.height() as usize);
        let data = img.pixels().map(|p| p.0[0] as f32 / 255.0).collect();
        Tensor::from_vec(&[1, h, w], data)
    }

    /// A `[3, H, W]` tensor (values in `[0, 1]`, clamped) as an RGB image.
    ///
    /// # Panics
    /// If the tensor is not `[3, H, W]`.
    #[track_caller]
    pub fn to_rgb_image(&self) -> RgbImage {
        assert!(
            self.ndim() == 3 && self.shape()[0] == 3,
            "to_rgb_image: expected [3, H, W], got {:?}",
            self.shape()
        );
        let (h, w) = (self.shape()[1], self.shape()[2]);
        let d = self.data();
        ImageBuffer::from_fn(w as u32, h as u32, |x, y| {
            let i = y as usize * w + x as usize;
            image::Rgb([0, 1, 2].map(|c| to_u8(d[c * h * w + i])))
        })
    }

    /// A `[1, H, W]` or `[H, W]` tensor (values in `[0, 1]`, clamped) as a grey image.
    ///
    /// # Panics
    /// If the tensor has another shape.
    #[track_caller]
    pub fn to_gray_image(&self) -> GrayImage {
        let (h, w) = match self.shape() {
            [1, h, w] | [h, w] => (*h, *w),
            s => panic!("to_gray_image: expected [1, H, W] or [H, W], got {s:?}"),
        };
        let d = self.data();
        ImageBuffer::from_fn(w as u32, h as u32, |x, y| {
            Luma([to_u8(d[y as usize * w + x as usize])])
        })
    }
}

fn to_u8(v: f32) -> u8 {
    (v.clamp(0.0, 1.0) * 255.0).round() as u8
}

/// Decodes an image file. JPEG goes through a strict decoder: `image` conceals corrupt or
/// truncated entropy-coded data (grey blocks, exit 0), which would train or evaluate on garbage.
pub fn open_image(path: &Path) -> Result<image::DynamicImage> {
    let err = |reason: String| Error::Image {
        path: path.to_path_buf(),
        reason,
    };
    let bytes = std::fs::read(path).map_err(|e| Error::io(path, e))?;
    if image::guess_format(&bytes).ok() != Some(image::ImageFormat::Jpeg) {
        return image::load_from_memory(&bytes).map_err(|e| err(e.to_string()));
    }
    use zune_core::colorspace::ColorSpace;
    let options = zune_core::options::DecoderOptions::default()
        .set_strict_mode(true)
        .jpeg_set_out_colorspace(ColorSpace::RGB);
    let mut dec = zune_jpeg::JpegDecoder::new_with_options(
        zune_core::bytestream::ZCursor::new(bytes.as_slice()),
        options,
    );
    let pixels = dec
        .decode()
        .map_err(|e| err(format!("corrupt JPEG data: {e:?}")))?;
    let (w, h) = dec
        .dimensions()
        .ok_or_else(|| err("JPEG without dimensions".into()))?;
    let rgb = RgbImage::from_raw(w as u32, h as u32, pixels).ok_or_else(|| {
        err(format!(
            "JPEG decoded to the wrong number of bytes for {w}×{h}"
        ))
    })?;
    Ok(image::DynamicImage::ImageRgb8(rgb))
}

/// Reads an image file (PNG, JPEG, PGM/PPM) as a `[3, H, W]` RGB tensor in `[0, 1]`; grey files are
/// replicated to three channels.
pub fn load_rgb(path: &Path) -> Result<Tensor> {
    let img = open_image(path)?;
    Ok(Tensor::from_rgb_image(&img.to_rgb8()))
}

/// Reads an image file as a `[1, H, W]` grey tensor in `[0, 1]`.
pub fn load_gray(path: &Path) -> Result<Tensor> {
    let img = open_image(path)?;
    Ok(Tensor::from_gray_image(&img.to_luma8()))
}

/// Writes a `[3, H, W]` tensor as an image file (format from the extension).
pub fn save_rgb(t: &Tensor, path: &Path) -> Result<()> {
    t.to_rgb_image().save(path).map_err(|e| Error::Image {
        path: path.to_path_buf(),
        reason: e.to_string(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rgb_roundtrip_is_exact_on_u8_levels() {
        let img = RgbImage::from_fn(5, 3, |x, y| image::Rgb([x as u8 * 40, y as u8 * 70, 255]));
        let t = Tensor::from_rgb_image(&img);
        assert_eq!(t.shape(), &[3, 3, 5]);
        assert_eq!(t.at(&[2, 1, 1]), 1.0);
        assert_eq!(t.to_rgb_image(), img);
    }

    #[test]
    fn corrupt_file_names_the_path() {
        let scratch = tempfile::tempdir().unwrap();
        let dir = scratch.path();
        let p = dir.join("broken.png");
        std::fs::write(&p, b"not a png").unwrap();
        let e = load_rgb(&p).unwrap_err().to_string();
        assert!(e.contains("broken.png"), "{e}");
        // A JPEG cut in its entropy-coded data decodes to an error, not to grey blocks.
        let img = RgbImage::from_fn(64, 48, |x, y| image::Rgb([(x * 4) as u8, (y * 5) as u8, 9]));
        let jpg = dir.join("cut.jpg");
        img.save(&jpg).unwrap();
        assert_eq!(load_rgb(&jpg).unwrap().shape(), &[3, 48, 64]);
        let bytes = std::fs::read(&jpg).unwrap();
        std::fs::write(&jpg, &bytes[..bytes.len() * 2 / 3]).unwrap();
        let e = load_rgb(&jpg).unwrap_err().to_string();
        assert!(e.contains("cut.jpg") && e.contains("JPEG"), "{e}");
    }
}
