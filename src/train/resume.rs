//! Which options may change when a run is resumed, and which a checkpoint and the `options.json`
//! beside it must agree on: one table, [`RESUME_FIELDS`], with a row for every [`TrainOptions`]
//! field. Three checks read it:
//!
//! | check | caller | rows |
//! |---|---|---|
//! | [`check_refused`] | the trainer, on every resume (`--force-resume` included) | [`OnResume::Refused`] |
//! | [`check_resume`] | `tcdepth train --resume` without `--force-resume` (one process or MPI) | [`OnResume::Refused`], then [`OnResume::Forced`] |
//! | [`check_options_file`] | `open_networks` | [`OptionsFile::MustAgree`] |
//!
//! A test fails when a field of [`TrainOptions`] has no row, so a new option cannot skip the
//! decision.

use std::path::Path;

use crate::error::{Error, Result};

use super::checkpoint;
use super::options::TrainOptions;

/// What a resumed run may do with an option that differs from the checkpoint's.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum OnResume {
    /// May differ: it does not change what the next step computes (how long to train, where and
    /// how often to write, logging), is read only when a run starts, or is recorded by the
    /// trainer itself.
    Allowed,
    /// May differ with `--force-resume` only: the run goes on, but no longer bit-exactly.
    Forced,
    /// Never: the networks, the objective or the global batch would not be the checkpoint's.
    Refused,
}

/// Whether a checkpoint and the `options.json` beside it must agree on an option.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum OptionsFile {
    /// `open_networks` builds the networks or converts their output with it: a
    /// disagreement means the folder mixes two runs.
    MustAgree,
    /// Loading does not read it.
    MayDiffer,
}

/// One option of [`TrainOptions`] and how a resume treats it.
pub struct ResumeField {
    /// The field's name (its key in `options.json`).
    pub key: &'static str,
    /// How the user sets it, as messages name it: the `train` flag, or where it comes from.
    pub option: &'static str,
    /// Whether it may change on `--resume`.
    pub on_resume: OnResume,
    /// Whether the checkpoint and its `options.json` must agree on it.
    pub options_file: OptionsFile,
    /// The value as messages show it (and as the checks compare it).
    pub value: fn(&TrainOptions) -> String,
}

const fn row(
    key: &'static str,
    option: &'static str,
    on_resume: OnResume,
    options_file: OptionsFile,
    value: fn(&TrainOptions) -> String,
) -> ResumeField {
    ResumeField {
        key,
        option,
        on_resume,
        options_file,
        value,
    }
}

use OnResume::{Allowed, Forced, Refused};
use OptionsFile::{MayDiffer, MustAgree};

/// Every field of [`TrainOptions`], in its declaration order.
pub const RESUME_FIELDS: &[ResumeField] = &[
    row("model", "--model", Refused, MustAgree, |o| {
        format!("{:?}", o.model)
    }),
    row("data", "--data", Forced, MayDiffer, |o| {
        o.data.display().to_string()
    }),
    // Compared as resolved: the default is below --data.
    row("split_dir", "--split-dir", Forced, MayDiffer, |o| {
        o.split_dir().display().to_string()
    }),
    row("out", "--out", Allowed, MayDiffer, |o| {
        o.out.display().to_string()
    }),
    row("height", "--height", Forced, MustAgree, |o| {
        o.height.to_string()
    }),
    row("width", "--width", Forced, MustAgree, |o| {
        o.width.to_string()
    }),
    row("batch_size", "--batch-size", Forced, MayDiffer, |o| {
        o.batch_size.to_string()
    }),
    row("epochs", "--epochs", Allowed, MayDiffer, |o| {
        o.epochs.to_string()
    }),
    row("max_steps", "--max-steps", Allowed, MayDiffer, |o| {
        format!("{:?}", o.max_steps)
    }),
    row("learning_rate", "--learning-rate", Forced, MayDiffer, |o| {
        o.learning_rate.to_string()
    }),
    row("lr_milestones", "--lr-milestones", Forced, MayDiffer, |o| {
        format!("{:?}", o.lr_milestones)
    }),
    row("lr_gamma", "lr_gamma (options)", Forced, MayDiffer, |o| {
        o.lr_gamma.to_string()
    }),
    row(
        "width_multiplier",
        "--width-multiplier",
        Refused,
        MustAgree,
        |o| o.width_multiplier.to_string(),
    ),
    row("seed", "--seed", Forced, MayDiffer, |o| o.seed.to_string()),
    row("min_depth", "--min-depth", Forced, MustAgree, |o| {
        o.min_depth.to_string()
    }),
    row("max_depth", "--max-depth", Forced, MustAgree, |o| {
        o.max_depth.to_string()
    }),
    row(
        "disparity_smoothness",
        "disparity_smoothness (options)",
        Forced,
        MayDiffer,
        |o| o.disparity_smoothness.to_string(),
    ),
    row(
        "geo_weight",
        "geo_weight (options)",
        Forced,
        MayDiffer,
        |o| o.geo_weight.to_string(),
    ),
    row(
        "motion_masking_begin",
        "motion_masking_begin (options)",
        Forced,
        MayDiffer,
        |o| o.motion_masking_begin.to_string(),
    ),
    row(
        "motion_masking_end",
        "motion_masking_end (options)",
        Forced,
        MayDiffer,
        |o| o.motion_masking_end.to_string(),
    ),
    // A teacher adds networks; the bit-exactness check names its folder.
    row("teacher", "--teacher", Forced, MustAgree, |o| {
        format!("{:?}", o.teacher)
    }),
    // Read when a run starts only.
    row("init_pose", "--init-pose", Allowed, MayDiffer, |o| {
        format!("{:?}", o.init_pose)
    }),
    row(
        "pose_init_scale",
        "--pose-init-scale",
        Allowed,
        MayDiffer,
        |o| o.pose_init_scale.to_string(),
    ),
    row("augment", "--no-augment", Forced, MayDiffer, |o| {
        (!o.augment).to_string()
    }),
    row("prefetch", "prefetch (options)", Allowed, MayDiffer, |o| {
        o.prefetch.to_string()
    }),
    row(
        "checkpoint_every",
        "--checkpoint-every",
        Allowed,
        MayDiffer,
        |o| o.checkpoint_every.to_string(),
    ),
    row("validate", "--no-validate", Allowed, MayDiffer, |o| {
        (!o.validate).to_string()
    }),
    row("progress", "progress (options)", Allowed, MayDiffer, |o| {
        o.progress.to_string()
    }),
    row(
        "pose_rotation",
        "--pose-rotation",
        Refused,
        MustAgree,
        |o| format!("{:?}", o.pose_rotation),
    ),
    row("attention", "--attention", Refused, MustAgree, |o| {
        format!("{:?}", o.attention)
    }),
    row("encoder", "--encoder", Refused, MustAgree, |o| {
        format!("{:?}", o.encoder)
    }),
    row(
        "geometric_loss",
        "--geometric-loss",
        Refused,
        MayDiffer,
        |o| format!("{:?}", o.geometric_loss),
    ),
    row(
        "geometric_mask",
        "--geometric-mask",
        Refused,
        MayDiffer,
        |o| format!("{:?}", o.geometric_mask),
    ),
    // Without the motion loss the teacher is neither built nor loaded.
    row("motion_loss", "--motion-loss", Refused, MustAgree, |o| {
        format!("{:?}", o.motion_loss)
    }),
    row("dataset", "--dataset", Forced, MayDiffer, |o| {
        o.dataset.name().to_string()
    }),
    row("pose_source", "--pose-source", Refused, MayDiffer, |o| {
        o.pose_source.name().to_string()
    }),
    // Another number of ranks is another global batch (and data order per step).
    row("ranks", "ranks (mpirun -np)", Refused, MayDiffer, |o| {
        o.ranks.to_string()
    }),
    row("sync_bn", "--sync-bn", Refused, MayDiffer, |o| {
        o.sync_bn.to_string()
    }),
    row(
        "param_check_every",
        "--param-check-every",
        Allowed,
        MayDiffer,
        |o| o.param_check_every.to_string(),
    ),
    // Recorded by the trainer from the data set, never given.
    row(
        "intrinsics",
        "intrinsics (recorded)",
        Allowed,
        MayDiffer,
        |o| format!("{:?}", o.intrinsics),
    ),
    row("save_every", "--save-every", Allowed, MayDiffer, |o| {
        o.save_every.to_string()
    }),
    row("keep_epochs", "--keep-epochs", Allowed, MayDiffer, |o| {
        o.keep_epochs.to_string()
    }),
];

/// The rows `pick` selects whose values differ between `was` and `now`, as (row, was, now).
fn differences(
    was: &TrainOptions,
    now: &TrainOptions,
    pick: impl Fn(&ResumeField) -> bool,
) -> Vec<(&'static ResumeField, String, String)> {
    RESUME_FIELDS
        .iter()
        .filter(|f| pick(f))
        .map(|f| (f, (f.value)(was), (f.value)(now)))
        .filter(|(_, a, b)| a != b)
        .collect()
}

/// Fails if a [`OnResume::Refused`] option of `opts` differs from `was`, the options recorded in
/// `checkpoint`, naming the first one.
///
/// # Errors
/// [`Error::Config`] naming the checkpoint, the option and both values.
pub fn check_refused(was: &TrainOptions, opts: &TrainOptions, checkpoint: &Path) -> Result<()> {
    match differences(was, opts, |f| f.on_resume == Refused).first() {
        Some((f, a, b)) => Err(Error::Config(format!(
            "{}: checkpoint was trained with {} {a}, the resumed run asks for {b}; resume with \
             the same switches (or train into another --out)",
            checkpoint.display(),
            f.option
        ))),
        None => Ok(()),
    }
}

/// Fails unless resuming `checkpoint` with `opts` continues the run bit-exactly: first as
/// [`check_refused`], then naming every [`OnResume::Forced`] option that differs.
///
/// # Errors
/// [`Error::Io`] / [`Error::Weights`] when the checkpoint's options cannot be read;
/// [`Error::Config`] listing the differences and how to override.
pub fn check_resume(checkpoint: &Path, opts: &TrainOptions) -> Result<()> {
    let saved = checkpoint::read_options(checkpoint)?;
    check_refused(&saved, opts, checkpoint)?;
    let diff = differences(&saved, opts, |f| f.on_resume == Forced);
    if diff.is_empty() {
        return Ok(());
    }
    let list: Vec<String> = diff
        .iter()
        .map(|(f, a, b)| format!("{} {b} (checkpoint: {a})", f.option))
        .collect();
    Err(Error::Config(format!(
        "--resume {}: {} option(s) differ from the run being resumed, which breaks bit-exact \
         continuation: {}; pass the same values, or --force-resume to continue anyway",
        checkpoint.display(),
        diff.len(),
        list.join(", ")
    )))
}

/// Fails if `side`, the options of the `options.json` at `json`, disagree with `recorded`, those
/// of the checkpoint `file`, on an [`OptionsFile::MustAgree`] field, naming the first one.
///
/// # Errors
/// [`Error::Config`] naming both files, the field and both values.
pub fn check_options_file(
    recorded: &TrainOptions,
    side: &TrainOptions,
    json: &Path,
    file: &Path,
) -> Result<()> {
    match differences(recorded, side, |f| f.options_file == MustAgree).first() {
        Some((f, a, b)) => Err(Error::Config(format!(
            "{} says {k} = {b} but the checkpoint {} was saved with {k} = {a}; the folder mixes \
             two runs (remove the stale file or retrain)",
            json.display(),
            file.display(),
            k = f.key
        ))),
        None => Ok(()),
    }
}

#[cfg(test)]
mod tests {
    use std::collections::BTreeSet;
    use std::path::PathBuf;

    use super::*;
    use crate::model::Attention;

    /// Every field of the options has exactly one row, and each row names a field.
    #[test]
    fn every_option_has_one_row() {
        let json = serde_json::to_value(TrainOptions::default()).unwrap();
        let fields: BTreeSet<&str> = json
            .as_object()
            .unwrap()
            .keys()
            .map(String::as_str)
            .collect();
        let rows: Vec<&str> = RESUME_FIELDS.iter().map(|f| f.key).collect();
        let unique: BTreeSet<&str> = rows.iter().copied().collect();
        assert_eq!(unique.len(), rows.len(), "a field has two rows: {rows:?}");
        assert_eq!(unique, fields, "rows and TrainOptions fields differ");
    }

    /// Each row's value reads its own field: changing that field alone changes that row alone.
    #[test]
    fn each_row_reads_its_field() {
        let base = TrainOptions::default();
        let mut json = serde_json::to_value(&base).unwrap();
        let changed = |v: &serde_json::Value| -> serde_json::Value {
            use serde_json::Value as V;
            match v {
                V::Bool(b) => V::Bool(!b),
                V::Number(n) if n.is_u64() => (n.as_u64().unwrap() + 1).into(),
                V::Number(n) => (n.as_f64().unwrap() * 0.5 + 0.25).into(),
                V::String(s) => V::String(
                    match s.as_str() {
                        "tcdepth" => "monodepth2",
                        "spatial-temporal" => "spatial",
                        "drn-c-26" => "drn-d-54",
                        "reference" => "smooth",
                        "on" => "off",
                        "cycle" => "min",
                        "kitti-raw" => "folder",
                        "network" => "ground-truth",
                        other => return V::String(format!("{other}/x")),
                    }
                    .to_string(),
                ),
                V::Null => serde_json::json!("some/dir"),
                V::Array(a) => {
                    let mut a = a.clone();
                    a.push(99.into());
                    V::Array(a)
                }
                V::Object(_) => v.clone(),
            }
        };
        let keys: Vec<String> = json.as_object().unwrap().keys().cloned().collect();
        for k in keys {
            if k == "intrinsics" {
                continue; // null or a camera: covered by its own value below
            }
            let old = json[&k].clone();
            // An absent value is a path or a count.
            let other = [changed(&old), serde_json::json!(5)]
                .into_iter()
                .find_map(|v| {
                    json[&k] = v;
                    serde_json::from_value::<TrainOptions>(json.clone()).ok()
                })
                .unwrap_or_else(|| panic!("{k}: no changed value parses"));
            json[&k] = old;
            let diff = differences(&base, &other, |_| true);
            let names: Vec<&str> = diff.iter().map(|(f, _, _)| f.key).collect();
            // The default split folder is below the data.
            let want = if k == "data" {
                vec!["data", "split_dir"]
            } else {
                vec![k.as_str()]
            };
            assert_eq!(names, want, "changing {k} alone");
        }
    }

    #[test]
    fn messages_name_the_option_and_both_values() {
        let was = TrainOptions::default();
        let ckpt = PathBuf::from("run/checkpoint.safetensors");
        let now = TrainOptions {
            attention: Attention::Spatial,
            seed: 5,
            ..was.clone()
        };
        let e = check_refused(&was, &now, &ckpt).unwrap_err().to_string();
        assert!(
            e.contains("run/checkpoint.safetensors")
                && e.contains("--attention SpatialTemporal")
                && e.contains("asks for Spatial"),
            "{e}"
        );
        let only_seed = TrainOptions {
            seed: 5,
            ..was.clone()
        };
        assert!(check_refused(&was, &only_seed, &ckpt).is_ok());
        let e = check_options_file(&was, &now, Path::new("run/options.json"), &ckpt)
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("options.json says attention = Spatial")
                && e.contains("saved with attention = SpatialTemporal"),
            "{e}"
        );
        assert!(check_options_file(&was, &only_seed, Path::new("o.json"), &ckpt).is_ok());
    }
}
