//! Report figures drawn with our own bitmap font and rasteriser, saved as PNG: line plots of loss
//! curves, grouped bar charts with error bars, image grids with a colour bar, and x–t slices that
//! show flicker over time.
//!
//! | item | what |
//! |---|---|
//! | [`LinePlot`] | series in one or more panels, linear or log₁₀ y (stated in the axis label), legend, optional moving average |
//! | [`BarPlot`] | groups of bars, mean ± sd error bars, value labels, dashed reference lines |
//! | [`ImageGrid`] | rows of images under column titles, scaled to a readable size, with a colour bar |
//! | [`FlickerPlot`], [`flicker_slice`] | one image column (or row) of every frame side by side in time, per model |
//! | [`nice_ticks`], [`log_ticks`], [`format_tick`] | axis ticks at 1-2-5 steps, labels with just enough digits |
//!
//! Every builder collects its input and checks it in `render` / `save`: a series whose x and y
//! lengths differ, a negative standard deviation or an empty figure is an [`Error::Data`] naming
//! the figure and the item; NaN and infinite values (and non-positive ones on a log axis) are
//! skipped, breaking the line, and a series or panel with nothing left says "no data".
//!
//! ```no_run
//! use tcdepth::export::plot::{BarPlot, LinePlot};
//! # fn main() -> tcdepth::error::Result<()> {
//! let steps = [0.0, 1.0, 2.0, 3.0];
//! LinePlot::new("Training loss")
//!     .x_label("step")
//!     .y_label("loss")
//!     .log_y(true)
//!     .panel("total")
//!     .series("loss", &steps, &[0.3, 0.2, 0.15, 0.12])
//!     .panel("photometric")
//!     .series("scale 0", &steps, &[0.2, 0.15, 0.1, 0.09])
//!     .save(std::path::Path::new("loss.png"))?;
//! BarPlot::new("TCM over 3 seeds")
//!     .y_label("TCM (m)")
//!     .group("k = 3", &[("Monodepth2", 0.88, 0.04), ("TC-Depth", 0.61, 0.05)])
//!     .reference_line("constant depth", 1.0)
//!     .save(std::path::Path::new("tcm.png"))?;
//! # Ok(()) }
//! ```

mod bar;
mod canvas;
mod font;
mod grid;

use std::path::Path;

use image::RgbImage;

use crate::error::{Error, Result};
use canvas::{Canvas, HAlign, Rect, VAlign};

pub use bar::BarPlot;
pub use grid::{FlickerPlot, ImageGrid, SliceAt, flicker_slice};

/// Series colours, in order (matplotlib's "tab10").
pub const PALETTE: [[u8; 3]; 10] = [
    [31, 119, 180],
    [255, 127, 14],
    [44, 160, 44],
    [214, 39, 40],
    [148, 103, 189],
    [140, 86, 75],
    [227, 119, 194],
    [127, 127, 127],
    [188, 189, 34],
    [23, 190, 207],
];

const INK: [u8; 3] = [30, 30, 30];
const MUTED: [u8; 3] = [100, 100, 100];
const FRAME: [u8; 3] = [80, 80, 80];
const GRID: [u8; 3] = [228, 228, 228];
/// Integer font scales: body text (ticks, labels, legends) and figure titles.
const BODY: i64 = 2;
const TITLE: i64 = 3;
const TEXT_H: i64 = font::ROWS * BODY;
const TICK: i64 = 5;

/// Ticks for a linear axis covering `[lo, hi]`: multiples of the smallest step in
/// {1, 2, 5} × 10ᵏ that needs at most `max_ticks` (≥ 2) ticks; the first tick is ≤ `lo` and the
/// last ≥ `hi`. An empty range is widened (by 10 % of the value, or ±1 around 0). Non-finite
/// bounds give no ticks.
pub fn nice_ticks(lo: f64, hi: f64, max_ticks: usize) -> Vec<f64> {
    nice_ticks_step(lo, hi, max_ticks).0
}

fn nice_ticks_step(lo: f64, hi: f64, max_ticks: usize) -> (Vec<f64>, f64) {
    if !(lo.is_finite() && hi.is_finite()) {
        return (Vec::new(), f64::NAN);
    }
    let (mut lo, mut hi) = (lo.min(hi), lo.max(hi));
    if hi - lo <= 1e-12 * lo.abs().max(hi.abs()) {
        let d = if lo == 0.0 { 1.0 } else { 0.1 * lo.abs() };
        lo -= d;
        hi += d;
    }
    let max_ticks = max_ticks.max(2);
    let raw = (hi - lo) / (max_ticks - 1) as f64;
    let mut e = raw.log10().floor() as i32 - 1;
    loop {
        for m in [1.0, 2.0, 5.0] {
            // m·10^e as m / 10^(−e) when e < 0, so 0.1-steps are exact decimal divisions.
            let step = if e >= 0 {
                m * 10f64.powi(e)
            } else {
                m / 10f64.powi(-e)
            };
            let eps = 1e-9;
            let i0 = (lo / step + eps).floor();
            let i1 = (hi / step - eps).ceil();
            if i1 - i0 + 1.0 <= max_ticks as f64 {
                let ticks = (i0 as i64..=i1 as i64)
                    .map(|i| {
                        if e >= 0 {
                            i as f64 * m * 10f64.powi(e)
                        } else {
                            i as f64 * m / 10f64.powi(-e)
                        }
                    })
                    .collect();
                return (ticks, step);
            }
        }
        e += 1;
    }
}

/// Ticks for a log₁₀ axis covering `[lo, hi]` (`lo > 0`): the densest of 1…9 × 10ᵏ, {1, 2, 5} ×
/// 10ᵏ, or whole decades (every one, every second, …) that needs at most `max_ticks` (≥ 2); the
/// first tick is ≤ `lo`, the last ≥ `hi`. An empty range is widened by a factor 2 each way.
/// Non-positive or non-finite bounds give no ticks.
pub fn log_ticks(lo: f64, hi: f64, max_ticks: usize) -> Vec<f64> {
    if !(lo.is_finite() && hi.is_finite() && lo > 0.0 && hi > 0.0) {
        return Vec::new();
    }
    let (mut lo, mut hi) = (lo.min(hi), lo.max(hi));
    if hi / lo < 1.0 + 1e-9 {
        lo /= 2.0;
        hi *= 2.0;
    }
    let max_ticks = max_ticks.max(2);
    let (d0, d1) = (lo.log10().floor() as i32 - 1, hi.log10().ceil() as i32 + 1);
    let cover = |cands: Vec<f64>| -> Vec<f64> {
        let tol = 1e-9;
        let first = cands
            .iter()
            .rposition(|&v| v <= lo * (1.0 + tol))
            .unwrap_or(0);
        let last = cands
            .iter()
            .position(|&v| v >= hi * (1.0 - tol))
            .unwrap_or(cands.len() - 1);
        cands[first..=last].to_vec()
    };
    let decade = |d: i32, m: f64| {
        if d >= 0 {
            m * 10f64.powi(d)
        } else {
            m / 10f64.powi(-d)
        }
    };
    for set in [
        &[1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0, 8.0, 9.0][..],
        &[1.0, 2.0, 5.0],
    ] {
        let cands: Vec<f64> = (d0..=d1)
            .flat_map(|d| set.iter().map(move |&m| decade(d, m)))
            .collect();
        let t = cover(cands);
        if t.len() <= max_ticks {
            return t;
        }
    }
    let mut stride = 1;
    loop {
        let start = d0.div_euclid(stride) * stride;
        let cands: Vec<f64> = (start..=d1 + stride)
            .step_by(stride as usize)
            .map(|d| decade(d, 1.0))
            .collect();
        let t = cover(cands);
        if t.len() <= max_ticks {
            return t;
        }
        stride += 1;
    }
}

/// A tick label: for a linear axis with tick spacing `step`, as many decimals as the step needs
/// (0.0, 0.5, 1.0); scientific (2e-5, 1.5e6) for very small steps or large values. With
/// `step` NaN (log axes), the shortest of up to four significant digits.
pub fn format_tick(v: f64, step: f64) -> String {
    if !v.is_finite() {
        return format!("{v}");
    }
    if step.is_finite() && step > 0.0 {
        let v = if v.abs() < step * 1e-6 { 0.0 } else { v };
        if step < 1e-4 || v.abs() >= 1e6 {
            return sci(v);
        }
        let decimals = if step >= 1.0 {
            0
        } else {
            (-step.log10() - 1e-9).ceil() as usize
        };
        return format!("{v:.decimals$}");
    }
    significant(v, 4)
}

/// `v` with at most `sig` significant digits, trailing zeros dropped; scientific outside
/// [1e-3, 1e5).
fn significant(v: f64, sig: i32) -> String {
    if v == 0.0 || !v.is_finite() {
        return format!("{v}");
    }
    let a = v.abs();
    if !(1e-3..1e5).contains(&a) {
        return sci(v);
    }
    let decimals = (sig - 1 - a.log10().floor() as i32).max(0) as usize;
    let s = format!("{v:.decimals$}");
    if s.contains('.') {
        s.trim_end_matches('0').trim_end_matches('.').to_string()
    } else {
        s
    }
}

fn sci(v: f64) -> String {
    if v == 0.0 {
        return "0".into();
    }
    let e = v.abs().log10().floor() as i32;
    let m = v / 10f64.powi(e);
    let m = (m * 100.0).round() / 100.0;
    let ms = format!("{m:.2}");
    let ms = ms.trim_end_matches('0').trim_end_matches('.');
    format!("{ms}e{e}")
}

/// A value with three significant digits, trailing zeros kept so labels side by side read alike
/// (0.880, 1.08, 12.0); scientific outside [1e-3, 1e5).
fn value_label(v: f64) -> String {
    if v == 0.0 || !v.is_finite() {
        return format!("{v}");
    }
    let a = v.abs();
    if !(1e-3..1e5).contains(&a) {
        return sci(v);
    }
    let decimals = (2 - a.log10().floor() as i32).max(0) as usize;
    format!("{v:.decimals$}")
}

/// One axis: data range mapped to [0, 1], its ticks and their labels.
#[derive(Clone, Debug)]
struct Axis {
    lo: f64,
    hi: f64,
    log: bool,
    ticks: Vec<f64>,
    labels: Vec<String>,
}

impl Axis {
    /// Ticks covering `[lo, hi]`, the range snapped to the outer ticks.
    fn new(lo: f64, hi: f64, log: bool, max_ticks: usize) -> Axis {
        let (ticks, step) = if log {
            (log_ticks(lo, hi, max_ticks), f64::NAN)
        } else {
            nice_ticks_step(lo, hi, max_ticks)
        };
        let labels = ticks.iter().map(|&t| format_tick(t, step)).collect();
        let (lo, hi) = match (ticks.first(), ticks.last()) {
            (Some(&a), Some(&b)) if b > a => (a, b),
            _ => (lo, hi),
        };
        Axis {
            lo,
            hi,
            log,
            ticks,
            labels,
        }
    }

    /// Position of `v` on the axis, 0 at `lo` and 1 at `hi`.
    fn frac(&self, v: f64) -> f64 {
        if self.log {
            (v.log10() - self.lo.log10()) / (self.hi.log10() - self.lo.log10())
        } else {
            (v - self.lo) / (self.hi - self.lo)
        }
    }

    fn widest_label(&self) -> i64 {
        self.labels
            .iter()
            .map(|l| font::text_width(l, BODY))
            .max()
            .unwrap_or(0)
    }
}

/// Draws the frame, grid lines and tick labels of `area` for axes `x` (optional: bar plots label
/// their own groups) and `y`.
fn draw_axes(c: &mut Canvas, area: Rect, x: Option<&Axis>, y: &Axis) {
    let px = |a: &Axis, v: f64| area.x as f64 + a.frac(v) * (area.w - 1) as f64;
    let py = |a: &Axis, v: f64| area.bottom() as f64 - 1.0 - a.frac(v) * (area.h - 1) as f64;
    for (t, l) in y.ticks.iter().zip(&y.labels) {
        let yy = py(y, *t).round() as i64;
        c.fill(
            Rect {
                x: area.x,
                y: yy,
                w: area.w,
                h: 1,
            },
            GRID,
        );
        c.fill(
            Rect {
                x: area.x - TICK,
                y: yy,
                w: TICK,
                h: 1,
            },
            FRAME,
        );
        c.text(
            l,
            area.x - TICK - 5,
            yy,
            BODY,
            INK,
            HAlign::Right,
            VAlign::Middle,
        );
    }
    if let Some(x) = x {
        for (t, l) in x.ticks.iter().zip(&x.labels) {
            let xx = px(x, *t).round() as i64;
            c.fill(
                Rect {
                    x: xx,
                    y: area.y,
                    w: 1,
                    h: area.h,
                },
                GRID,
            );
            c.fill(
                Rect {
                    x: xx,
                    y: area.bottom(),
                    w: 1,
                    h: TICK,
                },
                FRAME,
            );
            c.text(
                l,
                xx,
                area.bottom() + TICK + 5,
                BODY,
                INK,
                HAlign::Center,
                VAlign::Top,
            );
        }
    }
    c.outline(
        Rect {
            x: area.x - 1,
            y: area.y - 1,
            w: area.w + 2,
            h: area.h + 2,
        },
        FRAME,
    );
}

/// Saves `img` as PNG, errors naming the file.
fn save_png(img: &RgbImage, path: &Path) -> Result<()> {
    img.save(path).map_err(|e| Error::Image {
        path: path.to_path_buf(),
        reason: e.to_string(),
    })
}

/// The figure title (and an optional muted subtitle) centred at the top; returns the height used.
fn draw_title(c: &mut Canvas, title: &str, subtitle: &str) -> i64 {
    let mut y = 12;
    if !title.is_empty() {
        c.text(
            title,
            c.width() / 2,
            y,
            TITLE,
            INK,
            HAlign::Center,
            VAlign::Top,
        );
        y += font::ROWS * TITLE + 6;
    }
    if !subtitle.is_empty() {
        c.text(
            subtitle,
            c.width() / 2,
            y,
            BODY,
            MUTED,
            HAlign::Center,
            VAlign::Top,
        );
        y += TEXT_H + 6;
    }
    y + 4
}

fn title_height(title: &str, subtitle: &str) -> i64 {
    let mut y = 12;
    if !title.is_empty() {
        y += font::ROWS * TITLE + 6;
    }
    if !subtitle.is_empty() {
        y += TEXT_H + 6;
    }
    y + 4
}

/// A legend box of (colour, name) rows at `(x, y)`; returns its rectangle.
fn legend_rect(entries: &[(usize, String)], x: i64, y: i64) -> Rect {
    let w = entries
        .iter()
        .map(|(_, n)| font::text_width(n, BODY))
        .max()
        .unwrap_or(0);
    Rect {
        x,
        y,
        w: 8 + 24 + 8 + w + 10,
        h: 8 + entries.len() as i64 * (TEXT_H + 6) + 2,
    }
}

fn draw_legend(c: &mut Canvas, entries: &[(usize, String)], r: Rect) {
    c.fill_alpha(r, [255, 255, 255], 0.88);
    c.outline(r, [190, 190, 190]);
    for (i, (col, name)) in entries.iter().enumerate() {
        let cy = r.y + 8 + i as i64 * (TEXT_H + 6) + font::CAP_ROWS * BODY / 2;
        let colour = PALETTE[col % PALETTE.len()];
        c.fill(
            Rect {
                x: r.x + 8,
                y: cy - 1,
                w: 24,
                h: 3,
            },
            colour,
        );
        c.text(name, r.x + 40, cy, BODY, INK, HAlign::Left, VAlign::Middle);
    }
}

#[derive(Clone, Debug)]
struct Series {
    name: String,
    pts: Vec<(f64, f64)>,
}

#[derive(Clone, Debug)]
struct Panel {
    title: String,
    series: Vec<Series>,
}

/// Line plot: series of (x, y) points, in one panel or several (one per group of terms).
///
/// [`series`](Self::series) adds to the current panel; [`panel`](Self::panel) starts a new one
/// (a series before any `panel` goes to an untitled first panel). Panels sit in a grid of
/// [`columns`](Self::columns) (default: 1 for a single panel, else 2), each with its own axes,
/// ticks and legend; the legend goes into the corner that hides the fewest points.
#[derive(Clone, Debug)]
pub struct LinePlot {
    title: String,
    x_label: String,
    y_label: String,
    log_y: bool,
    smooth: usize,
    panel_size: (i64, i64),
    columns: Option<usize>,
    panels: Vec<Panel>,
    errors: Vec<String>,
}

impl LinePlot {
    /// An empty plot with a figure title.
    pub fn new(title: &str) -> LinePlot {
        LinePlot {
            title: title.into(),
            x_label: String::new(),
            y_label: String::new(),
            log_y: false,
            smooth: 1,
            panel_size: (640, 420),
            columns: None,
            panels: Vec::new(),
            errors: Vec::new(),
        }
    }

    /// Label under every panel's x axis.
    pub fn x_label(mut self, label: &str) -> Self {
        self.x_label = label.into();
        self
    }

    /// Label beside every panel's y axis (" (log scale)" is appended on a log axis).
    pub fn y_label(mut self, label: &str) -> Self {
        self.y_label = label.into();
        self
    }

    /// A log₁₀ y axis in every panel (non-positive values are skipped).
    pub fn log_y(mut self, log: bool) -> Self {
        self.log_y = log;
        self
    }

    /// Draws each series as a centred moving average over `window` points (solid) over its raw
    /// values (faint); 0 or 1 draws the raw values only.
    pub fn smooth(mut self, window: usize) -> Self {
        self.smooth = window.max(1);
        self
    }

    /// Size of one panel in pixels (default 640 × 420).
    pub fn panel_size(mut self, width: u32, height: u32) -> Self {
        self.panel_size = (width.max(240) as i64, height.max(180) as i64);
        self
    }

    /// Panels per row.
    pub fn columns(mut self, n: usize) -> Self {
        self.columns = Some(n.max(1));
        self
    }

    /// Starts a new panel titled `title`.
    pub fn panel(mut self, title: &str) -> Self {
        self.panels.push(Panel {
            title: title.into(),
            series: Vec::new(),
        });
        self
    }

    /// Adds a series to the current panel. `xs` and `ys` must have the same length (checked in
    /// [`render`](Self::render)).
    pub fn series(mut self, name: &str, xs: &[f64], ys: &[f64]) -> Self {
        if xs.len() != ys.len() {
            self.errors.push(format!(
                "series `{name}` has {} x values but {} y values",
                xs.len(),
                ys.len()
            ));
        }
        if self.panels.is_empty() {
            self = self.panel("");
        }
        let p = self.panels.last_mut().expect("a panel was just added");
        p.series.push(Series {
            name: name.into(),
            pts: xs.iter().copied().zip(ys.iter().copied()).collect(),
        });
        self
    }

    /// Draws the figure.
    ///
    /// # Errors
    /// [`Error::Data`] naming the figure when a series' lengths differ or there is no series.
    pub fn render(&self) -> Result<RgbImage> {
        let fail = |what: &str| Error::Data(format!("line plot `{}`: {what}", self.title));
        if let Some(e) = self.errors.first() {
            return Err(fail(e));
        }
        if self.panels.iter().all(|p| p.series.is_empty()) {
            return Err(fail("no series to plot"));
        }
        let n = self.panels.len();
        let cols = self.columns.unwrap_or(if n == 1 { 1 } else { 2 }).min(n);
        let rows = n.div_ceil(cols);
        let subtitle = if self.smooth > 1 {
            format!(
                "solid: moving average over {} points; faint: every point",
                self.smooth
            )
        } else {
            String::new()
        };
        let top = title_height(&self.title, &subtitle);
        let (pw, ph) = self.panel_size;
        let grid_w = pw * cols as i64 + 10;
        let width = grid_w
            .max(font::text_width(&self.title, TITLE) + 24)
            .max(font::text_width(&subtitle, BODY) + 24);
        let mut c = Canvas::new(width, top + ph * rows as i64 + 6);
        draw_title(&mut c, &self.title, &subtitle);
        for (i, p) in self.panels.iter().enumerate() {
            let r = Rect {
                x: (width - grid_w) / 2 + 5 + (i % cols) as i64 * pw,
                y: top + (i / cols) as i64 * ph,
                w: pw,
                h: ph,
            };
            self.draw_panel(&mut c, p, r);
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

    fn keep(&self, p: &(f64, f64)) -> bool {
        p.0.is_finite() && p.1.is_finite() && (!self.log_y || p.1 > 0.0)
    }

    fn draw_panel(&self, c: &mut Canvas, p: &Panel, r: Rect) {
        let y_label = if self.log_y && !self.y_label.is_empty() {
            format!("{} (log scale)", self.y_label)
        } else if self.log_y {
            "log scale".to_string()
        } else {
            self.y_label.clone()
        };
        let mut top = r.y + 8;
        if !p.title.is_empty() {
            top += TEXT_H + 10;
        }
        let bottom_margin = TICK
            + 5
            + TEXT_H
            + 10
            + if self.x_label.is_empty() {
                0
            } else {
                TEXT_H + 8
            };
        let plot_h = (r.bottom() - bottom_margin - top).max(20);
        let pts: Vec<&(f64, f64)> = p
            .series
            .iter()
            .flat_map(|s| s.pts.iter())
            .filter(|q| self.keep(q))
            .collect();
        let range = |f: fn(&(f64, f64)) -> f64| {
            pts.iter()
                .map(|q| f(q))
                .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), v| {
                    (a.min(v), b.max(v))
                })
        };
        let (x0, x1) = range(|q| q.0);
        let (y0, y1) = range(|q| q.1);
        let has_data = !pts.is_empty();
        let yaxis = if has_data {
            Axis::new(y0, y1, self.log_y, (plot_h / 55).clamp(3, 8) as usize)
        } else {
            Axis::new(0.0, 1.0, false, 2)
        };
        let left = r.x
            + 10
            + if y_label.is_empty() { 0 } else { TEXT_H + 10 }
            + yaxis.widest_label()
            + 5
            + TICK;
        let mut max_x = 10usize;
        let xaxis = loop {
            let a = if has_data {
                Axis::new(x0, x1, false, max_x)
            } else {
                Axis::new(0.0, 1.0, false, 2)
            };
            let right =
                r.right() - 12 - a.labels.last().map_or(0, |l| font::text_width(l, BODY) / 2);
            let plot_w = right - left;
            let need = a.ticks.len() as i64 * (a.widest_label() + 24);
            if need <= plot_w || max_x <= 2 {
                break (a, plot_w.max(20));
            }
            max_x -= 1;
        };
        let (xaxis, plot_w) = xaxis;
        let area = Rect {
            x: left,
            y: top,
            w: plot_w,
            h: plot_h,
        };
        if !p.title.is_empty() {
            c.text(
                &p.title,
                area.x + area.w / 2,
                r.y + 8,
                BODY,
                INK,
                HAlign::Center,
                VAlign::Top,
            );
        }
        if !y_label.is_empty() {
            c.text_vertical(
                &y_label,
                r.x + 10 + TEXT_H / 2,
                area.y + area.h / 2,
                BODY,
                INK,
            );
        }
        if !self.x_label.is_empty() {
            let y = area.bottom() + TICK + 5 + TEXT_H + 8;
            c.text(
                &self.x_label,
                area.x + area.w / 2,
                y,
                BODY,
                INK,
                HAlign::Center,
                VAlign::Top,
            );
        }
        if !has_data {
            draw_axes(
                c,
                area,
                None,
                &Axis {
                    ticks: Vec::new(),
                    labels: Vec::new(),
                    ..yaxis
                },
            );
            let msg = if self.log_y {
                "no data (no positive finite value)"
            } else {
                "no data"
            };
            c.text(
                msg,
                area.x + area.w / 2,
                area.y + area.h / 2,
                BODY,
                MUTED,
                HAlign::Center,
                VAlign::Middle,
            );
        } else {
            draw_axes(c, area, Some(&xaxis), &yaxis);
        }
        let to_px = |q: &(f64, f64)| {
            if self.keep(q) {
                (
                    area.x as f64 + 0.5 + xaxis.frac(q.0) * (area.w - 1) as f64,
                    area.y as f64 + 0.5 + (1.0 - yaxis.frac(q.1)) * (area.h - 1) as f64,
                )
            } else {
                (f64::NAN, f64::NAN)
            }
        };
        let mut drawn: Vec<(f64, f64)> = Vec::new();
        for (i, s) in p.series.iter().enumerate() {
            let colour = PALETTE[i % PALETTE.len()];
            let raw: Vec<(f64, f64)> = s.pts.iter().map(to_px).collect();
            if self.smooth > 1 {
                c.polyline(&raw, 1.2, colour, 0.28, area);
                let sm = moving_average(&s.pts, self.smooth, |q| self.keep(q));
                let sm: Vec<(f64, f64)> = sm.iter().map(to_px).collect();
                c.polyline(&sm, 2.2, colour, 1.0, area);
                drawn.extend(sm);
            } else {
                c.polyline(&raw, 2.2, colour, 1.0, area);
            }
            drawn.extend(raw);
        }
        let entries: Vec<(usize, String)> = p
            .series
            .iter()
            .enumerate()
            .map(|(i, s)| {
                if s.pts.iter().any(|q| self.keep(q)) {
                    (i, s.name.clone())
                } else {
                    (i, format!("{} (no data)", s.name))
                }
            })
            .collect();
        if !entries.is_empty() && has_data {
            let probe = legend_rect(&entries, 0, 0);
            let m = 8;
            let corners = [
                (area.right() - m - probe.w, area.y + m),
                (area.x + m, area.y + m),
                (area.right() - m - probe.w, area.bottom() - m - probe.h),
                (area.x + m, area.bottom() - m - probe.h),
            ];
            let hidden = |rc: Rect| {
                drawn
                    .iter()
                    .filter(|q| {
                        q.0 >= (rc.x - 4) as f64
                            && q.0 < (rc.right() + 4) as f64
                            && q.1 >= (rc.y - 4) as f64
                            && q.1 < (rc.bottom() + 4) as f64
                    })
                    .count()
            };
            let best = corners
                .iter()
                .map(|&(x, y)| legend_rect(&entries, x, y))
                .min_by_key(|&rc| hidden(rc))
                .expect("four corners");
            draw_legend(c, &entries, best);
        } else if !entries.is_empty() {
            let rc = legend_rect(&entries, area.right() - 8 - probe_w(&entries), area.y + 8);
            draw_legend(c, &entries, rc);
        }
    }
}

fn probe_w(entries: &[(usize, String)]) -> i64 {
    legend_rect(entries, 0, 0).w
}

/// Centred moving average over `window` kept points (points that fail `keep` stay gaps).
fn moving_average(
    pts: &[(f64, f64)],
    window: usize,
    keep: impl Fn(&(f64, f64)) -> bool,
) -> Vec<(f64, f64)> {
    let half = window / 2;
    (0..pts.len())
        .map(|i| {
            if !keep(&pts[i]) {
                return (f64::NAN, f64::NAN);
            }
            let a = i.saturating_sub(half);
            let b = (i + half + 1).min(pts.len());
            let (mut sum, mut n) = (0.0, 0usize);
            for q in &pts[a..b] {
                if keep(q) {
                    sum += q.1;
                    n += 1;
                }
            }
            (pts[i].0, sum / n as f64)
        })
        .collect()
}

#[cfg(test)]
mod tests;
