//! Training logs: a CSV of every loss term per step, a PNG plot of the curves (drawn with
//! [`crate::export::plot`]), and the progress bar.

use std::fs::{File, OpenOptions};
use std::io::{BufRead, BufReader, BufWriter, Write};
use std::path::{Path, PathBuf};

use crate::error::{Error, Result};
use crate::export::plot::LinePlot;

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

/// Plots a log's loss terms as a PNG: one panel per group of terms (the total with its per-scale
/// totals and the reference loss, then photometric, consistency, geometric, smoothness in log
/// order), one line per scale, log₁₀ y axis, a moving average over the raw values once there are
/// enough steps. Terms that are zero at every step (e.g. the geometric loss of Monodepth2) are
/// left out. Returns the plotted column names.
///
/// # Errors
/// I/O or parse errors naming the files.
pub fn plot_losses(csv: &Path, png: &Path) -> Result<Vec<String>> {
    let (names, rows) = read_log(csv)?;
    let steps: Vec<f64> = rows.iter().map(|(s, _)| *s).collect();
    let column = |i: usize| -> Vec<f64> {
        rows.iter()
            .map(|(_, v)| v.get(i).copied().unwrap_or(f64::NAN))
            .collect()
    };
    let group_of = |n: &str| match n.split('/').next().unwrap_or(n) {
        "reference" => "loss".to_string(),
        g => g.to_string(),
    };
    let mut groups: Vec<(String, Vec<usize>)> = vec![("loss".into(), Vec::new())];
    for (i, n) in names.iter().enumerate() {
        if !rows.is_empty() && column(i).iter().all(|&v| v == 0.0) {
            continue;
        }
        let g = group_of(n);
        match groups.iter_mut().find(|(k, _)| *k == g) {
            Some((_, cols)) => cols.push(i),
            None => groups.push((g, vec![i])),
        }
    }
    groups.retain(|(_, cols)| !cols.is_empty());
    // The total leads its panel (it is what the legend reader looks for first).
    for (_, cols) in &mut groups {
        cols.sort_by_key(|&i| names[i] != "loss");
    }
    let window = if rows.len() >= 60 {
        (rows.len() / 40) | 1
    } else {
        1
    };
    let mut plot = LinePlot::new(&format!("Training losses over {} steps", rows.len()))
        .x_label("step")
        .y_label("loss")
        .log_y(true)
        .smooth(window);
    let mut plotted = Vec::new();
    for (g, cols) in &groups {
        plot = plot.panel(&match g.as_str() {
            "loss" => "total (mean over scales + reference)".to_string(),
            other => other.to_string(),
        });
        for &i in cols {
            let n = &names[i];
            let label = match n.split_once('/') {
                Some((_, s)) => s
                    .strip_prefix('s')
                    .map_or(s.to_string(), |k| format!("scale {k}")),
                None if n == "loss" => "total".to_string(),
                None => n.clone(),
            };
            plot = plot.series(&label, &steps, &column(i));
            plotted.push(n.clone());
        }
    }
    if plotted.is_empty() {
        plot = plot.panel("total").series("loss", &[], &[]);
    }
    plot.save(png)?;
    Ok(plotted)
}
