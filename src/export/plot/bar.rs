//! Grouped bar charts with mean ± sd error bars, value labels and reference lines.

use std::path::Path;

use image::RgbImage;

use super::canvas::{Canvas, HAlign, Rect, VAlign};
use super::{
    Axis, BODY, INK, MUTED, PALETTE, TEXT_H, TICK, draw_axes, draw_title, font, save_png,
    title_height, value_label,
};
use crate::error::{Error, Result};

/// A group label and its bars (name, mean, sd).
type Group = (String, Vec<(String, f64, f64)>);

/// Bar chart: groups along x (e.g. "k = 3", "k = 5"), inside each a bar per name (e.g. a model)
/// with height `mean` and an error bar `mean ± sd` (omitted when `sd` is NaN, e.g. one seed).
/// A name keeps its colour across groups; the legend under the title lists the names. Each bar
/// carries its mean as a label; a NaN mean draws "n/a" instead of a bar. Reference lines (e.g. a
/// constant-depth prediction) are dashed and labelled with their value.
#[derive(Clone, Debug)]
pub struct BarPlot {
    title: String,
    y_label: String,
    groups: Vec<Group>,
    refs: Vec<(String, f64)>,
    height: i64,
}

/// Pixel geometry of one bar (for drawing and for tests).
#[derive(Clone, Debug)]
pub(super) struct BarGeom {
    pub rect: Option<Rect>,
    pub centre: i64,
    /// Rows of the error bar's ends (top, bottom).
    pub err: Option<(i64, i64)>,
    pub colour: usize,
    pub label: String,
    pub label_y: i64,
}

pub(super) struct BarLayout {
    pub width: i64,
    pub top: i64,
    pub area: Rect,
    pub axis: Axis,
    pub names: Vec<String>,
    pub bars: Vec<BarGeom>,
}

const BAR_W: i64 = 64;
const BAR_GAP: i64 = 8;
const GROUP_PAD: i64 = 56;

impl BarPlot {
    pub fn new(title: &str) -> BarPlot {
        BarPlot {
            title: title.into(),
            y_label: String::new(),
            groups: Vec::new(),
            refs: Vec::new(),
            height: 460,
        }
    }

    /// Label of the y axis.
    pub fn y_label(mut self, label: &str) -> Self {
        self.y_label = label.into();
        self
    }

    /// Adds a group of bars `(name, mean, sd)` under `label`.
    pub fn group(mut self, label: &str, bars: &[(&str, f64, f64)]) -> Self {
        self.groups.push((
            label.into(),
            bars.iter()
                .map(|&(n, m, s)| (n.to_string(), m, s))
                .collect(),
        ));
        self
    }

    /// A dashed horizontal line at `y`, labelled "`label` (y)".
    pub fn reference_line(mut self, label: &str, y: f64) -> Self {
        self.refs.push((label.into(), y));
        self
    }

    /// Figure height in pixels (default 460; the width follows from the number of bars).
    pub fn height(mut self, px: u32) -> Self {
        self.height = px.max(240) as i64;
        self
    }

    pub(super) fn layout(&self) -> Result<BarLayout> {
        let fail = |what: String| Error::Data(format!("bar plot `{}`: {what}", self.title));
        if self.groups.iter().all(|(_, b)| b.is_empty()) {
            return Err(fail("no bars to plot".into()));
        }
        for (g, bars) in &self.groups {
            for (n, _, s) in bars {
                if *s < 0.0 || s.is_infinite() {
                    return Err(fail(format!(
                        "bar `{n}` in group `{g}` has standard deviation {s}, expected ≥ 0 or NaN"
                    )));
                }
            }
        }
        if let Some((l, y)) = self.refs.iter().find(|(_, y)| !y.is_finite()) {
            return Err(fail(format!("reference line `{l}` is at {y}")));
        }
        let mut names: Vec<String> = Vec::new();
        for (_, bars) in &self.groups {
            for (n, _, _) in bars {
                if !names.contains(n) {
                    names.push(n.clone());
                }
            }
        }
        let (mut lo, mut hi) = (0f64, 0f64);
        for (_, bars) in &self.groups {
            for &(_, m, s) in bars {
                if m.is_finite() {
                    let s = if s.is_finite() { s } else { 0.0 };
                    lo = lo.min(m - s);
                    hi = hi.max(m + s);
                }
            }
        }
        for (_, y) in &self.refs {
            lo = lo.min(*y);
            hi = hi.max(*y);
        }
        // Room for the value labels above the tallest bar.
        let pad = 0.14 * (hi - lo).max(f64::MIN_POSITIVE);
        let hi_p = if hi > 0.0 { hi + pad } else { hi };
        let lo_p = if lo < 0.0 { lo - pad } else { lo };
        let top = title_height(&self.title, "") + if names.len() > 1 { TEXT_H + 14 } else { 0 };
        let label_lines = self
            .groups
            .iter()
            .map(|(l, b)| wrap(l, group_width(b.len()) + GROUP_PAD - 8).len())
            .max()
            .unwrap_or(1) as i64;
        let bottom = TICK + 8 + label_lines * (TEXT_H + 4) + 10;
        let plot_h = (self.height - top - bottom - 8).max(60);
        let axis = Axis::new(lo_p, hi_p, false, (plot_h / 60).clamp(3, 8) as usize);
        let left =
            12 + if self.y_label.is_empty() {
                0
            } else {
                TEXT_H + 12
            } + axis.widest_label()
                + 5
                + TICK;
        let plot_w: i64 = self
            .groups
            .iter()
            .map(|(_, b)| group_width(b.len()) + GROUP_PAD)
            .sum();
        let ref_w = self
            .refs
            .iter()
            .map(|(l, y)| font::text_width(&ref_label(l, *y), BODY) + 12)
            .max()
            .unwrap_or(0);
        let plot_w = plot_w.max(260);
        let legend_w = legend_row_width(&names);
        let right = 24 + ref_w;
        let width = (left + plot_w + right)
            .max(legend_w + 40)
            .max(font::text_width(&self.title, super::TITLE) + 40);
        let area = Rect {
            x: left + (width - right - left - plot_w) / 2,
            y: top,
            w: plot_w,
            h: plot_h,
        };
        let py = |v: f64| {
            (area.bottom() as f64 - 1.0 - axis.frac(v) * (area.h - 1) as f64).round() as i64
        };
        let mut bars = Vec::new();
        let total: i64 = self
            .groups
            .iter()
            .map(|(_, b)| group_width(b.len()) + GROUP_PAD)
            .sum();
        let mut gx = area.x + (area.w - total) / 2 + GROUP_PAD / 2;
        let base = py(0.0);
        for (_, gb) in &self.groups {
            for (k, (n, m, s)) in gb.iter().enumerate() {
                let x = gx + k as i64 * (BAR_W + BAR_GAP);
                let centre = x + BAR_W / 2;
                let colour = names.iter().position(|q| q == n).unwrap_or(0);
                if !m.is_finite() {
                    bars.push(BarGeom {
                        rect: None,
                        centre,
                        err: None,
                        colour,
                        label: "n/a".into(),
                        label_y: base - 6,
                    });
                    continue;
                }
                let ym = py(*m);
                let rect = Rect {
                    x,
                    y: ym.min(base),
                    w: BAR_W,
                    h: (ym - base).abs().max(1),
                };
                let err = s.is_finite().then(|| (py(m + s), py(m - s)));
                let label_y = if *m >= 0.0 {
                    err.map_or(ym, |e| e.0).min(ym) - 8
                } else {
                    err.map_or(ym, |e| e.1).max(ym) + 8 + font::CAP_ROWS * BODY
                };
                bars.push(BarGeom {
                    rect: Some(rect),
                    centre,
                    err,
                    colour,
                    label: value_label(*m),
                    label_y,
                });
            }
            gx += group_width(gb.len()) + GROUP_PAD;
        }
        Ok(BarLayout {
            width,
            top,
            area,
            axis,
            names,
            bars,
        })
    }

    /// Draws the chart.
    ///
    /// # Errors
    /// [`Error::Data`] naming the figure for no bars, a negative or infinite sd, or a non-finite
    /// reference line.
    pub fn render(&self) -> Result<RgbImage> {
        let l = self.layout()?;
        let mut c = Canvas::new(l.width, self.height);
        draw_title(&mut c, &self.title, "");
        if l.names.len() > 1 {
            let y = l.top - TEXT_H - 10;
            let mut x = (l.width - legend_row_width(&l.names)) / 2;
            for (i, n) in l.names.iter().enumerate() {
                c.fill(
                    Rect {
                        x,
                        y: y + 1,
                        w: 14,
                        h: 14,
                    },
                    PALETTE[i % PALETTE.len()],
                );
                x += 20;
                x += c.text(n, x, y + 1, BODY, INK, HAlign::Left, VAlign::Top).w + 24;
            }
        }
        let area = l.area;
        draw_axes(&mut c, area, None, &l.axis);
        if !self.y_label.is_empty() {
            c.text_vertical(
                &self.y_label,
                12 + TEXT_H / 2,
                area.y + area.h / 2,
                BODY,
                INK,
            );
        }
        let mut gx = area.x
            + (area.w
                - self
                    .groups
                    .iter()
                    .map(|(_, b)| group_width(b.len()) + GROUP_PAD)
                    .sum::<i64>())
                / 2;
        for (g, gb) in &self.groups {
            let gw = group_width(gb.len()) + GROUP_PAD;
            for (i, line) in wrap(g, gw - 8).iter().enumerate() {
                let y = area.bottom() + TICK + 8 + i as i64 * (TEXT_H + 4);
                c.text(line, gx + gw / 2, y, BODY, INK, HAlign::Center, VAlign::Top);
            }
            gx += gw;
        }
        for b in &l.bars {
            if let Some(r) = b.rect {
                c.fill(r, PALETTE[b.colour % PALETTE.len()]);
            }
            if let Some((t, bo)) = b.err {
                c.fill(
                    Rect {
                        x: b.centre - 1,
                        y: t,
                        w: 2,
                        h: bo - t + 1,
                    },
                    INK,
                );
                for y in [t, bo] {
                    c.fill(
                        Rect {
                            x: b.centre - 9,
                            y: y - 1,
                            w: 18,
                            h: 2,
                        },
                        INK,
                    );
                }
            }
        }
        let py = |v: f64| {
            (area.bottom() as f64 - 1.0 - l.axis.frac(v) * (area.h - 1) as f64).round() as i64
        };
        // The zero line separates positive and negative bars.
        c.fill(
            Rect {
                x: area.x,
                y: py(0.0),
                w: area.w,
                h: 1,
            },
            [120, 120, 120],
        );
        for (label, y) in &self.refs {
            let yy = py(*y);
            c.dashed_hline(area.x, area.right(), yy, 2, [60, 60, 60]);
            c.text(
                &ref_label(label, *y),
                area.right() + 10,
                yy,
                BODY,
                INK,
                HAlign::Left,
                VAlign::Middle,
            );
        }
        for b in &l.bars {
            let colour = if b.rect.is_some() { INK } else { MUTED };
            // A light backing keeps the label readable where it crosses a grid or reference line.
            let tr = super::canvas::text_rect(
                &b.label,
                b.centre,
                b.label_y,
                BODY,
                HAlign::Center,
                VAlign::Baseline,
            );
            c.fill_alpha(
                Rect {
                    x: tr.x - 3,
                    y: tr.y - 2,
                    w: tr.w + 6,
                    h: font::CAP_ROWS * BODY + 4,
                },
                [255, 255, 255],
                0.8,
            );
            c.text(
                &b.label,
                b.centre,
                b.label_y,
                BODY,
                colour,
                HAlign::Center,
                VAlign::Baseline,
            );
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

fn ref_label(label: &str, y: f64) -> String {
    format!("{label} ({})", value_label(y))
}

fn group_width(n: usize) -> i64 {
    let n = n.max(1) as i64;
    n * BAR_W + (n - 1) * BAR_GAP
}

fn legend_row_width(names: &[String]) -> i64 {
    names
        .iter()
        .map(|n| 20 + font::text_width(n, BODY) + 24)
        .sum::<i64>()
        - 24
}

/// Splits `s` at spaces into lines no wider than `max` pixels (a single long word stays whole).
fn wrap(s: &str, max: i64) -> Vec<String> {
    let mut lines: Vec<String> = Vec::new();
    for w in s.split(' ') {
        match lines.last_mut() {
            Some(l) if font::text_width(&format!("{l} {w}"), BODY) <= max => {
                l.push(' ');
                l.push_str(w);
            }
            _ => lines.push(w.to_string()),
        }
    }
    lines
}
