//! Training checkpoints: the whole state of a run in one safetensors file — every parameter and
//! buffer (`model/<name>`), Adam's moments (`adam.m/<name>`, `adam.v/<name>`), and in the metadata
//! the step, epoch, Adam's step count and the options as JSON.
//!
//! Writing goes to `<file>.tmp` first and is renamed over the old file only when complete, so an
//! error (or a kill) during a save leaves the previous checkpoint intact; the file is the canonical
//! one of [`crate::tensor::safetensors`], so the same run writes the same bytes.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use crate::error::{Error, Result};
use crate::nn::ParamStore;
use crate::nn::optim::AdamState;
use crate::tensor::Tensor;
pub use crate::tensor::safetensors::write_atomic;
use crate::tensor::safetensors::{self, SafetensorsFile};

use super::options::TrainOptions;

/// Where training stands.
#[derive(Clone, Debug, PartialEq)]
pub struct Progress {
    /// Optimiser steps done.
    pub step: u64,
    /// Current epoch.
    pub epoch: usize,
    /// Batches of `epoch` already consumed.
    pub batch_in_epoch: usize,
}

/// Removes a `<checkpoint>.tmp` left by a save that was killed before its rename, so that it can
/// neither be mistaken for a checkpoint nor fill the disk.
///
/// # Errors
/// [`Error::Io`] naming the file when it exists but cannot be removed.
pub fn remove_stale_tmp(checkpoint: &Path) -> Result<()> {
    let mut tmp = checkpoint.as_os_str().to_owned();
    tmp.push(".tmp");
    let tmp = PathBuf::from(tmp);
    match std::fs::remove_file(&tmp) {
        Err(e) if e.kind() != std::io::ErrorKind::NotFound => Err(Error::io(&tmp, e)),
        _ => Ok(()),
    }
}

/// Fails unless the checkpoint was saved for the same kind of model as `opts` (read from its
/// metadata before any tensor, so a Monodepth2 run resumed as TC-Depth is reported as that and
/// not as a missing tensor).
///
/// # Errors
/// [`Error::Config`] naming the file and both models.
pub fn check_model_kind(checkpoint: &Path, opts: &TrainOptions) -> Result<()> {
    let saved = read_options(checkpoint)?;
    if saved.model != opts.model || saved.width_multiplier != opts.width_multiplier {
        return Err(Error::Config(format!(
            "{}: the run was trained as model {:?} at width multiplier {}; it cannot be resumed \
             as {:?} at {} (use another --out, or the same --model / --width-multiplier)",
            checkpoint.display(),
            saved.model,
            saved.width_multiplier,
            opts.model,
            opts.width_multiplier
        )));
    }
    Ok(())
}

/// The options whose change breaks a bit-exact resume, as (option, saved, requested) for each
/// one that differs between the checkpoint's recorded options and `opts`.
pub fn resume_differences(
    saved: &TrainOptions,
    opts: &TrainOptions,
) -> Vec<(String, String, String)> {
    let fields: [(&str, String, String); 13] = [
        (
            "--model",
            format!("{:?}", saved.model),
            format!("{:?}", opts.model),
        ),
        ("--seed", saved.seed.to_string(), opts.seed.to_string()),
        (
            "--learning-rate",
            saved.learning_rate.to_string(),
            opts.learning_rate.to_string(),
        ),
        (
            "--batch-size",
            saved.batch_size.to_string(),
            opts.batch_size.to_string(),
        ),
        (
            "--height",
            saved.height.to_string(),
            opts.height.to_string(),
        ),
        ("--width", saved.width.to_string(), opts.width.to_string()),
        (
            "--width-multiplier",
            saved.width_multiplier.to_string(),
            opts.width_multiplier.to_string(),
        ),
        (
            "--data",
            saved.data.display().to_string(),
            opts.data.display().to_string(),
        ),
        (
            "--split-dir",
            saved.split_dir().display().to_string(),
            opts.split_dir().display().to_string(),
        ),
        (
            "--no-augment",
            (!saved.augment).to_string(),
            (!opts.augment).to_string(),
        ),
        (
            "--teacher",
            format!("{:?}", saved.teacher),
            format!("{:?}", opts.teacher),
        ),
        (
            "--lr-milestones",
            format!("{:?}", saved.lr_milestones),
            format!("{:?}", opts.lr_milestones),
        ),
        (
            "--min-depth/--max-depth",
            format!("{}..{}", saved.min_depth, saved.max_depth),
            format!("{}..{}", opts.min_depth, opts.max_depth),
        ),
    ];
    fields
        .into_iter()
        .filter(|(_, a, b)| a != b)
        .map(|(k, a, b)| (k.to_string(), a, b))
        .collect()
}

/// Fails if resuming `checkpoint` with `opts` would not continue the run bit-exactly (another
/// seed, learning rate, batch size, input size, data or model), naming every option that differs.
///
/// # Errors
/// [`Error::Config`] listing the differences and how to override.
pub fn check_resume(checkpoint: &Path, opts: &TrainOptions) -> Result<()> {
    let saved = read_options(checkpoint)?;
    let diff = resume_differences(&saved, opts);
    if diff.is_empty() {
        return Ok(());
    }
    let list: Vec<String> = diff
        .iter()
        .map(|(k, a, b)| format!("{k} {b} (checkpoint: {a})"))
        .collect();
    Err(Error::Config(format!(
        "--resume {}: {} option(s) differ from the run being resumed, which breaks bit-exact \
         continuation: {}; pass the same values, or --force-resume to continue anyway",
        checkpoint.display(),
        diff.len(),
        list.join(", ")
    )))
}

/// File name of the full checkpoint inside a run folder.
pub const CHECKPOINT_FILE: &str = "checkpoint.safetensors";

/// File name of the run's options (JSON) inside a run folder.
pub const OPTIONS_FILE: &str = "options.json";

/// The checkpoint file `path` designates: `path` itself if it is a file, else
/// `<path>/checkpoint.safetensors` (a `tcdepth train --out` folder).
///
/// # Errors
/// [`Error::Data`] naming the path when neither exists.
pub fn resolve(path: &Path) -> Result<PathBuf> {
    if path.is_file() {
        return Ok(path.to_path_buf());
    }
    if path.is_dir() {
        let f = path.join(CHECKPOINT_FILE);
        if f.is_file() {
            return Ok(f);
        }
        return Err(Error::Data(format!(
            "--checkpoint {}: the folder has no {CHECKPOINT_FILE} (expected the --out folder of `tcdepth train`, or a checkpoint file)",
            path.display()
        )));
    }
    Err(Error::Data(format!(
        "--checkpoint {}: no such file or folder",
        path.display()
    )))
}

/// Reads the options recorded in a checkpoint's metadata without reading its tensors (only the
/// safetensors header, validated against the file's length).
///
/// # Errors
/// [`Error::Io`] / [`Error::Weights`] naming the file when it cannot be read, is not a tcdepth
/// checkpoint, or lacks the options.
pub fn read_options(path: &Path) -> Result<TrainOptions> {
    let werr = |m: String| Error::Weights(format!("{}: {m}", path.display()));
    let header = safetensors::read_header(path)?;
    let field = |k: &str| header.metadata.get(k).map(String::as_str);
    if field("format") != Some("tcdepth-checkpoint-1") {
        return Err(werr(
            "not a tcdepth training checkpoint (metadata `format` missing)".into(),
        ));
    }
    serde_json::from_str(field("options").unwrap_or(""))
        .map_err(|e| werr(format!("metadata `options`: {e}")))
}

/// Saves a full training checkpoint.
///
/// # Errors
/// [`Error::Io`] / [`Error::Weights`] naming the file.
pub fn save(
    path: &Path,
    store: &ParamStore,
    adam: &AdamState,
    progress: &Progress,
    options: &TrainOptions,
) -> Result<()> {
    let mut list: Vec<(String, &Tensor)> = store
        .ids()
        .map(|id| (format!("model/{}", store.name(id)), store.get(id)))
        .collect();
    for (name, m, v) in &adam.moments {
        list.push((format!("adam.m/{name}"), m));
        list.push((format!("adam.v/{name}"), v));
    }
    let meta = BTreeMap::from([
        ("format".to_string(), "tcdepth-checkpoint-1".to_string()),
        ("step".to_string(), progress.step.to_string()),
        ("epoch".to_string(), progress.epoch.to_string()),
        (
            "batch_in_epoch".to_string(),
            progress.batch_in_epoch.to_string(),
        ),
        ("adam_step".to_string(), adam.step.to_string()),
        (
            "options".to_string(),
            serde_json::to_string(options).map_err(|e| Error::Config(e.to_string()))?,
        ),
    ]);
    safetensors::write(path, &list, &meta)
}

/// A checkpoint read back.
pub struct Loaded {
    /// Where the run stood.
    pub progress: Progress,
    /// Adam's state.
    pub adam: AdamState,
    /// The options the run was started with.
    pub options: TrainOptions,
}

/// Loads a checkpoint into `store` (every entry must be present with its shape) and returns the
/// rest of the state. `store` is unchanged on error.
///
/// # Errors
/// [`Error::Weights`] naming the file and the missing / unexpected / mis-shaped tensor.
pub fn load(path: &Path, store: &mut ParamStore) -> Result<Loaded> {
    let werr = |m: String| Error::Weights(format!("{}: {m}", path.display()));
    let file = SafetensorsFile::read(path)?;
    let meta = file.metadata();
    if meta.get("format").map(String::as_str) != Some("tcdepth-checkpoint-1") {
        return Err(werr(
            "not a tcdepth training checkpoint (metadata `format` missing)".into(),
        ));
    }
    let num = |k: &str| -> Result<u64> {
        meta.get(k)
            .and_then(|v| v.parse().ok())
            .ok_or_else(|| werr(format!("metadata `{k}` missing or not a number")))
    };
    let progress = Progress {
        step: num("step")?,
        epoch: num("epoch")? as usize,
        batch_in_epoch: num("batch_in_epoch")? as usize,
    };
    let options: TrainOptions =
        serde_json::from_str(meta.get("options").map(String::as_str).unwrap_or(""))
            .map_err(|e| werr(format!("metadata `options`: {e}")))?;
    let mut values = Vec::with_capacity(store.len());
    for id in store.ids() {
        let name = store.name(id);
        let t = file.tensor(&format!("model/{name}"))?;
        if t.shape() != store.get(id).shape() {
            return Err(werr(format!(
                "tensor `model/{name}` has shape {:?}, the model expects {:?}",
                t.shape(),
                store.get(id).shape()
            )));
        }
        values.push(t);
    }
    let mut model_names = 0;
    let mut moments = Vec::new();
    for name in file.names() {
        if let Some(n) = name.strip_prefix("model/") {
            if store.find(n).is_none() {
                return Err(werr(format!(
                    "unexpected tensor `{name}` (not part of this model)"
                )));
            }
            model_names += 1;
        } else if let Some(n) = name.strip_prefix("adam.m/") {
            moments.push((
                n.to_string(),
                file.tensor(name)?,
                file.tensor(&format!("adam.v/{n}"))?,
            ));
        }
    }
    debug_assert_eq!(model_names, store.len());
    // Deterministic order: the store's.
    moments.sort_by_key(|(n, _, _)| store.find(n).map(|i| i.index()).unwrap_or(usize::MAX));
    let ids: Vec<_> = store.ids().collect();
    for (id, v) in ids.into_iter().zip(values) {
        *store.get_mut(id) = v;
    }
    Ok(Loaded {
        progress,
        adam: AdamState {
            step: num("adam_step")?,
            moments,
        },
        options,
    })
}
