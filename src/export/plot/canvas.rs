//! Pixel drawing for the plots: rectangles, anti-aliased polylines, dashed rules, bitmap text
//! (horizontal and rotated a quarter turn), image blits. Coordinates are pixels, x right, y down;
//! everything outside the canvas is clipped silently, since plots place text near edges on purpose.

use image::{Rgb, RgbImage};

use super::font::{self, CAP_ROWS};

/// Horizontal anchor of a text run.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum HAlign {
    Left,
    Center,
    Right,
}

/// Vertical anchor of a text run: the top or middle of the capitals, or the baseline.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum VAlign {
    Top,
    Middle,
    Baseline,
}

/// An axis-aligned pixel rectangle `[x, x + w) × [y, y + h)`.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Rect {
    pub x: i64,
    pub y: i64,
    pub w: i64,
    pub h: i64,
}

impl Rect {
    pub fn right(&self) -> i64 {
        self.x + self.w
    }
    pub fn bottom(&self) -> i64 {
        self.y + self.h
    }
}

pub struct Canvas {
    pub img: RgbImage,
}

impl Canvas {
    /// A white canvas.
    pub fn new(w: i64, h: i64) -> Canvas {
        Canvas {
            img: RgbImage::from_pixel(w.max(1) as u32, h.max(1) as u32, Rgb([255, 255, 255])),
        }
    }

    pub fn width(&self) -> i64 {
        self.img.width() as i64
    }

    pub fn height(&self) -> i64 {
        self.img.height() as i64
    }

    /// Mixes `c` over the pixel with opacity `a` ∈ [0, 1].
    pub fn blend(&mut self, x: i64, y: i64, c: [u8; 3], a: f64) {
        if x < 0 || y < 0 || x >= self.width() || y >= self.height() || a <= 0.0 {
            return;
        }
        let p = self.img.get_pixel_mut(x as u32, y as u32);
        let a = a.min(1.0);
        for (v, &t) in p.0.iter_mut().zip(&c) {
            *v = (*v as f64 * (1.0 - a) + t as f64 * a).round() as u8;
        }
    }

    pub fn fill(&mut self, r: Rect, c: [u8; 3]) {
        self.fill_alpha(r, c, 1.0);
    }

    pub fn fill_alpha(&mut self, r: Rect, c: [u8; 3], a: f64) {
        for y in r.y.max(0)..r.bottom().min(self.height()) {
            for x in r.x.max(0)..r.right().min(self.width()) {
                self.blend(x, y, c, a);
            }
        }
    }

    /// A one-pixel outline just inside `r`.
    pub fn outline(&mut self, r: Rect, c: [u8; 3]) {
        self.fill(Rect { h: 1, ..r }, c);
        self.fill(
            Rect {
                y: r.bottom() - 1,
                h: 1,
                ..r
            },
            c,
        );
        self.fill(Rect { w: 1, ..r }, c);
        self.fill(
            Rect {
                x: r.right() - 1,
                w: 1,
                ..r
            },
            c,
        );
    }

    /// A horizontal dashed rule `thick` pixels high centred on row `y`.
    pub fn dashed_hline(&mut self, x0: i64, x1: i64, y: i64, thick: i64, c: [u8; 3]) {
        let (dash, gap) = (10, 6);
        let mut x = x0;
        while x < x1 {
            let w = dash.min(x1 - x);
            self.fill(
                Rect {
                    x,
                    y: y - thick / 2,
                    w,
                    h: thick,
                },
                c,
            );
            x += dash + gap;
        }
    }

    /// An anti-aliased polyline of `width` pixels through `pts`, clipped to `clip`. Coverage is
    /// accumulated with `max` before blending once, so joints of a translucent line do not show
    /// darker dots. Non-finite points break the line.
    pub fn polyline(&mut self, pts: &[(f64, f64)], width: f64, c: [u8; 3], alpha: f64, clip: Rect) {
        let (cw, ch) = (clip.w.max(0) as usize, clip.h.max(0) as usize);
        if cw == 0 || ch == 0 {
            return;
        }
        let mut cov = vec![0f32; cw * ch];
        let r = width / 2.0;
        let mut stamp = |a: (f64, f64), b: (f64, f64)| {
            let x0 = ((a.0.min(b.0) - r - 1.0).floor() as i64).max(clip.x);
            let x1 = ((a.0.max(b.0) + r + 1.0).ceil() as i64).min(clip.right() - 1);
            let y0 = ((a.1.min(b.1) - r - 1.0).floor() as i64).max(clip.y);
            let y1 = ((a.1.max(b.1) + r + 1.0).ceil() as i64).min(clip.bottom() - 1);
            let (dx, dy) = (b.0 - a.0, b.1 - a.1);
            let len2 = dx * dx + dy * dy;
            for y in y0..=y1 {
                for x in x0..=x1 {
                    let (px, py) = (x as f64 + 0.5, y as f64 + 0.5);
                    let t = if len2 > 0.0 {
                        (((px - a.0) * dx + (py - a.1) * dy) / len2).clamp(0.0, 1.0)
                    } else {
                        0.0
                    };
                    let (ex, ey) = (a.0 + t * dx - px, a.1 + t * dy - py);
                    let d = (ex * ex + ey * ey).sqrt();
                    let k = (r + 0.5 - d).clamp(0.0, 1.0) as f32;
                    let i = (y - clip.y) as usize * cw + (x - clip.x) as usize;
                    if k > cov[i] {
                        cov[i] = k;
                    }
                }
            }
        };
        let ok = |p: &(f64, f64)| p.0.is_finite() && p.1.is_finite();
        for wpair in pts.windows(2) {
            if ok(&wpair[0]) && ok(&wpair[1]) {
                stamp(wpair[0], wpair[1]);
            }
        }
        // Isolated points (neighbours missing) still show as a dot.
        for (i, p) in pts.iter().enumerate() {
            let prev = i > 0 && ok(&pts[i - 1]);
            let next = i + 1 < pts.len() && ok(&pts[i + 1]);
            if ok(p) && !prev && !next {
                stamp(*p, *p);
            }
        }
        for y in 0..ch {
            for x in 0..cw {
                let k = cov[y * cw + x];
                if k > 0.0 {
                    self.blend(clip.x + x as i64, clip.y + y as i64, c, alpha * k as f64);
                }
            }
        }
    }

    /// Draws `s` at integer `scale` anchored at (`x`, `y`); returns the box of its capitals and
    /// descenders.
    // Position, scale, colour and the two anchors are all needed at every call site.
    #[allow(clippy::too_many_arguments)]
    pub fn text(
        &mut self,
        s: &str,
        x: i64,
        y: i64,
        scale: i64,
        c: [u8; 3],
        h: HAlign,
        v: VAlign,
    ) -> Rect {
        let r = text_rect(s, x, y, scale, h, v);
        let mut cx = r.x;
        for ch in s.chars() {
            let g = font::glyph(ch);
            for row in 0..font::ROWS as usize {
                for col in 0..5 {
                    if g.ink(col, row) {
                        let px = cx + (col as i64 - g.left as i64) * scale;
                        let py = r.y + row as i64 * scale;
                        self.fill(
                            Rect {
                                x: px,
                                y: py,
                                w: scale,
                                h: scale,
                            },
                            c,
                        );
                    }
                }
            }
            cx += g.advance as i64 * scale;
        }
        r
    }

    /// Draws `s` rotated a quarter turn anticlockwise (reading bottom to top), centred on
    /// (`cx`, `cy`); returns its box.
    pub fn text_vertical(&mut self, s: &str, cx: i64, cy: i64, scale: i64, c: [u8; 3]) -> Rect {
        let len = font::text_width(s, scale);
        let tall = font::ROWS * scale;
        // Unrotated layout origin (top-left) maps to the bottom-left of the rotated box.
        let (bx, by) = (cx - tall / 2, cy + len / 2);
        let mut ux = 0i64;
        for ch in s.chars() {
            let g = font::glyph(ch);
            for row in 0..font::ROWS as usize {
                for col in 0..5 {
                    if g.ink(col, row) {
                        let u = ux + (col as i64 - g.left as i64) * scale;
                        let v = row as i64 * scale;
                        // (u, v) → (v, −u): a quarter turn anticlockwise.
                        self.fill(
                            Rect {
                                x: bx + v,
                                y: by - u - scale,
                                w: scale,
                                h: scale,
                            },
                            c,
                        );
                    }
                }
            }
            ux += g.advance as i64 * scale;
        }
        Rect {
            x: bx,
            y: by - len,
            w: tall,
            h: len,
        }
    }

    /// Copies `img` with its top-left corner at (`x`, `y`).
    pub fn blit(&mut self, img: &RgbImage, x: i64, y: i64) {
        for (ix, iy, p) in img.enumerate_pixels() {
            let (px, py) = (x + ix as i64, y + iy as i64);
            if px >= 0 && py >= 0 && px < self.width() && py < self.height() {
                self.img.put_pixel(px as u32, py as u32, *p);
            }
        }
    }
}

/// The box [`Canvas::text`] would fill.
pub fn text_rect(s: &str, x: i64, y: i64, scale: i64, h: HAlign, v: VAlign) -> Rect {
    let w = font::text_width(s, scale);
    let x0 = match h {
        HAlign::Left => x,
        HAlign::Center => x - w / 2,
        HAlign::Right => x - w,
    };
    let top = match v {
        VAlign::Top => y,
        VAlign::Middle => y - CAP_ROWS * scale / 2,
        VAlign::Baseline => y - CAP_ROWS * scale,
    };
    Rect {
        x: x0,
        y: top,
        w,
        h: font::ROWS * scale,
    }
}
