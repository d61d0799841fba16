//! `tcdepth import`: the official TC-Depth / Monodepth2 `.pth` checkpoints as a tcdepth run folder.
//!
//! Reads the reference files with [`crate::data::pth`], keeps exactly what `tools/convert_pth.py`
//! keeps (spec Appendix A; see [`dropped`]), checks every tensor against the networks tcdepth
//! builds for the chosen options (missing / unexpected / mis-shaped → an error naming the tensor
//! and the file) and writes what `tcdepth train --out` writes: `checkpoint.safetensors`,
//! `options.json` and `weights_0/<component>.safetensors` (the converter's file names and tensor
//! names), so `predict`, `eval`, `tcm --checkpoint`, `train --init-pose <out>/weights_0` and
//! `train --teacher <out>` (a Monodepth2 import) read it directly.
//!
//! | source | file | component |
//! |---|---|---|
//! | TC-Depth folder | `encoder.pth` (DRN, `height`, `width`), `depth.pth`, `ref_depth.pth`, `spa_temp.pth`, `pose_encoder.pth`, `pose.pth` | `encoder`, `depth`, `ref_depth`, `spa_temp`, `pose_encoder`, `pose` |
//! | `--teacher` (Monodepth2) folder | `encoder.pth`, `depth.pth` | `teacher_encoder`, `teacher_depth` |
//! | Monodepth2 folder | `encoder.pth` (ResNet18, `height`, `width`), `depth.pth`, `pose_encoder.pth`, `pose.pth` | `teacher_encoder`, `teacher_depth`, `pose_encoder`, `pose` |
//!
//! Options of an imported checkpoint: the model kind of the folder, `height` / `width` from its
//! `encoder.pth`, the width multiplier from the encoder's widest layer (512 channels = 1.0, the
//! published networks), DRN-C-26 (DRN-D-54 when the encoder has bottleneck blocks), and otherwise
//! [`TrainOptions::default`]: the reference's training defaults, spatial-temporal attention, depth
//! range 0.1–100. With a teacher, `teacher` is the output folder itself (its `weights_0/` holds it).

use std::path::{Path, PathBuf};

use crate::data::pth::{PthTensor, read_pth};
use crate::error::{Error, Result};
use crate::infer::Networks;
use crate::model::DrnArch;
use crate::nn::ParamStore;
use crate::nn::optim::AdamState;
use crate::tensor::Tensor;

use super::checkpoint::{self, Progress};
use super::options::{ModelKind, TrainOptions};
use super::trainer::save_epoch_weights;

/// What to import.
#[derive(Clone, Debug)]
pub enum Source {
    /// A folder of the six TC-Depth files.
    TcDepth(PathBuf),
    /// A folder of Monodepth2's `encoder.pth`, `depth.pth`, `pose_encoder.pth`, `pose.pth`.
    Monodepth2(PathBuf),
}

/// What was imported.
#[derive(Clone, Debug)]
pub struct ImportSummary {
    /// The options recorded in the checkpoint.
    pub options: TrainOptions,
    /// Every file read, with the number of tensors kept from it.
    pub files: Vec<(PathBuf, usize)>,
    /// The checkpoint written.
    pub checkpoint: PathBuf,
}

/// Whether `tools/convert_pth.py` drops the entry `name` (spec Appendix A): PyTorch's
/// `num_batches_tracked`, the classification heads `encoder.fc.*`, the DRN aliases `conv.{0,1}.*`
/// and `degrid.{0,1,2}.*` (duplicates of `encoder.conv1` / `bn1` / `layer5..7`) and `f_query.*`
/// (the same module as `f_key`). Non-tensor entries are dropped too.
pub fn dropped(name: &str) -> bool {
    name.ends_with("num_batches_tracked")
        || name.starts_with("encoder.fc.")
        || ["conv.0.", "conv.1.", "degrid.0.", "degrid.1.", "degrid.2."]
            .iter()
            .any(|p| name.starts_with(p))
        || name.contains(".f_query.")
}

/// The tensors of one `.pth` file that tcdepth keeps, in file order.
struct Kept {
    path: PathBuf,
    component: &'static str,
    tensors: Vec<(String, PthTensor)>,
    size: Option<(i64, i64)>,
}

fn read_kept(dir: &Path, stem: &str, component: &'static str) -> Result<Kept> {
    let path = dir.join(format!("{stem}.pth"));
    if !path.is_file() {
        return Err(Error::Data(format!(
            "{}: no such file (a {component} checkpoint file is expected here)",
            path.display()
        )));
    }
    let sd = read_pth(&path)?;
    let size = sd.int("height").zip(sd.int("width"));
    let tensors = sd
        .tensors()
        .filter(|(n, _)| !dropped(n))
        .map(|(n, t)| (n.to_string(), t.clone()))
        .collect();
    Ok(Kept {
        path,
        component,
        tensors,
        size,
    })
}

/// The widest layer of the encoder, as a width multiplier of the published 512 channels.
fn width_multiplier(enc: &Kept, widest: &str) -> Result<f64> {
    let c = enc
        .tensors
        .iter()
        .filter(|(n, t)| n.starts_with(widest) && t.shape.len() == 4)
        .map(|(_, t)| t.shape[0])
        .max()
        .ok_or_else(|| {
            Error::Weights(format!(
                "{}: no `{widest}*` convolution weight, so this is not the expected encoder",
                enc.path.display()
            ))
        })?;
    Ok(c as f64 / 512.0)
}

/// Imports `source` (and a Monodepth2 `teacher` folder for TC-Depth) into the run folder `out`.
///
/// # Errors
/// [`Error::Data`] naming a missing file; [`Error::Weights`] naming the file and the tensor that is
/// missing, unexpected or mis-shaped, or the file's format problem; [`Error::Config`] when the
/// input size in `encoder.pth` is missing or invalid; [`Error::Io`] when writing fails.
pub fn import(source: &Source, teacher: Option<&Path>, out: &Path) -> Result<ImportSummary> {
    let (model, files) = match source {
        Source::TcDepth(dir) => {
            let mut f = vec![
                read_kept(dir, "encoder", "encoder")?,
                read_kept(dir, "depth", "depth")?,
                read_kept(dir, "ref_depth", "ref_depth")?,
                read_kept(dir, "spa_temp", "spa_temp")?,
                read_kept(dir, "pose_encoder", "pose_encoder")?,
                read_kept(dir, "pose", "pose")?,
            ];
            if let Some(t) = teacher {
                f.push(read_kept(t, "encoder", "teacher_encoder")?);
                f.push(read_kept(t, "depth", "teacher_depth")?);
            }
            (ModelKind::TcDepth, f)
        }
        Source::Monodepth2(dir) => {
            if teacher.is_some() {
                return Err(Error::Config(
                    "--teacher goes with --tc-depth: a Monodepth2 import is itself a teacher"
                        .into(),
                ));
            }
            let f = vec![
                read_kept(dir, "encoder", "teacher_encoder")?,
                read_kept(dir, "depth", "teacher_depth")?,
                read_kept(dir, "pose_encoder", "pose_encoder")?,
                read_kept(dir, "pose", "pose")?,
            ];
            (ModelKind::Monodepth2, f)
        }
    };
    let enc = &files[0];
    let (h, w) = enc.size.ok_or_else(|| {
        Error::Config(format!(
            "{}: no integer `height` and `width` entries, so the input size is unknown (the \
             official encoder.pth has them)",
            enc.path.display()
        ))
    })?;
    let side = |v: i64, what: &str| {
        usize::try_from(v).map_err(|_| {
            Error::Config(format!(
                "{}: `{what}` is {v}, not a size",
                enc.path.display()
            ))
        })
    };
    let (widest, encoder) = match model {
        ModelKind::TcDepth => {
            let d54 = enc.tensors.iter().any(|(n, _)| n.contains(".conv3."));
            (
                "encoder.layer8.",
                if d54 { DrnArch::D54 } else { DrnArch::C26 },
            )
        }
        ModelKind::Monodepth2 => ("encoder.layer4.", DrnArch::C26),
    };
    let width_multiplier = width_multiplier(enc, widest)?;
    let options = TrainOptions {
        model,
        out: out.to_path_buf(),
        height: side(h, "height")?,
        width: side(w, "width")?,
        width_multiplier,
        encoder,
        teacher: teacher.map(|_| out.to_path_buf()),
        ..TrainOptions::default()
    };
    options.validate().map_err(|e| {
        Error::Config(format!(
            "{}: the checkpoint's options are not usable: {e}",
            enc.path.display()
        ))
    })?;
    let mut nets = Networks::build(&options.network_spec());
    let mut summary = Vec::new();
    for f in &files {
        fill_component(nets.store_mut(), f, width_multiplier)?;
        summary.push((f.path.clone(), f.tensors.len()));
    }
    for c in nets.components() {
        if !files.iter().any(|f| f.component == c) {
            return Err(Error::Weights(format!(
                "no file provides the component `{c}` of a {model:?} model"
            )));
        }
    }
    std::fs::create_dir_all(out).map_err(|e| Error::io(out, e))?;
    let ckpt = out.join(checkpoint::CHECKPOINT_FILE);
    checkpoint::save(
        &ckpt,
        nets.store(),
        &AdamState {
            step: 0,
            moments: Vec::new(),
        },
        &Progress {
            step: 0,
            epoch: 0,
            batch_in_epoch: 0,
        },
        &options,
    )?;
    checkpoint::write_atomic(
        &out.join(checkpoint::OPTIONS_FILE),
        serde_json::to_string_pretty(&options)
            .map_err(|e| Error::Config(e.to_string()))?
            .as_bytes(),
    )?;
    save_epoch_weights(&nets, out, 0)?;
    Ok(ImportSummary {
        options,
        files: summary,
        checkpoint: ckpt,
    })
}

/// Checks the kept tensors of `f` against the store entries of its component, then sets them.
fn fill_component(store: &mut ParamStore, f: &Kept, width: f64) -> Result<()> {
    let p = f.path.display();
    let prefix = format!("{}/", f.component);
    let ids: Vec<_> = store
        .ids()
        .filter(|&id| store.name(id).starts_with(&prefix))
        .collect();
    let hint = if width == 1.0 {
        String::new()
    } else {
        format!(" (width multiplier {width} inferred from the encoder)")
    };
    let mut values = Vec::with_capacity(ids.len());
    let mut missing = Vec::new();
    for &id in &ids {
        let name = &store.name(id)[prefix.len()..];
        let expected = store.get(id).shape();
        match f.tensors.iter().find(|(n, _)| n == name) {
            None => missing.push(format!("`{name}` {expected:?}")),
            Some((_, t)) if t.shape != expected => {
                return Err(Error::Weights(format!(
                    "{p}: tensor `{name}` has shape {:?} but the model expects {expected:?}{hint}",
                    t.shape
                )));
            }
            Some((_, t)) => values.push((id, Tensor::from_vec(expected, t.data.clone()))),
        }
    }
    if !missing.is_empty() {
        return Err(Error::Weights(format!(
            "{p}: missing tensor{} {}",
            if missing.len() > 1 { "s" } else { "" },
            missing.join(", ")
        )));
    }
    let unexpected: Vec<String> = f
        .tensors
        .iter()
        .filter(|(n, _)| store.find(&format!("{prefix}{n}")).is_none())
        .map(|(n, t)| format!("`{n}` {:?}", t.shape))
        .collect();
    if !unexpected.is_empty() {
        return Err(Error::Weights(format!(
            "{p}: unexpected tensor{} {} (not part of the {} network tcdepth builds{hint})",
            if unexpected.len() > 1 { "s" } else { "" },
            unexpected.join(", "),
            f.component
        )));
    }
    for (id, t) in values {
        *store.get_mut(id) = t;
    }
    Ok(())
}
