//! Training augmentation (spec §4.2): horizontal flip of the whole sample (p = 0.5) and colour
//! jitter (p = 0.5) with torchvision `ColorJitter` semantics — brightness, contrast, saturation
//! ∈ U(0.8, 1.2), hue ∈ U(−0.1, 0.1), the four applied in a random order, clipping after each.
//! TC-Depth draws the jitter independently for each of the 3 frames (a quirk kept here); a frame's
//! jitter is the same at all 4 scales. Images are float `[3, H, W]` in [0, 1] (PIL's 8-bit
//! rounding between ops is not reproduced).

use crate::tensor::{Rng, Tensor};

/// One frame's jitter parameters.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ColorJitter {
    pub brightness: f32,
    pub contrast: f32,
    pub saturation: f32,
    pub hue: f32,
    /// Order of the ops: 0 brightness, 1 contrast, 2 saturation, 3 hue.
    pub order: [u8; 4],
}

impl ColorJitter {
    /// Draws parameters (ranges of spec §4.2).
    pub fn sample(rng: &mut Rng) -> ColorJitter {
        let mut order = [0u8, 1, 2, 3];
        for i in (1..4).rev() {
            let j = rng.below(i + 1);
            order.swap(i, j);
        }
        ColorJitter {
            brightness: rng.uniform(0.8, 1.2) as f32,
            contrast: rng.uniform(0.8, 1.2) as f32,
            saturation: rng.uniform(0.8, 1.2) as f32,
            hue: rng.uniform(-0.1, 0.1) as f32,
            order,
        }
    }

    /// Applies the jitter to a `[3, H, W]` image.
    ///
    /// # Panics
    /// If the image is not `[3, H, W]`.
    #[track_caller]
    pub fn apply(&self, img: &Tensor) -> Tensor {
        assert!(
            img.ndim() == 3 && img.shape()[0] == 3,
            "ColorJitter::apply: expected [3, H, W], got {:?}",
            img.shape()
        );
        let n = img.shape()[1] * img.shape()[2];
        let mut d = img.data().to_vec();
        let luma = |d: &[f32], i: usize| 0.299 * d[i] + 0.587 * d[n + i] + 0.114 * d[2 * n + i];
        for op in self.order {
            match op {
                0 => d
                    .iter_mut()
                    .for_each(|v| *v = (*v * self.brightness).clamp(0.0, 1.0)),
                1 => {
                    let mean = (0..n).map(|i| luma(&d, i) as f64).sum::<f64>() / n as f64;
                    let (c, m) = (self.contrast, mean as f32);
                    d.iter_mut()
                        .for_each(|v| *v = (*v * c + m * (1.0 - c)).clamp(0.0, 1.0));
                }
                2 => {
                    let s = self.saturation;
                    for i in 0..n {
                        let l = luma(&d, i);
                        for ch in 0..3 {
                            let v = &mut d[ch * n + i];
                            *v = (*v * s + l * (1.0 - s)).clamp(0.0, 1.0);
                        }
                    }
                }
                _ => {
                    for i in 0..n {
                        let (h, s, v) = rgb_to_hsv(d[i], d[n + i], d[2 * n + i]);
                        let (r, g, b) = hsv_to_rgb((h + self.hue).rem_euclid(1.0), s, v);
                        d[i] = r;
                        d[n + i] = g;
                        d[2 * n + i] = b;
                    }
                }
            }
        }
        Tensor::from_vec(img.shape(), d)
    }
}

/// RGB → HSV, all in [0, 1].
pub fn rgb_to_hsv(r: f32, g: f32, b: f32) -> (f32, f32, f32) {
    let max = r.max(g).max(b);
    let min = r.min(g).min(b);
    let delta = max - min;
    let s = if max > 0.0 { delta / max } else { 0.0 };
    let h = if delta == 0.0 {
        0.0
    } else if max == r {
        ((g - b) / delta).rem_euclid(6.0) / 6.0
    } else if max == g {
        ((b - r) / delta + 2.0) / 6.0
    } else {
        ((r - g) / delta + 4.0) / 6.0
    };
    (h, s, max)
}

/// HSV → RGB, all in [0, 1].
pub fn hsv_to_rgb(h: f32, s: f32, v: f32) -> (f32, f32, f32) {
    let h6 = (h * 6.0).rem_euclid(6.0);
    let i = h6.floor();
    let f = h6 - i;
    let (p, q, t) = (v * (1.0 - s), v * (1.0 - s * f), v * (1.0 - s * (1.0 - f)));
    match i as u32 {
        0 => (v, t, p),
        1 => (q, v, p),
        2 => (p, v, t),
        3 => (p, q, v),
        4 => (t, p, v),
        _ => (v, p, q),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn hsv_roundtrip() {
        for (r, g, b) in [
            (0.2, 0.5, 0.9),
            (1.0, 0.0, 0.0),
            (0.3, 0.3, 0.3),
            (0.9, 0.8, 0.1),
        ] {
            let (h, s, v) = rgb_to_hsv(r, g, b);
            let (r2, g2, b2) = hsv_to_rgb(h, s, v);
            assert!((r - r2).abs() < 1e-5 && (g - g2).abs() < 1e-5 && (b - b2).abs() < 1e-5);
        }
    }

    #[test]
    fn identity_jitter_is_identity_and_grey_ignores_hue() {
        let img = Tensor::rand_uniform(&[3, 4, 5], 0.0, 1.0, 1);
        let j = ColorJitter {
            brightness: 1.0,
            contrast: 1.0,
            saturation: 1.0,
            hue: 0.0,
            order: [3, 2, 1, 0],
        };
        assert!(j.apply(&img).max_abs_diff(&img) < 1e-5);
        let grey = Tensor::full(&[3, 2, 2], 0.5);
        let j = ColorJitter { hue: 0.07, ..j };
        assert!(j.apply(&grey).max_abs_diff(&grey) < 1e-6);
        let j = ColorJitter {
            brightness: 1.2,
            ..j
        };
        assert!((j.apply(&grey).data()[0] - 0.6).abs() < 1e-6);
    }
}
