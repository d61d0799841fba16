//! safetensors save/load of a [`ParamStore`].
//!
//! * [`save`] writes every entry (parameters and buffers) under its store name, f32 little-endian,
//!   to `<path>.tmp` and renames it over `path`, so a crash never leaves a half-written file
//!   (the canonical files of [`crate::tensor::safetensors`], which also validates every read).
//! * [`load`] fills every entry of the store from a file and fails, naming the file and the
//!   tensor, on a **missing**, **unexpected** or **mis-shaped** tensor or a non-F32 dtype. Nothing
//!   in the store changes unless the whole file is valid.
//! * [`save_component`] / [`load_component`] do the same for the entries under one name prefix
//!   (`"encoder/"`), stripping / adding it, so that one store can hold several checkpoint
//!   components (`encoder`, `depth`, `ref_depth`, `spa_temp`, …) and each file uses the reference
//!   checkpoint's own names (`encoder.conv1.weight`) — the names `tools/convert_pth.py` writes.
//!
//! Tensors named `*.num_batches_tracked` in a file are PyTorch bookkeeping that tcdepth does not
//! keep (momentum is fixed at 0.1); they are accepted and ignored when loading.

use std::collections::BTreeMap;
use std::path::Path;

use crate::error::{Error, Result};
use crate::nn::{ParamId, ParamStore};
use crate::tensor::safetensors::{self, SafetensorsFile};

/// Writes the entries `ids` of `store` to `path` (atomically: temp file, then rename), under
/// their names with `strip` removed from the front.
fn write(store: &ParamStore, ids: &[ParamId], strip: &str, path: &Path) -> Result<()> {
    let list: Vec<(String, &crate::tensor::Tensor)> = ids
        .iter()
        .map(|&id| {
            let name = store.name(id);
            (
                name.strip_prefix(strip).unwrap_or(name).to_string(),
                store.get(id),
            )
        })
        .collect();
    let meta = BTreeMap::from([("format".to_string(), "pt".to_string())]);
    safetensors::write(path, &list, &meta)
}

/// Reads `path` and fills the entries `ids` (whose names, after `strip`, must be exactly the
/// file's tensors, apart from `num_batches_tracked`).
fn read(store: &mut ParamStore, ids: &[ParamId], strip: &str, path: &Path) -> Result<()> {
    let p = path.display();
    let file = SafetensorsFile::read(path)?;
    let mut wanted = BTreeMap::new();
    for &id in ids {
        let name = store.name(id);
        wanted.insert(name.strip_prefix(strip).unwrap_or(name).to_string(), id);
    }
    let mut missing = Vec::new();
    let mut values = Vec::with_capacity(ids.len());
    for (name, &id) in &wanted {
        let expected = store.get(id).shape();
        let Some(info) = file.info(name) else {
            missing.push(format!("`{name}` {expected:?}"));
            continue;
        };
        if info.dtype != "F32" {
            return Err(Error::Weights(format!(
                "{p}: tensor `{name}` has dtype {}, expected F32",
                info.dtype
            )));
        }
        if info.shape != expected {
            return Err(Error::Weights(format!(
                "{p}: tensor `{name}` has shape {:?} but the model expects {expected:?}",
                info.shape
            )));
        }
        values.push((id, file.tensor(name)?));
    }
    if !missing.is_empty() {
        return Err(Error::Weights(format!(
            "{p}: missing tensor{} {}",
            if missing.len() > 1 { "s" } else { "" },
            missing.join(", ")
        )));
    }
    let unexpected: Vec<String> = file
        .names()
        .filter(|n| !wanted.contains_key(*n) && !n.ends_with("num_batches_tracked"))
        .map(|n| {
            let shape = file.info(n).map_or_else(Vec::new, |i| i.shape.clone());
            format!("`{n}` {shape:?}")
        })
        .collect();
    if !unexpected.is_empty() {
        return Err(Error::Weights(format!(
            "{p}: unexpected tensor{} {} (not part of this model)",
            if unexpected.len() > 1 { "s" } else { "" },
            unexpected.join(", ")
        )));
    }
    for (id, t) in values {
        *store.get_mut(id) = t;
    }
    Ok(())
}

fn ids_under(store: &ParamStore, prefix: &str) -> Vec<ParamId> {
    store
        .ids()
        .filter(|&id| store.name(id).starts_with(prefix))
        .collect()
}

/// Saves every entry of `store` under its name.
///
/// # Errors
/// [`Error::Io`] if the file cannot be written.
pub fn save(store: &ParamStore, path: impl AsRef<Path>) -> Result<()> {
    let ids: Vec<ParamId> = store.ids().collect();
    write(store, &ids, "", path.as_ref())
}

/// Loads every entry of `store` from `path`.
///
/// # Errors
/// [`Error::Weights`] naming the file and the first missing / unexpected / mis-shaped / non-F32
/// tensor(s); [`Error::Io`] if the file cannot be read. The store is unchanged on error.
pub fn load(store: &mut ParamStore, path: impl AsRef<Path>) -> Result<()> {
    let ids: Vec<ParamId> = store.ids().collect();
    read(store, &ids, "", path.as_ref())
}

/// Saves the entries whose names start with `prefix` (e.g. `"encoder/"`), with the prefix removed.
///
/// # Errors
/// [`Error::Io`]; [`Error::Weights`] if no entry has the prefix.
pub fn save_component(store: &ParamStore, prefix: &str, path: impl AsRef<Path>) -> Result<()> {
    let ids = ids_under(store, prefix);
    if ids.is_empty() {
        return Err(Error::Weights(format!(
            "no tensors under `{prefix}` to save"
        )));
    }
    write(store, &ids, prefix, path.as_ref())
}

/// Loads the entries whose names start with `prefix` from a file that names them without it.
///
/// # Errors
/// As [`load`].
pub fn load_component(store: &mut ParamStore, prefix: &str, path: impl AsRef<Path>) -> Result<()> {
    let ids = ids_under(store, prefix);
    if ids.is_empty() {
        return Err(Error::Weights(format!(
            "no tensors under `{prefix}` to load"
        )));
    }
    read(store, &ids, prefix, path.as_ref())
}
