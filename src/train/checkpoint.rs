//! Training checkpoints: the whole state of a run in one safetensors file — every parameter and
//! buffer (`model/<name>`), Adam's moments (`adam.m/<name>`, `adam.v/<name>`), and in the metadata
//! the step, epoch, Adam's step count and the options as JSON.
//!
//! Writing goes to `<file>.tmp` first and is renamed over the old file only when complete, so an
//! error (or a kill) during a save leaves the previous checkpoint intact.

use std::collections::HashMap;
use std::path::{Path, PathBuf};

use safetensors::tensor::{Dtype, SafeTensors, TensorView};

use crate::error::{Error, Result};
use crate::nn::ParamStore;
use crate::nn::optim::AdamState;
use crate::tensor::Tensor;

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

fn bytes_of(t: &Tensor) -> Vec<u8> {
    t.data().iter().flat_map(|v| v.to_le_bytes()).collect()
}

/// Writes `tensors` with `meta` to `path` atomically (temp file + rename).
///
/// # Errors
/// [`Error::Io`] / [`Error::Weights`] naming the file.
pub fn write_tensors(
    path: &Path,
    tensors: &[(String, &Tensor)],
    meta: HashMap<String, String>,
) -> Result<()> {
    let raw: Vec<(String, Vec<usize>, Vec<u8>)> = tensors
        .iter()
        .map(|(n, t)| (n.clone(), t.shape().to_vec(), bytes_of(t)))
        .collect();
    let views = raw
        .iter()
        .map(|(n, s, b)| {
            TensorView::new(Dtype::F32, s.clone(), b)
                .map(|v| (n.clone(), v))
                .map_err(|e| Error::Weights(format!("{}: tensor `{n}`: {e}", path.display())))
        })
        .collect::<Result<Vec<_>>>()?;
    let buf = safetensors::tensor::serialize(views, Some(meta))
        .map_err(|e| Error::Weights(format!("{}: {e}", path.display())))?;
    write_atomic(path, &canonical_header(buf, path)?)
}

/// The same file with its JSON header's keys in sorted order. `serialize` writes the metadata in
/// `HashMap` order, which differs from process to process; sorted, the same training run writes
/// the same bytes. The data section is untouched (its offsets are relative to its start).
fn canonical_header(buf: Vec<u8>, path: &Path) -> Result<Vec<u8>> {
    let bad = |why: &str| Error::Weights(format!("{}: {why}", path.display()));
    let len_bytes: [u8; 8] = buf
        .get(..8)
        .and_then(|b| b.try_into().ok())
        .ok_or_else(|| bad("serialised file shorter than its header length"))?;
    let n = usize::try_from(u64::from_le_bytes(len_bytes))
        .ok()
        .filter(|&n| n <= buf.len() - 8)
        .ok_or_else(|| bad("serialised header length past the end"))?;
    // serde_json's `Value` keeps object keys in a BTreeMap: re-serialising sorts them.
    let header: serde_json::Value = serde_json::from_slice(&buf[8..8 + n])
        .map_err(|e| bad(&format!("serialised header: {e}")))?;
    let mut text =
        serde_json::to_vec(&header).map_err(|e| bad(&format!("serialised header: {e}")))?;
    // The data section starts 8-byte aligned, as the format's writer pads it.
    while text.len() % 8 != 0 {
        text.push(b' ');
    }
    let mut out = Vec::with_capacity(8 + text.len() + buf.len() - 8 - n);
    out.extend_from_slice(&(text.len() as u64).to_le_bytes());
    out.extend_from_slice(&text);
    out.extend_from_slice(&buf[8 + n..]);
    Ok(out)
}

/// Writes `bytes` to `path` atomically: `<path>.tmp` first, renamed over `path` when complete
/// (creating the parent folder), so a failed or killed write leaves the previous file intact.
///
/// # Errors
/// [`Error::Io`] naming the file.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> Result<()> {
    if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir).map_err(|e| Error::io(dir, e))?;
    }
    let mut tmp = path.as_os_str().to_owned();
    tmp.push(".tmp");
    let tmp = PathBuf::from(tmp);
    std::fs::write(&tmp, bytes).map_err(|e| Error::io(&tmp, e))?;
    std::fs::rename(&tmp, path).map_err(|e| Error::io(path, e))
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
/// safetensors header: an 8-byte little-endian length, then that many bytes of JSON).
///
/// # Errors
/// [`Error::Io`] / [`Error::Weights`] naming the file when it cannot be read, is not a tcdepth
/// checkpoint, or lacks the options.
pub fn read_options(path: &Path) -> Result<TrainOptions> {
    use std::io::Read as _;
    let werr = |m: String| Error::Weights(format!("{}: {m}", path.display()));
    let mut f = std::fs::File::open(path).map_err(|e| Error::io(path, e))?;
    let len = f.metadata().map_err(|e| Error::io(path, e))?.len();
    let mut n = [0u8; 8];
    f.read_exact(&mut n)
        .map_err(|_| werr("too short for a safetensors file".into()))?;
    let n = u64::from_le_bytes(n);
    if n > len.saturating_sub(8) || n > 100 << 20 {
        return Err(werr(format!(
            "header length {n} does not fit the file ({len} bytes): not a safetensors file"
        )));
    }
    let mut header = vec![0u8; n as usize];
    f.read_exact(&mut header).map_err(|e| Error::io(path, e))?;
    let json: serde_json::Value =
        serde_json::from_slice(&header).map_err(|e| werr(format!("header is not JSON: {e}")))?;
    let meta = json.get("__metadata__");
    let field = |k: &str| meta.and_then(|m| m.get(k)).and_then(|v| v.as_str());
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
/// As [`write_tensors`].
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
    let meta: HashMap<String, String> = [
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
    ]
    .into();
    write_tensors(path, &list, meta)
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
    let bytes = std::fs::read(path).map_err(|e| Error::io(path, e))?;
    let werr = |m: String| Error::Weights(format!("{}: {m}", path.display()));
    let (_, header) = SafeTensors::read_metadata(&bytes).map_err(|e| werr(e.to_string()))?;
    let meta = header.metadata().clone().unwrap_or_default();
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
    let st = SafeTensors::deserialize(&bytes).map_err(|e| werr(e.to_string()))?;
    let read = |name: &str| -> Result<Tensor> {
        let v = st
            .tensor(name)
            .map_err(|_| werr(format!("tensor `{name}` missing")))?;
        if v.dtype() != Dtype::F32 {
            return Err(werr(format!(
                "tensor `{name}` is {:?}, expected F32",
                v.dtype()
            )));
        }
        let data = v
            .data()
            .chunks_exact(4)
            .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
            .collect();
        Ok(Tensor::from_vec(v.shape(), data))
    };
    let mut values = Vec::with_capacity(store.len());
    for id in store.ids() {
        let name = store.name(id);
        let t = read(&format!("model/{name}"))?;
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
    for name in st.names() {
        if let Some(n) = name.strip_prefix("model/") {
            if store.find(n).is_none() {
                return Err(werr(format!(
                    "unexpected tensor `{name}` (not part of this model)"
                )));
            }
            model_names += 1;
        } else if let Some(n) = name.strip_prefix("adam.m/") {
            moments.push((n.to_string(), read(name)?, read(&format!("adam.v/{n}"))?));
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

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_same_checkpoint_is_the_same_bytes() {
        let dir = std::env::temp_dir().join(format!("tcdepth_ckpt_bytes_{}", std::process::id()));
        let t = Tensor::from_vec(&[2, 3], vec![1.0, 2.0, 3.0, 4.0, 5.0, 6.0]);
        let u = Tensor::from_vec(&[1], vec![7.0]);
        let tensors = [("b/x".to_string(), &t), ("a/y".to_string(), &u)];
        let meta = || -> HashMap<String, String> {
            (0..24)
                .map(|i| (format!("key{i}"), format!("{i}")))
                .collect()
        };
        let (p1, p2) = (dir.join("1.safetensors"), dir.join("2.safetensors"));
        write_tensors(&p1, &tensors, meta()).unwrap();
        write_tensors(&p2, &tensors, meta()).unwrap();
        let (b1, b2) = (std::fs::read(&p1).unwrap(), std::fs::read(&p2).unwrap());
        assert_eq!(b1, b2);
        let (_, m) = safetensors::SafeTensors::read_metadata(&b1).unwrap();
        assert_eq!(m.metadata().as_ref().map(|m| m.len()), Some(24));
        let st = safetensors::SafeTensors::deserialize(&b1).unwrap();
        assert_eq!(st.tensor("b/x").unwrap().data(), bytes_of(&t).as_slice());
        let _ = std::fs::remove_dir_all(&dir);
    }
}
