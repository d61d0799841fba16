//! Image grids with column titles and a colour bar, and x–t slices for flicker.

use std::path::Path;

use image::RgbImage;
use image::imageops::{FilterType, resize};

use super::canvas::{Canvas, HAlign, Rect, VAlign};
use super::{
    BODY, FRAME, INK, MUTED, TEXT_H, TICK, draw_title, font, format_tick, nice_ticks_step,
    save_png, title_height,
};
use crate::error::{Error, Result};
use crate::export::colorize;
use crate::tensor::Tensor;

/// A colour map and the value range its ends stand for.
#[derive(Clone, Debug)]
struct ColorBar {
    cmap: fn(f64) -> [u8; 3],
    min: f64,
    max: f64,
    label: String,
}

impl ColorBar {
    fn check(&self, what: &str) -> Result<()> {
        if !(self.min.is_finite() && self.max.is_finite() && self.min < self.max) {
            return Err(Error::Data(format!(
                "{what}: colour bar `{}` needs finite min < max, got [{}, {}]",
                self.label, self.min, self.max
            )));
        }
        Ok(())
    }

    fn ticks(&self) -> (Vec<f64>, f64) {
        let (t, step) = nice_ticks_step(self.min, self.max, 6);
        let span = self.max - self.min;
        let t = t
            .into_iter()
            .filter(|&v| v >= self.min - 1e-9 * span && v <= self.max + 1e-9 * span)
            .collect();
        (t, step)
    }

    /// Width of bar, ticks, labels and the rotated title.
    fn width(&self) -> i64 {
        let (t, step) = self.ticks();
        let lw = t
            .iter()
            .map(|&v| font::text_width(&format_tick(v, step), BODY))
            .max()
            .unwrap_or(0);
        BAR + TICK
            + 5
            + lw
            + if self.label.is_empty() {
                0
            } else {
                12 + TEXT_H
            }
            + 6
    }

    /// The least bar height that fits the rotated label.
    fn min_height(&self) -> i64 {
        if self.label.is_empty() {
            0
        } else {
            font::text_width(&self.label, BODY) + 8
        }
    }

    /// Draws the bar with its top-left at (`x`, `y`), `h` pixels tall (maximum at the top).
    fn draw(&self, c: &mut Canvas, x: i64, y: i64, h: i64) {
        let h = h.max(2);
        for r in 0..h {
            let t = 1.0 - r as f64 / (h - 1) as f64;
            c.fill(
                Rect {
                    x,
                    y: y + r,
                    w: BAR,
                    h: 1,
                },
                (self.cmap)(t),
            );
        }
        c.outline(
            Rect {
                x: x - 1,
                y: y - 1,
                w: BAR + 2,
                h: h + 2,
            },
            FRAME,
        );
        let (ticks, step) = self.ticks();
        let mut lw = 0;
        for v in ticks {
            let yy = y
                + ((1.0 - (v - self.min) / (self.max - self.min)) * (h - 1) as f64).round() as i64;
            c.fill(
                Rect {
                    x: x + BAR,
                    y: yy,
                    w: TICK,
                    h: 1,
                },
                FRAME,
            );
            let r = c.text(
                &format_tick(v, step),
                x + BAR + TICK + 5,
                yy,
                BODY,
                INK,
                HAlign::Left,
                VAlign::Middle,
            );
            lw = lw.max(r.w);
        }
        if !self.label.is_empty() {
            let lx = x + BAR + TICK + 5 + lw + 12 + TEXT_H / 2;
            c.text_vertical(&self.label, lx, y + h / 2, BODY, INK);
        }
    }
}

const BAR: i64 = 22;
const GAP: i64 = 8;

/// Rows of images under column titles (e.g. RGB frame | ground truth | Monodepth2 | TC-Depth),
/// with optional row labels and a colour bar for the colour-mapped columns.
///
/// Every cell has the size of the first image scaled to [`cell_width`](Self::cell_width)
/// (default: the first image's width brought into 320–640 pixels, enlarged by a whole factor
/// so pixels stay square blocks); other images are resized to that cell.
#[derive(Clone, Debug)]
pub struct ImageGrid {
    title: String,
    columns: Vec<String>,
    rows: Vec<(String, Vec<RgbImage>)>,
    colorbar: Option<ColorBar>,
    cell_width: Option<u32>,
}

impl Default for ImageGrid {
    fn default() -> Self {
        Self::new()
    }
}

impl ImageGrid {
    pub fn new() -> ImageGrid {
        ImageGrid {
            title: String::new(),
            columns: Vec::new(),
            rows: Vec::new(),
            colorbar: None,
            cell_width: None,
        }
    }

    /// Figure title.
    pub fn title(mut self, title: &str) -> Self {
        self.title = title.into();
        self
    }

    /// One title per column.
    pub fn column_titles(mut self, titles: &[&str]) -> Self {
        self.columns = titles.iter().map(|s| s.to_string()).collect();
        self
    }

    /// Adds a row of images.
    pub fn row(self, images: &[RgbImage]) -> Self {
        self.labeled_row("", images)
    }

    /// Adds a row of images with a label at its left (e.g. "frame 12").
    pub fn labeled_row(mut self, label: &str, images: &[RgbImage]) -> Self {
        self.rows.push((label.into(), images.to_vec()));
        self
    }

    /// A colour bar for `cmap` over `[min, max]` beside the grid (colour-map the images with
    /// [`colorize`](crate::export::colorize) over the same range so the bar tells their values).
    pub fn colorbar(mut self, cmap: fn(f64) -> [u8; 3], min: f64, max: f64, label: &str) -> Self {
        self.colorbar = Some(ColorBar {
            cmap,
            min,
            max,
            label: label.into(),
        });
        self
    }

    /// Width of every cell in pixels.
    pub fn cell_width(mut self, px: u32) -> Self {
        self.cell_width = Some(px.max(16));
        self
    }

    /// Draws the grid.
    ///
    /// # Errors
    /// [`Error::Data`] for no rows, an empty image, rows of different lengths, a column-title
    /// count that differs from the row length, or a colour bar without finite min < max.
    pub fn render(&self) -> Result<RgbImage> {
        let what = format!("image grid `{}`", self.title);
        let fail = |m: String| Error::Data(format!("{what}: {m}"));
        let Some((_, first)) = self.rows.first() else {
            return Err(fail("no rows".into()));
        };
        let ncol = first.len();
        if ncol == 0 {
            return Err(fail("row 0 has no image".into()));
        }
        for (i, (_, r)) in self.rows.iter().enumerate() {
            if r.len() != ncol {
                return Err(fail(format!(
                    "row {i} has {} images, row 0 has {ncol}",
                    r.len()
                )));
            }
            if let Some(j) = r.iter().position(|m| m.width() == 0 || m.height() == 0) {
                return Err(fail(format!("row {i}, column {j}: empty image")));
            }
        }
        if !self.columns.is_empty() && self.columns.len() != ncol {
            return Err(fail(format!(
                "{} column titles for {ncol} columns",
                self.columns.len()
            )));
        }
        if let Some(cb) = &self.colorbar {
            cb.check(&what)?;
        }
        let (w0, h0) = (first[0].width() as i64, first[0].height() as i64);
        let cw = match self.cell_width {
            Some(w) => w as i64,
            None if w0 < 320 => w0 * ((320 + w0 - 1) / w0),
            None => w0.min(640),
        };
        let ch = (cw * h0 / w0).max(1);
        let label_w = self
            .rows
            .iter()
            .map(|(l, _)| font::text_width(l, BODY))
            .max()
            .unwrap_or(0);
        let left = 12 + if label_w > 0 { label_w + 12 } else { 0 };
        let mut top = title_height(&self.title, "");
        if !self.columns.is_empty() {
            top += TEXT_H + 8;
        }
        let grid_w = ncol as i64 * cw + (ncol as i64 - 1) * GAP;
        let grid_h = self.rows.len() as i64 * ch + (self.rows.len() as i64 - 1) * GAP;
        let cb_w = self.colorbar.as_ref().map_or(0, |cb| 20 + cb.width());
        let width =
            (left + grid_w + cb_w + 12).max(font::text_width(&self.title, super::TITLE) + 24);
        // A single short row would clip the colour bar's rotated label: the bar may be taller.
        let bar_h = self
            .colorbar
            .as_ref()
            .map_or(grid_h, |cb| grid_h.max(cb.min_height()));
        let mut c = Canvas::new(width, top + bar_h + 12);
        draw_title(&mut c, &self.title, "");
        for (j, t) in self.columns.iter().enumerate() {
            let x = left + j as i64 * (cw + GAP);
            c.text(
                &fit(t, cw),
                x + cw / 2,
                top - TEXT_H - 4,
                BODY,
                INK,
                HAlign::Center,
                VAlign::Top,
            );
        }
        for (i, (label, imgs)) in self.rows.iter().enumerate() {
            let y = top + i as i64 * (ch + GAP);
            if !label.is_empty() {
                c.text(
                    label,
                    left - 12,
                    y + ch / 2,
                    BODY,
                    INK,
                    HAlign::Right,
                    VAlign::Middle,
                );
            }
            for (j, img) in imgs.iter().enumerate() {
                let x = left + j as i64 * (cw + GAP);
                c.blit(&fit_image(img, cw, ch), x, y);
            }
        }
        if let Some(cb) = &self.colorbar {
            cb.draw(&mut c, left + grid_w + 20, top, bar_h);
        }
        Ok(c.img)
    }

    /// [`render`](Self::render) and save as PNG.
    ///
    /// # Errors
    /// As `render`, and I/O errors naming the file.
    pub fn save(&self, path: &Path) -> Result<()> {
        save_png(&self.render()?, path)
    }
}

/// `img` at `w × h`: nearest neighbour when enlarging (pixels stay honest blocks), a triangle
/// filter when shrinking.
fn fit_image(img: &RgbImage, w: i64, h: i64) -> RgbImage {
    let (w, h) = (w.max(1) as u32, h.max(1) as u32);
    if img.width() == w && img.height() == h {
        return img.clone();
    }
    let filter = if w >= img.width() && h >= img.height() {
        FilterType::Nearest
    } else {
        FilterType::Triangle
    };
    resize(img, w, h, filter)
}

/// `s` shortened with "…" to fit `max` pixels.
fn fit(s: &str, max: i64) -> String {
    if font::text_width(s, BODY) <= max {
        return s.to_string();
    }
    let mut t: String = s.to_string();
    while !t.is_empty() && font::text_width(&format!("{t}…"), BODY) > max {
        t.pop();
    }
    format!("{t}…")
}

/// Which line of every frame an x–t slice takes.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum SliceAt {
    /// Image column `x`: the slice is `[H, T]`.
    Column(usize),
    /// Image row `y`: the slice is `[W, T]`.
    Row(usize),
}

/// The x–t slice of a sequence of maps (`[H, W]` each, leading unit axes allowed): one image
/// column (or row) of every frame, time along the second axis. A temporally stable prediction
/// gives horizontal streaks; flicker shows as vertical stripes.
///
/// # Errors
/// [`Error::Data`] for no frames, frames of different sizes (naming the frame), or a column/row
/// outside the image.
pub fn flicker_slice(frames: &[Tensor], at: SliceAt) -> Result<Tensor> {
    let Some(f0) = frames.first() else {
        return Err(Error::Data("flicker slice: no frames".into()));
    };
    let (h, w) = crate::metrics::plane_dims(f0, "flicker slice: frame 0")?;
    for (t, f) in frames.iter().enumerate() {
        let d = crate::metrics::plane_dims(f, &format!("flicker slice: frame {t}"))?;
        if d != (h, w) {
            return Err(Error::Data(format!(
                "flicker slice: frame {t} is {}×{}, frame 0 is {h}×{w}",
                d.0, d.1
            )));
        }
    }
    let n = frames.len();
    // Element i of the line sits at offset + i · stride of the row-major frame.
    let (len, stride, offset) = match at {
        SliceAt::Column(x) if x < w => (h, w, x),
        SliceAt::Row(y) if y < h => (w, 1, y * w),
        _ => {
            return Err(Error::Data(format!(
                "flicker slice: {at:?} is outside the {h}×{w} frames"
            )));
        }
    };
    let mut out = vec![0f32; len * n];
    for (t, f) in frames.iter().enumerate() {
        let d = f.data();
        for i in 0..len {
            out[i * n + t] = d[offset + i * stride];
        }
    }
    Ok(Tensor::from_vec(&[len, n], out))
}

/// Flicker view: the [`flicker_slice`] of several models side by side under their names, all
/// colour-mapped over one range, time (frame index) along x, with a colour bar. An optional
/// context frame shows where the slice is taken (a cyan line).
#[derive(Clone, Debug)]
pub struct FlickerPlot {
    title: String,
    at: SliceAt,
    models: Vec<(String, Vec<Tensor>)>,
    colorbar: Option<ColorBar>,
    context: Option<RgbImage>,
}

impl FlickerPlot {
    /// A view of the slice `at`.
    pub fn new(title: &str, at: SliceAt) -> FlickerPlot {
        FlickerPlot {
            title: title.into(),
            at,
            models: Vec::new(),
            colorbar: None,
            context: None,
        }
    }

    /// Adds a model's maps over the frames (e.g. disparity), in time order.
    pub fn model(mut self, name: &str, frames: &[Tensor]) -> Self {
        self.models.push((name.into(), frames.to_vec()));
        self
    }

    /// Colour map and range (default: magma over the finite min … max of all slices).
    pub fn colorbar(mut self, cmap: fn(f64) -> [u8; 3], min: f64, max: f64, label: &str) -> Self {
        self.colorbar = Some(ColorBar {
            cmap,
            min,
            max,
            label: label.into(),
        });
        self
    }

    /// A frame (e.g. the RGB image of the first frame) drawn first, with the slice marked.
    pub fn context(mut self, frame: &RgbImage) -> Self {
        self.context = Some(frame.clone());
        self
    }

    /// Draws the view.
    ///
    /// # Errors
    /// [`Error::Data`] for no model, a slice error of [`flicker_slice`] (naming the model), no
    /// finite value for the default range, or a colour bar without finite min < max.
    pub fn render(&self) -> Result<RgbImage> {
        let what = format!("flicker view `{}`", self.title);
        if self.models.is_empty() {
            return Err(Error::Data(format!("{what}: no model")));
        }
        let slices = self
            .models
            .iter()
            .map(|(n, f)| {
                flicker_slice(f, self.at)
                    .map_err(|e| Error::Data(format!("{what}, model `{n}`: {e}")))
            })
            .collect::<Result<Vec<_>>>()?;
        let cb = match &self.colorbar {
            Some(cb) => cb.clone(),
            None => {
                let (lo, hi) = slices
                    .iter()
                    .flat_map(|s| s.data().iter().copied())
                    .filter(|v| v.is_finite())
                    .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), v| {
                        (a.min(v as f64), b.max(v as f64))
                    });
                if !lo.is_finite() {
                    return Err(Error::Data(format!("{what}: no finite value")));
                }
                let hi = if hi > lo { hi } else { lo + 1.0 };
                ColorBar {
                    cmap: crate::export::magma,
                    min: lo,
                    max: hi,
                    label: String::new(),
                }
            }
        };
        cb.check(&what)?;
        let shape = slices[0].shape().to_vec();
        let (len, n) = (shape[0] as i64, shape[1] as i64);
        // Enlarge by whole factors so both a short drive and a small image stay readable.
        let st = (260 / n).clamp(1, 24);
        let sy = (240 / len).clamp(1, 8);
        let (iw, ih) = (n * st, len * sy);
        let panel_w = iw.max(120);
        let imgs = slices
            .iter()
            .map(|s| colorize(s, cb.cmap, cb.min, cb.max).map(|m| fit_image(&m, iw, ih)))
            .collect::<Result<Vec<_>>>()?;
        let (kind, idx) = match self.at {
            SliceAt::Column(x) => ("column", x),
            SliceAt::Row(y) => ("row", y),
        };
        let subtitle = format!(
            "image {kind} {idx} of every frame, time left to right: flicker shows as vertical stripes"
        );
        let top = title_height(&self.title, &subtitle) + TEXT_H + 8;
        let ylab = format!("image {}", if kind == "column" { "row" } else { "column" });
        let yaxis_w = TEXT_H + 10 + font::text_width(&format!("{}", len - 1), BODY) + 5 + TICK;
        let ctx = self.context.as_ref().map(|m| {
            let w = (m.width() as i64 * ih / m.height().max(1) as i64).max(1);
            let mut img = fit_image(m, w, ih);
            let (mw, mh) = (m.width() as i64, m.height() as i64);
            match self.at {
                SliceAt::Column(x) => {
                    let xx = (x as i64 * w / mw.max(1)).clamp(0, w - 1) as u32;
                    for y in 0..img.height() {
                        for dx in [xx.saturating_sub(1), xx, (xx + 1).min(img.width() - 1)] {
                            img.put_pixel(dx, y, image::Rgb([0, 230, 255]));
                        }
                    }
                }
                SliceAt::Row(y) => {
                    let yy = (y as i64 * ih / mh.max(1)).clamp(0, ih - 1) as u32;
                    for x in 0..img.width() {
                        for dy in [yy.saturating_sub(1), yy, (yy + 1).min(img.height() - 1)] {
                            img.put_pixel(x, dy, image::Rgb([0, 230, 255]));
                        }
                    }
                }
            }
            img
        });
        let ctx_w = ctx.as_ref().map_or(0, |m| m.width() as i64 + 3 * GAP);
        let left = 12 + ctx_w + yaxis_w;
        let cols = imgs.len() as i64;
        let grid_w = cols * panel_w + (cols - 1) * 3 * GAP;
        let bottom = TICK + 5 + TEXT_H + 8 + TEXT_H + 12;
        let width = (left + grid_w + 20 + cb.width() + 12)
            .max(font::text_width(&subtitle, BODY) + 24)
            .max(font::text_width(&self.title, super::TITLE) + 24);
        let mut c = Canvas::new(width, top + ih + bottom);
        draw_title(&mut c, &self.title, &subtitle);
        if let Some(m) = &ctx {
            c.text(
                &fit("frame 0", m.width() as i64),
                12 + m.width() as i64 / 2,
                top - TEXT_H - 4,
                BODY,
                INK,
                HAlign::Center,
                VAlign::Top,
            );
            c.blit(m, 12, top);
        }
        let x = left;
        // Row ticks of the slice's spatial axis, left of the first slice.
        let (yt, ystep) = nice_ticks_step(0.0, (len - 1) as f64, (ih / 50).clamp(2, 6) as usize);
        for v in yt.iter().filter(|&&v| v <= (len - 1) as f64) {
            let yy = top + (*v as i64) * sy + sy / 2;
            c.fill(
                Rect {
                    x: x - TICK,
                    y: yy,
                    w: TICK,
                    h: 1,
                },
                FRAME,
            );
            c.text(
                &format_tick(*v, ystep),
                x - TICK - 5,
                yy,
                BODY,
                INK,
                HAlign::Right,
                VAlign::Middle,
            );
        }
        c.text_vertical(
            &ylab,
            x - TICK - 5 - font::text_width(&format!("{}", len - 1), BODY) - 10 - TEXT_H / 2,
            top + ih / 2,
            BODY,
            INK,
        );
        let (tt, tstep) = nice_ticks_step(0.0, (n - 1) as f64, (iw / 60).clamp(2, 8) as usize);
        for (i, ((name, _), img)) in self.models.iter().zip(&imgs).enumerate() {
            let px = x + i as i64 * (panel_w + 3 * GAP);
            let ix = px + (panel_w - iw) / 2;
            c.text(
                &fit(name, panel_w),
                px + panel_w / 2,
                top - TEXT_H - 4,
                BODY,
                INK,
                HAlign::Center,
                VAlign::Top,
            );
            c.blit(img, ix, top);
            c.outline(
                Rect {
                    x: ix - 1,
                    y: top - 1,
                    w: iw + 2,
                    h: ih + 2,
                },
                FRAME,
            );
            for v in tt.iter().filter(|&&v| v <= (n - 1) as f64) {
                let xx = ix + (*v as i64) * st + st / 2;
                c.fill(
                    Rect {
                        x: xx,
                        y: top + ih + 1,
                        w: 1,
                        h: TICK,
                    },
                    FRAME,
                );
                c.text(
                    &format_tick(*v, tstep),
                    xx,
                    top + ih + TICK + 5,
                    BODY,
                    INK,
                    HAlign::Center,
                    VAlign::Top,
                );
            }
            c.text(
                "frame",
                px + panel_w / 2,
                top + ih + TICK + 5 + TEXT_H + 8,
                BODY,
                MUTED,
                HAlign::Center,
                VAlign::Top,
            );
        }
        cb.draw(&mut c, x + grid_w + 20, top, ih);
        Ok(c.img)
    }

    /// [`render`](Self::render) and save as PNG.
    ///
    /// # Errors
    /// As `render`, and I/O errors naming the file.
    pub fn save(&self, path: &Path) -> Result<()> {
        save_png(&self.render()?, path)
    }
}
