//! Training logs: a CSV of every loss term per step, a PNG plot of the curves, and the progress
//! bar.

use std::fs::{File, OpenOptions};
use std::io::{BufRead, BufReader, BufWriter, Write};
use std::path::{Path, PathBuf};

use image::{Rgb, RgbImage};
use indicatif::{ProgressBar, ProgressDrawTarget, ProgressStyle};

use crate::error::{Error, Result};

/// Appends one row per step: `step,epoch,lr,examples_per_s,<term>…`.
pub struct LossLog {
    path: PathBuf,
    out: BufWriter<File>,
    header_written: bool,
}

impl LossLog {
    /// Opens a new log file, or with `resume_at = Some(step)` continues one cut back to the rows
    /// of steps ≤ `step` (the checkpoint's), so that the steps redone after a resume are not
    /// logged twice.
    ///
    /// # Errors
    /// I/O errors naming the file.
    pub fn open(path: &Path, resume_at: Option<u64>) -> Result<LossLog> {
        let kept = match resume_at {
            Some(step) if path.exists() => {
                let text = std::fs::read_to_string(path).map_err(|e| Error::io(path, e))?;
                let mut kept = String::new();
                for (i, line) in text.lines().enumerate() {
                    let row_step = line.split(',').next().and_then(|t| t.parse::<u64>().ok());
                    if (i == 0 && row_step.is_none()) || row_step.is_some_and(|s| s <= step) {
                        kept.push_str(line);
                        kept.push('\n');
                    }
                }
                kept
            }
            _ => String::new(),
        };
        let mut f = OpenOptions::new()
            .create(true)
            .write(true)
            .truncate(true)
            .open(path)
            .map_err(|e| Error::io(path, e))?;
        f.write_all(kept.as_bytes())
            .map_err(|e| Error::io(path, e))?;
        Ok(LossLog {
            path: path.to_path_buf(),
            out: BufWriter::new(f),
            header_written: !kept.is_empty(),
        })
    }

    /// Writes one step.
    ///
    /// # Errors
    /// I/O errors naming the file.
    pub fn append(
        &mut self,
        step: u64,
        epoch: usize,
        lr: f64,
        rate: f64,
        terms: &[(String, f32)],
    ) -> Result<()> {
        let io = |e| Error::io(&self.path, e);
        if !self.header_written {
            let names: Vec<&str> = terms.iter().map(|(n, _)| n.as_str()).collect();
            writeln!(self.out, "step,epoch,lr,examples_per_s,{}", names.join(",")).map_err(io)?;
            self.header_written = true;
        }
        let vals: Vec<String> = terms.iter().map(|(_, v)| format!("{v:.6e}")).collect();
        writeln!(
            self.out,
            "{step},{epoch},{lr:.3e},{rate:.3},{}",
            vals.join(",")
        )
        .map_err(|e| Error::io(&self.path, e))?;
        self.out.flush().map_err(|e| Error::io(&self.path, e))
    }

    /// Flushes the file.
    ///
    /// # Errors
    /// I/O errors naming the file.
    pub fn flush(&mut self) -> Result<()> {
        self.out.flush().map_err(|e| Error::io(&self.path, e))
    }
}

/// A progress bar over `total` steps (hidden when `show` is false or stderr is not a terminal).
pub fn progress_bar(show: bool, total: u64, pos: u64) -> ProgressBar {
    let bar = ProgressBar::with_draw_target(
        Some(total),
        if show {
            ProgressDrawTarget::stderr()
        } else {
            ProgressDrawTarget::hidden()
        },
    );
    bar.set_style(
        ProgressStyle::with_template("{bar:30} {pos}/{len} steps [{elapsed} < {eta}] {msg}")
            .unwrap_or_else(|_| ProgressStyle::default_bar()),
    );
    bar.set_position(pos);
    bar
}

/// Line colours of [`plot_losses`], in column order after `examples_per_s` (the legend lives in
/// the caller's report).
pub const PALETTE: [[u8; 3]; 8] = [
    [31, 119, 180],
    [255, 127, 14],
    [44, 160, 44],
    [214, 39, 40],
    [148, 103, 189],
    [140, 86, 75],
    [227, 119, 194],
    [127, 127, 127],
];

/// Column names after `examples_per_s`, and rows of (step, values).
pub type LogTable = (Vec<String>, Vec<(f64, Vec<f64>)>);

/// Reads a log CSV: (column names after `examples_per_s`, rows of (step, values)).
///
/// # Errors
/// I/O or parse errors naming the file and line.
pub fn read_log(path: &Path) -> Result<LogTable> {
    let f = File::open(path).map_err(|e| Error::io(path, e))?;
    let mut lines = BufReader::new(f).lines();
    let header = match lines.next() {
        Some(h) => h.map_err(|e| Error::io(path, e))?,
        None => return Ok((Vec::new(), Vec::new())),
    };
    let names: Vec<String> = header.split(',').skip(4).map(str::to_string).collect();
    let mut rows = Vec::new();
    for (i, l) in lines.enumerate() {
        let l = l.map_err(|e| Error::io(path, e))?;
        let cols: Vec<&str> = l.split(',').collect();
        let parse = |s: &str| {
            s.parse::<f64>()
                .map_err(|_| Error::parse(path, i + 2, format!("`{s}` is not a number")))
        };
        let step = parse(cols.first().copied().unwrap_or(""))?;
        let vals = cols
            .iter()
            .skip(4)
            .map(|s| parse(s))
            .collect::<Result<Vec<_>>>()?;
        rows.push((step, vals));
    }
    Ok((names, rows))
}

/// Plots the total loss and the scale-0 terms of a log (log-scale y) as a PNG: total in the first
/// palette colour, then each plotted term in order. Returns the plotted column names.
///
/// # Errors
/// I/O errors naming the files.
pub fn plot_losses(csv: &Path, png: &Path) -> Result<Vec<String>> {
    let (names, rows) = read_log(csv)?;
    let pick: Vec<usize> = names
        .iter()
        .enumerate()
        .filter(|(_, n)| n.as_str() == "loss" || n.ends_with("/s0") || n.as_str() == "reference")
        .map(|(i, _)| i)
        .collect();
    let (w, h) = (800u32, 400u32);
    let mut img = RgbImage::from_pixel(w, h, Rgb([255, 255, 255]));
    let (x0, y0, x1, y1) = (40i64, 10i64, w as i64 - 10, h as i64 - 30);
    for x in x0..=x1 {
        img.put_pixel(x as u32, y1 as u32, Rgb([0, 0, 0]));
    }
    for y in y0..=y1 {
        img.put_pixel(x0 as u32, y as u32, Rgb([0, 0, 0]));
    }
    let vals: Vec<f64> = rows
        .iter()
        .flat_map(|(_, v)| pick.iter().filter_map(|&i| v.get(i).copied()))
        .filter(|v| v.is_finite() && *v > 0.0)
        .collect();
    if rows.len() >= 2 && !vals.is_empty() {
        let lo = vals.iter().cloned().fold(f64::INFINITY, f64::min).log10();
        let hi = vals
            .iter()
            .cloned()
            .fold(f64::NEG_INFINITY, f64::max)
            .log10()
            .max(lo + 1e-6);
        let (s0, s1) = (rows[0].0, rows[rows.len() - 1].0.max(rows[0].0 + 1.0));
        let px = |s: f64| x0 + ((s - s0) / (s1 - s0) * (x1 - x0) as f64) as i64;
        let py = |v: f64| y1 - ((v.log10() - lo) / (hi - lo) * (y1 - y0) as f64) as i64;
        // Decade grid lines.
        let mut d = lo.floor();
        while d <= hi {
            if d >= lo {
                let y = py(10f64.powf(d));
                for x in (x0..=x1).step_by(4) {
                    img.put_pixel(x as u32, y.clamp(y0, y1) as u32, Rgb([200, 200, 200]));
                }
            }
            d += 1.0;
        }
        for (ci, &col) in pick.iter().enumerate() {
            let c = Rgb(PALETTE[ci % PALETTE.len()]);
            let mut prev: Option<(i64, i64)> = None;
            for (s, v) in &rows {
                let Some(&v) = v.get(col) else { continue };
                if !(v.is_finite() && v > 0.0) {
                    prev = None;
                    continue;
                }
                let p = (px(*s), py(v));
                if let Some(q) = prev {
                    line(&mut img, q, p, c);
                }
                prev = Some(p);
            }
        }
    }
    img.save(png).map_err(|e| Error::Image {
        path: png.to_path_buf(),
        reason: e.to_string(),
    })?;
    Ok(pick.iter().map(|&i| names[i].clone()).collect())
}

fn line(img: &mut RgbImage, a: (i64, i64), b: (i64, i64), c: Rgb<u8>) {
    let n = (b.0 - a.0).abs().max((b.1 - a.1).abs()).max(1);
    for k in 0..=n {
        let x = a.0 + (b.0 - a.0) * k / n;
        let y = a.1 + (b.1 - a.1) * k / n;
        if x >= 0 && y >= 0 && (x as u32) < img.width() && (y as u32) < img.height() {
            img.put_pixel(x as u32, y as u32, c);
        }
    }
}
