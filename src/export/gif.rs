//! Animated GIF (GIF89a) writer for the reports' flicker views: frames of a drive side by side,
//! played in a loop, so that depth which changes from frame to frame is seen as flicker.
//!
//! Format facts (the GIF89a specification): a global colour table of 256 entries, one graphic
//! control extension per frame (delay in hundredths of a second, disposal "do not dispose"), the
//! NETSCAPE2.0 application extension for looping, and the image data LZW-compressed with a
//! minimum code size of 8 (clear code 256, end code 257, codes of 9–12 bits, packed LSB first,
//! in sub-blocks of at most 255 bytes).
//!
//! The palette is fixed — 96 colours of magma (the depth maps' colour map), a 5×5×5 colour cube
//! and 35 greys (camera images, text) — and each pixel takes the nearest entry (through a
//! 2⁶-per-channel look-up table), so the same frames always give the same bytes and no frame's
//! palette depends on another's.

use std::path::Path;

use image::RgbImage;

use crate::error::{Error, Result};
use crate::export::plot::ImageGrid;

/// Magma entries of the palette (the reports' depth colour map).
const MAGMA_ENTRIES: usize = 96;
/// Levels per channel of the colour cube after them.
const CUBE_LEVELS: usize = 5;
/// Grey levels after the cube.
const GREYS: usize = 256 - MAGMA_ENTRIES - CUBE_LEVELS * CUBE_LEVELS * CUBE_LEVELS;

/// The fixed palette: 96 colours of magma (evenly spaced over the map), a 5×5×5 colour cube
/// (index `25·r + 5·g + b` after the magma entries) and 35 greys.
pub fn palette() -> [[u8; 3]; 256] {
    let mut p = [[0u8; 3]; 256];
    let magma = super::magma_table();
    let level = |i: usize, n: usize| ((i * 255) as f64 / (n - 1) as f64).round() as u8;
    for (i, e) in p.iter_mut().enumerate().take(MAGMA_ENTRIES) {
        *e = magma[(i * 255 + (MAGMA_ENTRIES - 1) / 2) / (MAGMA_ENTRIES - 1)];
    }
    let c = CUBE_LEVELS;
    for i in 0..c * c * c {
        p[MAGMA_ENTRIES + i] = [
            level(i / (c * c), c),
            level((i / c) % c, c),
            level(i % c, c),
        ];
    }
    for g in 0..GREYS {
        let v = level(g, GREYS);
        p[MAGMA_ENTRIES + c * c * c + g] = [v, v, v];
    }
    p
}

fn dist2(a: [u8; 3], b: [u8; 3]) -> u32 {
    a.iter()
        .zip(b)
        .map(|(&x, y)| (x as i32 - y as i32).pow(2) as u32)
        .sum()
}

/// The palette index nearest to `c` in squared RGB distance (the lowest index on a tie).
pub fn nearest(c: [u8; 3], pal: &[[u8; 3]; 256]) -> u8 {
    let mut best = (u32::MAX, 0u8);
    for (i, &e) in pal.iter().enumerate() {
        let d = dist2(c, e);
        if d < best.0 {
            best = (d, i as u8);
        }
    }
    best.1
}

/// Bits per channel of the colour → index lookup table.
const LUT_BITS: u32 = 6;

/// [`nearest`] for every colour with its channels cut to [`LUT_BITS`] bits (taken at the centre
/// of each cell): an exhaustive search per pixel would cost 256 distances, the table one look-up.
struct Quantiser {
    lut: Vec<u8>,
}

impl Quantiser {
    fn new(pal: &[[u8; 3]; 256]) -> Quantiser {
        let n = 1usize << LUT_BITS;
        let half = 1u32 << (7 - LUT_BITS);
        let centre = |v: usize| ((v as u32) << (8 - LUT_BITS)) + half;
        let mut lut = vec![0u8; n * n * n];
        for (i, e) in lut.iter_mut().enumerate() {
            let c = [
                centre(i / (n * n)) as u8,
                centre((i / n) % n) as u8,
                centre(i % n) as u8,
            ];
            *e = nearest(c, pal);
        }
        Quantiser { lut }
    }

    fn index(&self, c: [u8; 3]) -> u8 {
        let s = 8 - LUT_BITS;
        let n = 1usize << LUT_BITS;
        let (r, g, b) = (
            (c[0] >> s) as usize,
            (c[1] >> s) as usize,
            (c[2] >> s) as usize,
        );
        self.lut[(r * n + g) * n + b]
    }
}

/// Appends `bits` LSB-first codes to a byte stream.
struct BitWriter {
    out: Vec<u8>,
    acc: u32,
    n: u32,
}

impl BitWriter {
    fn put(&mut self, code: u16, width: u32) {
        self.acc |= (code as u32) << self.n;
        self.n += width;
        while self.n >= 8 {
            self.out.push(self.acc as u8);
            self.acc >>= 8;
            self.n -= 8;
        }
    }

    fn finish(mut self) -> Vec<u8> {
        if self.n > 0 {
            self.out.push(self.acc as u8);
        }
        self.out
    }
}

const MIN_CODE_SIZE: u32 = 8;
const CLEAR: u16 = 256;
const END: u16 = 257;
const FIRST_FREE: u16 = 258;
/// The encoder starts a new table (a clear code) before the table's next code would reach this:
/// decoders add their entries one code later, so theirs stays within 12 bits.
const TABLE_LIMIT: u16 = 4095;

/// GIF's LZW of palette indices (minimum code size 8), before the split into sub-blocks.
pub fn lzw_encode(indices: &[u8]) -> Vec<u8> {
    // child[code * 256 + byte] = the code of (string of `code`) + byte, 0 for none (0 is never a
    // child: children start at FIRST_FREE).
    let mut child = vec![0u16; 4096 * 256];
    // The slots filled since the last clear code: a new table clears only these (at most 4095 of
    // the 1 M slots).
    let mut filled: Vec<usize> = Vec::with_capacity(TABLE_LIMIT as usize);
    let mut w = BitWriter {
        out: Vec::with_capacity(indices.len() / 2 + 16),
        acc: 0,
        n: 0,
    };
    let mut width = MIN_CODE_SIZE + 1;
    let mut next = FIRST_FREE;
    w.put(CLEAR, width);
    let Some((&first, rest)) = indices.split_first() else {
        w.put(END, width);
        return w.finish();
    };
    let mut prefix = first as u16;
    for &b in rest {
        let slot = prefix as usize * 256 + b as usize;
        if child[slot] != 0 {
            prefix = child[slot];
            continue;
        }
        w.put(prefix, width);
        if next < TABLE_LIMIT {
            child[slot] = next;
            filled.push(slot);
            if next == 1 << width {
                width += 1;
            }
            next += 1;
        } else {
            w.put(CLEAR, width);
            for slot in filled.drain(..) {
                child[slot] = 0;
            }
            width = MIN_CODE_SIZE + 1;
            next = FIRST_FREE;
        }
        prefix = b as u16;
    }
    w.put(prefix, width);
    w.put(END, width);
    w.finish()
}

fn u16_le(out: &mut Vec<u8>, v: u16) {
    out.extend_from_slice(&v.to_le_bytes());
}

/// An animated, looping GIF of `frames` (all of one size), each shown for `delay_cs` hundredths
/// of a second.
///
/// # Errors
/// [`Error::Config`] for no frames, frames of different sizes, a size beyond GIF's 65535 or a
/// zero size.
pub fn encode_gif(frames: &[RgbImage], delay_cs: u16) -> Result<Vec<u8>> {
    let first = frames
        .first()
        .ok_or_else(|| Error::Config("GIF: no frames to write".into()))?;
    let (w, h) = first.dimensions();
    if w == 0 || h == 0 || w > u16::MAX as u32 || h > u16::MAX as u32 {
        return Err(Error::Config(format!(
            "GIF: frame size {w}×{h} is outside 1…65535 pixels per side"
        )));
    }
    if let Some((i, f)) = frames
        .iter()
        .enumerate()
        .find(|(_, f)| f.dimensions() != (w, h))
    {
        let (fw, fh) = f.dimensions();
        return Err(Error::Config(format!(
            "GIF: frame {i} is {fw}×{fh}, frame 0 is {w}×{h}; every frame must have one size"
        )));
    }
    let pal = palette();
    let quant = Quantiser::new(&pal);
    let mut out = Vec::new();
    out.extend_from_slice(b"GIF89a");
    u16_le(&mut out, w as u16);
    u16_le(&mut out, h as u16);
    // Global colour table present, 8 bits of colour resolution, 2^(7+1) entries.
    out.extend_from_slice(&[0xF7, 0, 0]);
    for c in &pal {
        out.extend_from_slice(c);
    }
    // Loop for ever.
    out.extend_from_slice(&[0x21, 0xFF, 0x0B]);
    out.extend_from_slice(b"NETSCAPE2.0");
    out.extend_from_slice(&[0x03, 0x01, 0x00, 0x00, 0x00]);
    for f in frames {
        // Graphic control: disposal 1 (keep), no transparency.
        out.extend_from_slice(&[0x21, 0xF9, 0x04, 0x04]);
        u16_le(&mut out, delay_cs);
        out.extend_from_slice(&[0x00, 0x00]);
        // Image descriptor: the whole screen, no local table, not interlaced.
        out.push(0x2C);
        u16_le(&mut out, 0);
        u16_le(&mut out, 0);
        u16_le(&mut out, w as u16);
        u16_le(&mut out, h as u16);
        out.push(0x00);
        let indices: Vec<u8> = f.pixels().map(|p| quant.index(p.0)).collect();
        out.push(MIN_CODE_SIZE as u8);
        for block in lzw_encode(&indices).chunks(255) {
            out.push(block.len() as u8);
            out.extend_from_slice(block);
        }
        out.push(0x00);
    }
    out.push(0x3B);
    Ok(out)
}

/// Writes [`encode_gif`]'s bytes to `path`.
///
/// # Errors
/// As [`encode_gif`]; [`Error::Io`] naming the path when it cannot be written.
pub fn write_gif(path: &Path, frames: &[RgbImage], delay_cs: u16) -> Result<()> {
    let bytes = encode_gif(frames, delay_cs)?;
    std::fs::write(path, bytes).map_err(|e| Error::io(path, e))
}

/// A colour bar for [`grid_frames`]: colour map, value range and label.
pub type ColorBar<'a> = (fn(f64) -> [u8; 3], f64, f64, &'a str);

/// One picture per frame of a drive for [`write_gif`]: the frame's images side by side under
/// `columns`' titles, labelled with the frame number, with one colour bar for all frames. Every
/// picture is placed on a white canvas of the largest one's size, so that labels of other widths
/// cannot change the size between frames.
///
/// # Errors
/// [`Error::Config`] for no frames or a frame with another number of images than `columns`;
/// the grid's own errors.
pub fn grid_frames(
    title: &str,
    columns: &[&str],
    bar: ColorBar<'_>,
    frames: &[Vec<RgbImage>],
) -> Result<Vec<RgbImage>> {
    if frames.is_empty() {
        return Err(Error::Config("animation: no frames".into()));
    }
    let mut pictures = Vec::with_capacity(frames.len());
    for (i, images) in frames.iter().enumerate() {
        if images.len() != columns.len() {
            return Err(Error::Config(format!(
                "animation: frame {i} has {} images for {} columns",
                images.len(),
                columns.len()
            )));
        }
        let grid = ImageGrid::new()
            .title(title)
            .column_titles(columns)
            .colorbar(bar.0, bar.1, bar.2, bar.3)
            .labeled_row(&format!("frame {i}"), images);
        pictures.push(grid.render()?);
    }
    let w = pictures.iter().map(|p| p.width()).max().unwrap_or(1);
    let h = pictures.iter().map(|p| p.height()).max().unwrap_or(1);
    Ok(pictures
        .into_iter()
        .map(|p| {
            if p.dimensions() == (w, h) {
                return p;
            }
            let mut canvas = RgbImage::from_pixel(w, h, image::Rgb([255, 255, 255]));
            image::imageops::replace(&mut canvas, &p, 0, 0);
            canvas
        })
        .collect())
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A plain GIF LZW decoder (the decoder's side of the same specification), to check the
    /// encoder against.
    fn lzw_decode(data: &[u8]) -> Vec<u8> {
        let mut table: Vec<Vec<u8>> = Vec::new();
        let reset = |t: &mut Vec<Vec<u8>>| {
            t.clear();
            t.extend((0..256).map(|i| vec![i as u8]));
            t.push(Vec::new());
            t.push(Vec::new());
        };
        reset(&mut table);
        let (mut acc, mut n, mut pos) = (0u32, 0u32, 0usize);
        let mut width = MIN_CODE_SIZE + 1;
        let mut prev: Option<u16> = None;
        let mut out = Vec::new();
        loop {
            while n < width {
                acc |= (data[pos] as u32) << n;
                pos += 1;
                n += 8;
            }
            let code = (acc & ((1 << width) - 1)) as u16;
            acc >>= width;
            n -= width;
            if code == CLEAR {
                reset(&mut table);
                width = MIN_CODE_SIZE + 1;
                prev = None;
                continue;
            }
            if code == END {
                return out;
            }
            let entry = if (code as usize) < table.len() {
                table[code as usize].clone()
            } else {
                let p = table[prev.expect("a code beyond the table needs a previous one") as usize]
                    .clone();
                let mut e = p.clone();
                e.push(p[0]);
                e
            };
            if let Some(p) = prev {
                let mut e = table[p as usize].clone();
                e.push(entry[0]);
                table.push(e);
                if table.len() == 1 << width && width < 12 {
                    width += 1;
                }
            }
            out.extend_from_slice(&entry);
            prev = Some(code);
        }
    }

    fn pseudo_random(n: usize, alphabet: u32, seed: u64) -> Vec<u8> {
        let mut s = seed;
        (0..n)
            .map(|_| {
                s = s
                    .wrapping_mul(6364136223846793005)
                    .wrapping_add(1442695040888963407);
                ((s >> 33) as u32 % alphabet) as u8
            })
            .collect()
    }

    #[test]
    fn lzw_round_trips_through_the_decoder() {
        let cases: Vec<Vec<u8>> = vec![
            vec![],
            vec![7],
            vec![0; 10_000],
            (0..=255u8).cycle().take(70_000).collect(),
            pseudo_random(50_000, 256, 1),
            pseudo_random(200_000, 3, 2),
            pseudo_random(100_000, 40, 3),
        ];
        for c in cases {
            assert_eq!(lzw_decode(&lzw_encode(&c)), c, "length {}", c.len());
        }
    }

    #[test]
    fn the_palette_maps_its_own_entries_to_themselves() {
        let pal = palette();
        for (i, &c) in pal.iter().enumerate() {
            let j = nearest(c, &pal) as usize;
            assert_eq!(pal[j], c, "entry {i}");
        }
        // A colour between entries goes to the closer one.
        assert_eq!(pal[nearest([250, 10, 10], &pal) as usize], [255, 0, 0]);
        // Magma is represented to within a few levels, greys to within 4.
        let q = Quantiser::new(&pal);
        for m in crate::export::magma_table() {
            assert!(dist2(m, pal[q.index(m) as usize]) <= 3 * 8 * 8, "{m:?}");
        }
        for v in 0..=255u8 {
            let e = pal[q.index([v, v, v]) as usize];
            assert!(dist2([v, v, v], e) <= 3 * 5 * 5, "grey {v} → {e:?}");
        }
    }

    #[test]
    fn a_gif_has_the_structure_of_gif89a() {
        let mut a = RgbImage::new(5, 3);
        let mut b = RgbImage::new(5, 3);
        for (x, y, p) in a.enumerate_pixels_mut() {
            p.0 = [(x * 60) as u8, (y * 100) as u8, 0];
        }
        for p in b.pixels_mut() {
            p.0 = [255, 255, 255];
        }
        let g = encode_gif(&[a.clone(), b], 10).unwrap();
        assert_eq!(&g[..6], b"GIF89a");
        assert_eq!(u16::from_le_bytes([g[6], g[7]]), 5);
        assert_eq!(u16::from_le_bytes([g[8], g[9]]), 3);
        assert_eq!(*g.last().unwrap(), 0x3B);
        // Walk the blocks after the colour table and decode the first frame.
        let mut pos = 13 + 768 + 19;
        let mut frames = Vec::new();
        while g[pos] != 0x3B {
            assert_eq!(&g[pos..pos + 4], &[0x21, 0xF9, 0x04, 0x04]);
            assert_eq!(u16::from_le_bytes([g[pos + 4], g[pos + 5]]), 10);
            pos += 8;
            assert_eq!(g[pos], 0x2C);
            pos += 10;
            assert_eq!(g[pos], 8);
            pos += 1;
            let mut data = Vec::new();
            while g[pos] != 0 {
                let len = g[pos] as usize;
                data.extend_from_slice(&g[pos + 1..pos + 1 + len]);
                pos += 1 + len;
            }
            pos += 1;
            frames.push(lzw_decode(&data));
        }
        assert_eq!(frames.len(), 2);
        let pal = palette();
        let q = Quantiser::new(&pal);
        let want: Vec<u8> = a.pixels().map(|p| q.index(p.0)).collect();
        assert_eq!(frames[0], want);
        let white = pal.iter().position(|&c| c == [255, 255, 255]).unwrap() as u8;
        assert_eq!(frames[1], vec![white; 15]);
    }

    #[test]
    fn bad_frames_are_refused_with_the_reason() {
        let e = encode_gif(&[], 10).unwrap_err().to_string();
        assert!(e.contains("no frames"), "{e}");
        let e = encode_gif(&[RgbImage::new(4, 4), RgbImage::new(4, 5)], 10)
            .unwrap_err()
            .to_string();
        assert!(e.contains("frame 1 is 4×5") && e.contains("4×4"), "{e}");
        let e = encode_gif(&[RgbImage::new(0, 4)], 10)
            .unwrap_err()
            .to_string();
        assert!(e.contains("0×4"), "{e}");
    }
}
