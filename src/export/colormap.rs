//! The magma colour map (matplotlib, Smith & van der Walt 2015) for disparity images.
//!
//! Built from its published definition points: the nine equally spaced sRGB colours of magma at
//! t = 0, 1/8, …, 1 (as `magma(9)` of viridisLite lists them, `#000004 … #FCFDBF`), joined by
//! linear interpolation in sRGB. Between the anchors this stays within a few 8-bit units of
//! matplotlib's 256-entry table; lightness rises monotonically from black-violet to pale yellow
//! (tested in luminance).

/// The nine anchors of magma at t = k/8, sRGB 8-bit.
pub const MAGMA_ANCHORS: [[u8; 3]; 9] = [
    [0x00, 0x00, 0x04],
    [0x1d, 0x11, 0x47],
    [0x51, 0x12, 0x7c],
    [0x82, 0x26, 0x81],
    [0xb6, 0x36, 0x79],
    [0xe6, 0x51, 0x64],
    [0xfb, 0x88, 0x61],
    [0xfe, 0xc2, 0x87],
    [0xfc, 0xfd, 0xbf],
];

/// The magma colour at `t ∈ [0, 1]` (clamped; NaN maps to 0).
pub fn magma(t: f64) -> [u8; 3] {
    let t = if t.is_nan() { 0.0 } else { t.clamp(0.0, 1.0) };
    let x = t * (MAGMA_ANCHORS.len() - 1) as f64;
    let i = (x.floor() as usize).min(MAGMA_ANCHORS.len() - 2);
    let f = x - i as f64;
    let (a, b) = (MAGMA_ANCHORS[i], MAGMA_ANCHORS[i + 1]);
    std::array::from_fn(|c| (a[c] as f64 + f * (b[c] as f64 - a[c] as f64)).round() as u8)
}

/// A 256-entry lookup table of [`magma`] (entry j = `magma(j / 255)`).
pub fn magma_table() -> [[u8; 3]; 256] {
    std::array::from_fn(|j| magma(j as f64 / 255.0))
}

/// Relative luminance (Rec. 709 / sRGB primaries) of an 8-bit sRGB colour, linearised first.
pub fn relative_luminance(c: [u8; 3]) -> f64 {
    let lin = |v: u8| {
        let s = v as f64 / 255.0;
        if s <= 0.04045 {
            s / 12.92
        } else {
            ((s + 0.055) / 1.055).powf(2.4)
        }
    };
    0.2126 * lin(c[0]) + 0.7152 * lin(c[1]) + 0.0722 * lin(c[2])
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn endpoints_and_anchors() {
        assert_eq!(magma(0.0), [0, 0, 4]);
        assert_eq!(magma(1.0), [0xfc, 0xfd, 0xbf]);
        assert_eq!(magma(0.5), [0xb6, 0x36, 0x79]);
        assert_eq!(magma(-3.0), magma(0.0));
        assert_eq!(magma(f64::NAN), magma(0.0));
        assert_eq!(magma(7.0), magma(1.0));
    }

    #[test]
    fn luminance_is_monotone() {
        let lut = magma_table();
        for j in 1..256 {
            let (a, b) = (relative_luminance(lut[j - 1]), relative_luminance(lut[j]));
            assert!(b >= a, "luminance drops at entry {j}: {a} > {b}");
        }
        assert!(relative_luminance(lut[255]) > 0.9 && relative_luminance(lut[0]) < 0.001);
    }
}
