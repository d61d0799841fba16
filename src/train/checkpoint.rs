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
