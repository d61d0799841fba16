//! The training loop: data → networks → objective → backward → Adam, with checkpoints, resume,
//! logging, validation and a guard against non-finite values.

use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::Instant;

use crate::autograd::{Tape, Var};
use crate::camera::{Intrinsics, matrix_to_tensor};
use crate::data::pipeline::{Batch, DataShard, EpochLoader, LoaderOptions, batches_per_epoch};
use crate::data::poses::rigid_inverse;
use crate::data::{Dataset, DatasetKind, Subset, open_dataset};
use crate::error::{Error, Result};
use crate::geometry::{PoseRotation, transformation_from_parameters};
use crate::infer::{Networks, predict_dataset, view};
use crate::loss::{
    BatchShard, BatchStatistics, LossInputs, LossOptions, Monodepth2Inputs, Monodepth2Options,
    SourcePose, TieNoise, full_loss_sharded, monodepth2_loss,
};
use crate::metrics::{EigenOptions, EigenReport, evaluate_eigen};
use crate::model::PoseNet;
use crate::nn::layers::Ctx;
use crate::nn::optim::{Adam, AdamConfig};
use crate::nn::{BnMode, ParamStore, weights};
use crate::tensor::{Rng, Tensor};

use super::checkpoint::{self, Progress};
use super::dist::{GradientSync, SingleProcess};
use super::log::{LossLog, plot_losses};
use super::options::{PoseSource, TrainOptions};

/// T_{0→f} and T_{f→0} for f = −1 (index 0) and f = +1 (index 1) from the pose network (§2.10),
/// rotations formed as `rotation` says.
fn poses<'t>(
    net: &PoseNet,
    tape: &'t Tape,
    c: &Ctx<'t, '_>,
    aug: &Tensor,
    rotation: PoseRotation,
) -> [SourcePose<'t>; 2] {
    let frames: Vec<Tensor> = (0..3).map(|v| view(aug, v)).collect();
    let pairs = [
        (&frames[1], &frames[0], true),
        (&frames[0], &frames[2], false),
    ];
    pairs.map(|(a, b, inverted)| {
        let pair = tape.constant(Tensor::concat(&[a, b], 1));
        let out = net.forward(c, pair);
        let bsz = a.shape()[0];
        let aa = out.axisangle.slice(1, 0, 1).reshape(&[bsz, 1, 3]);
        let tr = out.translation.slice(1, 0, 1).reshape(&[bsz, 1, 3]);
        SourcePose {
            target_to_source: transformation_from_parameters(aa, tr, inverted, rotation),
            source_to_target: transformation_from_parameters(aa, tr, !inverted, rotation),
        }
    })
}

/// T_{0→f} and T_{f→0} for f = −1 (index 0) and f = +1 (index 1) from the data set's camera
/// poses ([`Sample::relative_poses`](crate::data::Sample::relative_poses): mirrored for flipped
/// samples), as tape constants.
///
/// # Errors
/// [`Error::Data`] naming a sample without poses.
fn ground_truth_poses<'t>(tape: &'t Tape, batch: &Batch) -> Result<[SourcePose<'t>; 2]> {
    let b = batch.samples.len();
    let mut to_source = [Vec::with_capacity(16 * b), Vec::with_capacity(16 * b)];
    let mut to_target = [Vec::with_capacity(16 * b), Vec::with_capacity(16 * b)];
    for smp in &batch.samples {
        let rel = smp.relative_poses().ok_or_else(|| {
            Error::Data(format!(
                "--pose-source ground-truth: sample {} of the data set has no camera poses",
                smp.index
            ))
        })?;
        for f in 0..2 {
            to_source[f].extend_from_slice(matrix_to_tensor(&rel[f], 1).data());
            to_target[f].extend_from_slice(matrix_to_tensor(&rigid_inverse(&rel[f]), 1).data());
        }
    }
    let [a0, a1] = to_source;
    let [b0, b1] = to_target;
    let var = |d: Vec<f32>| tape.constant(Tensor::from_vec(&[b, 4, 4], d));
    Ok([
        SourcePose {
            target_to_source: var(a0),
            source_to_target: var(b0),
        },
        SourcePose {
            target_to_source: var(a1),
            source_to_target: var(b1),
        },
    ])
}

/// One optimiser step's scalar terms (name, value), `loss` last.
pub type Terms = Vec<(String, f32)>;

/// Runs the networks and the objective on one batch and returns the loss and its terms. The
/// caller differentiates `loss`. Between the networks and the objective the networks' values
/// that backward does not read are released ([`Tape::release_unneeded`]), values recorded on
/// `tape` before the call included: the peak memory of a step.
///
/// `shard` is this rank's part of a data-parallel global batch (the objective's batch-wide
/// quantities reduced over its ranks, [`crate::loss::shard`]); `None` is one process with the
/// whole batch. `None` is kept apart from a shard of one rank because their bytes differ: the
/// one-process masked mean adds its ε to the mask count in f32, a shard in f64 after the sum over
/// ranks, so a single process keeps exactly the arithmetic of
/// [`full_loss`](crate::loss::full_loss) and of the parity vectors.
///
/// # Errors
/// [`Error::Numeric`] naming the first non-finite term; [`Error::Config`] for bad input sizes.
#[allow(clippy::too_many_arguments)]
pub fn forward_loss<'t>(
    nets: &Networks,
    tape: &'t Tape,
    ctx: &Ctx<'t, '_>,
    teacher_ctx: Option<&Ctx<'t, '_>>,
    batch: &Batch,
    opts: &TrainOptions,
    motion: bool,
    rng: &mut Rng,
    shard: Option<&BatchShard>,
) -> Result<(Var<'t>, Terms)> {
    let color0: Vec<Tensor> = (0..3).map(|v| view(&batch.color[0], v)).collect();
    let pyramid: Vec<Tensor> = (0..4).map(|s| view(&batch.color[s], 0)).collect();
    let pose = match opts.pose_source {
        PoseSource::Network => poses(
            nets.pose(),
            tape,
            ctx,
            &batch.color_aug[0],
            opts.pose_rotation,
        ),
        PoseSource::GroundTruth => ground_truth_poses(tape, batch)?,
    };
    let pose_vars: Vec<Var<'t>> = pose
        .iter()
        .flat_map(|p| [p.target_to_source, p.source_to_target])
        .collect();
    tape.release_unneeded(&pose_vars);
    match nets {
        Networks::TcDepth {
            depth: tc, teacher, ..
        } => {
            let out = tc.forward(ctx, tape.constant(batch.color_aug[0].clone()))?;
            // Of the networks' values the losses read only the disparities and poses; the rest
            // stays only where backward reads it (BENCHMARKS.md, "Memory").
            let mut keep: Vec<Var<'t>> = out.depth.disp.iter().flatten().copied().collect();
            keep.extend(out.ref_disp);
            keep.extend_from_slice(&pose_vars);
            tape.release_unneeded(&keep);
            let teacher_disp = match (motion, teacher.as_ref(), teacher_ctx) {
                (true, Some(t), Some(tc_ctx)) => {
                    let img = tape.constant(view(&batch.color_aug[0], 0));
                    let d = t.forward(tc_ctx, img)?[0].to_tensor();
                    tape.release_unneeded(&keep);
                    Some(d)
                }
                _ => None,
            };
            let b = color0[0].shape()[0];
            let ref_disp = out.ref_disp.map(|r| {
                let rs = r.shape();
                let ref5 = r.reshape(&[b, 3, 1, rs[2], rs[3]]);
                [0, 1, 2].map(|v| ref5.slice(1, v, v + 1).reshape(&[b, 1, rs[2], rs[3]]))
            });
            let inputs = LossInputs {
                color: [&color0[0], &color0[1], &color0[2]],
                target_pyramid: [&pyramid[0], &pyramid[1], &pyramid[2], &pyramid[3]],
                k: &batch.k[0],
                inv_k: &batch.inv_k[0],
                disp: out.depth.disp,
                teacher_disp: teacher_disp.as_ref(),
                ref_disp,
                poses: pose,
            };
            let lopts = LossOptions {
                min_depth: opts.min_depth,
                max_depth: opts.max_depth,
                smoothness_weight: opts.disparity_smoothness,
                geo_weight: opts.geo_weight,
                motion_masking: teacher_disp.is_some(),
                geometric_loss: opts.geometric_loss,
                geometric_mask: opts.geometric_mask,
                // Not training options: the reference's cycle ratio and its source-depth
                // interpolation flag.
                ..LossOptions::default()
            };
            let lo = full_loss_sharded(&inputs, &lopts, tie_noise(rng, shard), shard);
            lo.check_finite()?;
            Ok((lo.total, lo.terms()))
        }
        Networks::Monodepth2 { depth: net, .. } => {
            let disp = net.forward(ctx, tape.constant(view(&batch.color_aug[0], 0)))?;
            let mut keep = disp.to_vec();
            keep.extend_from_slice(&pose_vars);
            tape.release_unneeded(&keep);
            let inputs = Monodepth2Inputs {
                color: [&color0[0], &color0[1], &color0[2]],
                target_pyramid: [&pyramid[0], &pyramid[1], &pyramid[2], &pyramid[3]],
                k: &batch.k[0],
                inv_k: &batch.inv_k[0],
                disp,
                poses: pose,
            };
            let lopts = Monodepth2Options {
                min_depth: opts.min_depth,
                max_depth: opts.max_depth,
                smoothness_weight: opts.disparity_smoothness,
            };
            let lo = monodepth2_loss(&inputs, &lopts, tie_noise(rng, shard));
            lo.check_finite()?;
            Ok((lo.total, lo.terms()))
        }
    }
}

/// The auto-mask tie noise of a step: the whole batch's, or this rank's slice of the global
/// batch's.
fn tie_noise<'a>(rng: &'a mut Rng, shard: Option<&BatchShard>) -> TieNoise<'a> {
    match shard {
        Some(sh) => TieNoise::SeededShard {
            rng,
            rank: sh.ranks.rank(),
            ranks: sh.ranks.size(),
        },
        None => TieNoise::Seeded(rng),
    }
}

/// What a finished (or stopped) run reports.
#[derive(Debug)]
pub struct TrainSummary {
    /// Steps done in total.
    pub steps: u64,
    /// The last full checkpoint.
    pub checkpoint: PathBuf,
    /// Validation reports, one per finished epoch (when ground truth exists).
    pub validation: Vec<(usize, EigenReport)>,
    /// First and last logged total loss.
    pub first_loss: Option<f32>,
    /// Last logged total loss.
    pub last_loss: Option<f32>,
    /// What the data-parallel communication cost (`None` with one process).
    pub communication: Option<String>,
    /// The rank that ran this (0 with one process); only rank 0 wrote files.
    pub rank: usize,
}

/// Path of the full checkpoint of a run.
pub fn checkpoint_path(out: &Path) -> PathBuf {
    out.join("checkpoint.safetensors")
}

/// Loads teacher weights for epoch `epoch` from a baseline run folder: the newest saved epoch at
/// or below `epoch`, else (a baseline that kept only its last epochs, `--keep-epochs`) its
/// earliest saved epoch.
fn load_teacher(store: &mut ParamStore, dir: &Path, epoch: usize) -> Result<()> {
    let has = |e: usize| {
        dir.join(format!("weights_{e}"))
            .join("teacher_encoder.safetensors")
            .exists()
    };
    let saved: Vec<usize> = std::fs::read_dir(dir)
        .map(|rd| {
            rd.filter_map(|e| e.ok())
                .filter_map(|e| {
                    e.file_name()
                        .to_str()?
                        .strip_prefix("weights_")?
                        .parse()
                        .ok()
                })
                .filter(|&e| has(e))
                .collect()
        })
        .unwrap_or_default();
    let pick = saved
        .iter()
        .copied()
        .filter(|&e| e <= epoch)
        .max()
        .or_else(|| saved.iter().copied().min());
    if let Some(e) = pick {
        if saved.len() == 1 {
            // One snapshot is a fixed teacher (`tcdepth reproduce` gives TC-Depth the finished
            // baseline): said once, not every epoch.
            if epoch == 0 && e != 0 {
                eprintln!(
                    "note: teacher {} has one snapshot, weights_{e}/: every epoch uses it",
                    dir.display()
                );
            }
        } else if e != epoch {
            // The published procedure pairs student epoch e with teacher epoch e; a teacher run
            // pruned by --keep-epochs (or shorter than this one) cannot, so say which is used.
            eprintln!(
                "note: teacher {} has no weights_{epoch}/, epoch {epoch} uses its weights_{e}/ \
                 (train the teacher with --keep-epochs 0 to keep every epoch)",
                dir.display()
            );
        }
        let d = dir.join(format!("weights_{e}"));
        weights::load_component(
            store,
            "teacher_encoder/",
            d.join("teacher_encoder.safetensors"),
        )?;
        return weights::load_component(
            store,
            "teacher_depth/",
            d.join("teacher_depth.safetensors"),
        );
    }
    Err(Error::Data(format!(
        "teacher folder {}: no weights_<e>/teacher_encoder.safetensors (train the baseline with `tcdepth train --model monodepth2` first)",
        dir.display()
    )))
}

/// The training set of `opts` and, when validating, its validation set: `kitti-raw` reads the
/// split files `<split_dir>/{train,val}_files.txt`; the other kinds send every
/// [`TrainOptions::VAL_EVERY`]-th sample to validation. With ground-truth poses the data set must
/// have them.
///
/// # Errors
/// The data set's errors, [`Error::Data`] for an empty training set and [`Error::Config`] for
/// ground-truth poses on a data set without poses.
fn open_train_val(opts: &TrainOptions) -> Result<TrainVal> {
    let (train_ds, val_ds): (Arc<dyn Dataset>, _) = match opts.dataset {
        DatasetKind::KittiRaw => {
            let split = opts.split_dir();
            let train_ds = open_dataset(
                DatasetKind::KittiRaw,
                &opts.data,
                Some(&split.join("train_files.txt")),
            )?;
            if train_ds.is_empty() {
                return Err(Error::Data(format!(
                    "{}: the training split is empty",
                    split.display()
                )));
            }
            let val_split = split.join("val_files.txt");
            let val_ds = if opts.validate && val_split.exists() {
                Some(open_dataset(
                    DatasetKind::KittiRaw,
                    &opts.data,
                    Some(&val_split),
                )?)
            } else {
                None
            };
            (train_ds, val_ds)
        }
        kind => {
            let all = open_dataset(kind, &opts.data, None)?;
            let (train_ds, val_ds) = Subset::every_kth(all, TrainOptions::VAL_EVERY);
            if train_ds.is_empty() {
                return Err(Error::Data(format!(
                    "{} (--dataset {}): no training samples",
                    opts.data.display(),
                    kind.name()
                )));
            }
            let val_ds: Option<Arc<dyn Dataset>> =
                (opts.validate && !val_ds.is_empty()).then(|| Arc::new(val_ds) as _);
            (Arc::new(train_ds), val_ds)
        }
    };
    if opts.pose_source == PoseSource::GroundTruth && train_ds.item(0)?.poses.is_none() {
        return Err(Error::Config(format!(
            "--pose-source ground-truth: {} (--dataset {}) has no camera poses; use \
             --dataset kitti-odom, or a folder data set with poses.txt",
            opts.data.display(),
            opts.dataset.name()
        )));
    }
    Ok(TrainVal {
        train: train_ds,
        val: val_ds,
    })
}

/// The normalised intrinsics every sample of `ds` shares (what [`TrainOptions::intrinsics`]
/// records), or `None` when they differ (e.g. KITTI odometry sequences with different `P2`).
///
/// # Errors
/// The data set's errors.
pub fn shared_intrinsics(ds: &dyn Dataset) -> Result<Option<Intrinsics>> {
    let mut first = None;
    for i in 0..ds.len() {
        let k = ds.item(i)?.intrinsics;
        match first {
            None => first = Some(k),
            Some(k0) if k0 != k => return Ok(None),
            Some(_) => {}
        }
    }
    Ok(first)
}

/// The data sets of a run.
struct TrainVal {
    train: Arc<dyn Dataset>,
    /// `None` when not validating or there is nothing to validate on.
    val: Option<Arc<dyn Dataset>>,
}

/// Trains from scratch, or resumes from `<out>/checkpoint.safetensors` when `resume` is set.
///
/// # Errors
/// Data, configuration, numeric (naming the term or parameter) and I/O errors. A failed step
/// never writes a checkpoint; the last good one stays.
pub fn train(opts: &TrainOptions, resume: bool) -> Result<TrainSummary> {
    train_with(opts, resume, &mut SingleProcess)
}

/// [`train`] as one rank of a data-parallel job: this rank loads its shard of every global
/// batch and `sync` combines the gradients ([`super::dist`]). Rank 0 alone writes the
/// checkpoints, weights, options, log, plot and runs the validation; every rank reads the
/// checkpoint when resuming. `opts.ranks` must be `sync.ranks()`.
///
/// # Errors
/// As [`train`]; a failure of any rank's step stops every rank.
pub fn train_with(
    opts: &TrainOptions,
    resume: bool,
    sync: &mut dyn GradientSync,
) -> Result<TrainSummary> {
    opts.validate()?;
    if opts.ranks != sync.ranks() {
        return Err(Error::Config(format!(
            "the options say {} ranks but the job has {}",
            opts.ranks,
            sync.ranks()
        )));
    }
    let lead = sync.rank() == 0;
    let inject_nan = super::dist::NanInjection::from_env()?;
    // The data first: a bad data set is reported before anything is written, and the camera the
    // loss sees goes into options.json and every checkpoint.
    let TrainVal {
        train: train_ds,
        val: val_ds,
    } = open_train_val(opts)?;
    let recorded = TrainOptions {
        intrinsics: shared_intrinsics(train_ds.as_ref())?,
        ..opts.clone()
    };
    let opts = &recorded;
    let mut nets = Networks::build(&opts.network_spec());
    let ckpt = checkpoint_path(&opts.out);
    let acfg = AdamConfig {
        lr: opts.learning_rate,
        ..AdamConfig::default()
    };
    if lead {
        checkpoint::remove_stale_tmp(&ckpt)?;
    }
    let (mut adam, mut progress) = if resume {
        // The recorded options first: a network built for other switches would fail to load
        // with a message about a missing tensor instead of naming the switch.
        super::resume::check_refused(&checkpoint::read_options(&ckpt)?, opts, &ckpt)?;
        let loaded = checkpoint::load(&ckpt, nets.store_mut())?;
        (
            Adam::from_state(acfg, &loaded.adam, nets.store())?,
            loaded.progress,
        )
    } else {
        if opts.pose_init_scale != 1.0 {
            // Scales the pose decoder's output layer: the first warps are then near the
            // identity, where the photometric gradient points towards the true motion (a large
            // random initial motion lands most samples outside the texture's correlation length).
            for n in ["pose/net.3.weight", "pose/net.3.bias"] {
                // The pose decoder always registers these; a rename must not turn the option
                // into a silent no-op.
                let id = nets
                    .store()
                    .find(n)
                    .unwrap_or_else(|| panic!("pose_init_scale: no parameter `{n}`"));
                let f = opts.pose_init_scale as f32;
                for v in nets.store_mut().get_mut(id).data_mut() {
                    *v *= f;
                }
            }
        }
        if let Some(dir) = opts.init_pose.as_ref() {
            for c in ["pose_encoder", "pose"] {
                weights::load_component(
                    nets.store_mut(),
                    &format!("{c}/"),
                    dir.join(format!("{c}.safetensors")),
                )?;
            }
        }
        (
            Adam::new(acfg),
            Progress {
                step: 0,
                epoch: 0,
                batch_in_epoch: 0,
            },
        )
    };
    if lead {
        std::fs::create_dir_all(&opts.out).map_err(|e| Error::io(&opts.out, e))?;
        checkpoint::write_atomic(
            &opts.out.join(checkpoint::OPTIONS_FILE),
            serde_json::to_string_pretty(opts)
                .map_err(|e| Error::Config(e.to_string()))?
                .as_bytes(),
        )?;
    }

    let lopts = LoaderOptions {
        height: opts.height,
        width: opts.width,
        batch_size: opts.batch_size,
        augment: opts.augment,
        seed: opts.seed,
        prefetch: opts.prefetch,
        shard: DataShard {
            index: sync.rank(),
            count: sync.ranks(),
        },
        ..LoaderOptions::train(opts.seed)
    };
    let per_epoch = batches_per_epoch(train_ds.len(), &lopts);
    if per_epoch == 0 {
        return Err(Error::Data(format!(
            "{} training samples are fewer than one batch of {}{}",
            train_ds.len(),
            opts.batch_size * opts.ranks,
            if opts.ranks > 1 {
                format!(" ({} ranks × --batch-size {})", opts.ranks, opts.batch_size)
            } else {
                String::new()
            }
        )));
    }
    let total_steps = opts
        .max_steps
        .unwrap_or(u64::MAX)
        .min((opts.epochs as u64).saturating_mul(per_epoch as u64));
    let mut log = if lead {
        Some(LossLog::open(
            &opts.out.join("log.csv"),
            resume.then_some(progress.step),
        )?)
    } else {
        None
    };
    let show = opts.progress && lead;
    let bar = crate::progress::bar("steps", total_steps, progress.step, show);
    let mut validation = Vec::new();
    let mut first_loss = None;
    let mut last_loss = None;
    let started = Instant::now();
    let start_step = progress.step;

    'epochs: while progress.epoch < opts.epochs && progress.step < total_steps {
        let epoch = progress.epoch;
        adam.set_lr(opts.lr_at(epoch));
        let motion = opts.motion_masking(epoch);
        if let (Some(dir), true) = (opts.teacher.as_ref(), opts.uses_teacher()) {
            load_teacher(nets.store_mut(), dir, epoch)?;
        }
        let first = progress.batch_in_epoch;
        let stream = EpochLoader::start_from(train_ds.clone(), lopts.clone(), epoch as u64, first)?;
        for (b, batch) in (first..).zip(stream) {
            let mut batch = batch?;
            if let Some(fault) = &inject_nan {
                fault.apply(&mut batch, sync.rank(), progress.step);
            }
            let terms = train_step_synced(
                &mut nets,
                &mut adam,
                &batch,
                opts,
                motion,
                progress.step,
                sync,
            )
            .map_err(|e| step_error(e, progress.step, &ckpt))?;
            progress.step += 1;
            progress.batch_in_epoch = b + 1;
            let total = terms.last().map(|t| t.1).unwrap_or(f32::NAN);
            first_loss.get_or_insert(total);
            last_loss = Some(total);
            let elapsed = started.elapsed().as_secs_f64().max(1e-9);
            let rate = (progress.step - start_step) as f64 * (opts.batch_size * opts.ranks) as f64
                / elapsed;
            if let Some(log) = log.as_mut() {
                log.append(progress.step, epoch, adam.lr(), rate, &terms)?;
            }
            bar.set_position(progress.step);
            bar.set_message(format!("epoch {epoch} loss {total:.4} {rate:.2} ex/s"));
            // Without a terminal the bar draws nothing: log a plain line now and then instead.
            if show && bar.is_hidden() && progress.step % (total_steps / 20).max(1) == 0 {
                eprintln!(
                    "step {}/{total_steps} epoch {epoch} loss {total:.4} {rate:.2} ex/s",
                    progress.step
                );
            }
            if sync.ranks() > 1 && progress.step % opts.param_check_every == 0 {
                sync.check_identical(nets.store(), progress.step)
                    .map_err(|e| step_error(e, progress.step - 1, &ckpt))?;
            }
            if lead && progress.step % opts.checkpoint_every == 0 {
                checkpoint::save(
                    &ckpt,
                    nets.store(),
                    &adam.state(nets.store()),
                    &progress,
                    opts,
                )?;
            }
            if progress.step >= total_steps {
                break 'epochs;
            }
        }
        // Epoch finished.
        progress.epoch += 1;
        progress.batch_in_epoch = 0;
        if !lead {
            continue;
        }
        let last_epoch = epoch + 1 == opts.epochs || progress.step >= total_steps;
        if last_epoch || (epoch + 1).is_multiple_of(opts.save_every) {
            save_epoch_weights(&nets, &opts.out, epoch)?;
            prune_epoch_weights(&opts.out, opts.keep_epochs)?;
        }
        checkpoint::save(
            &ckpt,
            nets.store(),
            &adam.state(nets.store()),
            &progress,
            opts,
        )?;
        if let Some(v) = val_ds.as_ref()
            && let Some(r) = validate(&nets, v.clone(), opts)?
        {
            let line = format!("epoch {epoch} validation: abs_rel {:.4}", r.mean.abs_rel);
            if show && bar.is_hidden() {
                eprintln!("{line}");
            } else {
                bar.println(line);
            }
            validation.push((epoch, r));
        }
    }
    if sync.ranks() > 1 {
        // The final weights are the job's result: they must be every rank's.
        sync.check_identical(nets.store(), progress.step)
            .map_err(|e| step_error(e, progress.step.saturating_sub(1), &ckpt))?;
    }
    if lead {
        if progress.batch_in_epoch > 0 {
            // Stopped inside an epoch (max_steps): its weights are still worth keeping, e.g. as
            // a teacher for a short TC-Depth run, and they are what the run hands on, so they are
            // validated like a finished epoch.
            save_epoch_weights(&nets, &opts.out, progress.epoch)?;
            prune_epoch_weights(&opts.out, opts.keep_epochs)?;
            if let Some(v) = val_ds.as_ref()
                && let Some(r) = validate(&nets, v.clone(), opts)?
            {
                let line = format!(
                    "epoch {} (stopped after {} of its batches) validation: abs_rel {:.4}",
                    progress.epoch, progress.batch_in_epoch, r.mean.abs_rel
                );
                if show && bar.is_hidden() {
                    eprintln!("{line}");
                } else {
                    bar.println(line);
                }
                validation.push((progress.epoch, r));
            }
        }
        checkpoint::save(
            &ckpt,
            nets.store(),
            &adam.state(nets.store()),
            &progress,
            opts,
        )?;
    }
    bar.finish_and_clear();
    if let Some(mut log) = log {
        log.flush()?;
        plot_losses(&opts.out.join("log.csv"), &opts.out.join("loss.png"))?;
    }
    Ok(TrainSummary {
        communication: sync.report(),
        rank: sync.rank(),
        steps: progress.step,
        checkpoint: ckpt,
        validation,
        first_loss,
        last_loss,
    })
}

/// One optimiser step on `batch`: forward of every network and the whole objective, backward,
/// Adam, then the BatchNorm running-statistics updates. `step` (0-based) seeds the auto-mask
/// tie noise, so a resumed run draws the same noise. Nothing is changed when it fails.
///
/// # Errors
/// [`Error::Numeric`] naming a non-finite loss term or gradient.
pub fn train_step(
    nets: &mut Networks,
    adam: &mut Adam,
    batch: &Batch,
    opts: &TrainOptions,
    motion: bool,
    step: u64,
) -> Result<Terms> {
    train_step_synced(nets, adam, batch, opts, motion, step, &mut SingleProcess)
}

/// [`train_step`] on this rank's shard of the global batch, the gradients combined by `sync`
/// before Adam (so every rank applies the same update). With [`SingleProcess`] it is
/// [`train_step`].
///
/// # Errors
/// As [`train_step`], on every rank when any rank fails.
#[allow(clippy::too_many_arguments)]
pub fn train_step_synced(
    nets: &mut Networks,
    adam: &mut Adam,
    batch: &Batch,
    opts: &TrainOptions,
    motion: bool,
    step: u64,
    sync: &mut dyn GradientSync,
) -> Result<Terms> {
    let mut rng = Rng::new(opts.seed ^ 0x7ead_5eed).fork(step);
    let collective = sync.collective();
    let shard = collective.as_deref().map(|c| BatchShard {
        ranks: c,
        statistics: if opts.sync_bn {
            BatchStatistics::Global
        } else {
            BatchStatistics::PerRank
        },
    });
    let bn_sync = collective.clone().filter(|_| opts.sync_bn);
    let tape = Tape::new();
    let ctx = Ctx::new(&tape, nets.store(), BnMode::Train).with_bn_sync(bn_sync.clone());
    // The frozen teacher's BatchNorms run on batch statistics (§2.3 [QUIRK]); its running
    // statistics are never used and are reloaded every epoch, so their updates are dropped.
    let tctx = Ctx::new(&tape, nets.store(), BnMode::Train).with_bn_sync(bn_sync);
    let forward = forward_loss(
        nets,
        &tape,
        &ctx,
        Some(&tctx),
        batch,
        opts,
        motion,
        &mut rng,
        shard.as_ref(),
    );
    let (loss, local) = match forward {
        Ok(v) => v,
        Err(e) => return sync.agree(Err(e)),
    };
    let terms = sync.agree(Ok(local))?;
    tape.release_unneeded(&[loss]);
    let mut grads = tape.backward_releasing(loss, &mut |id, g| sync.gradient_ready(id, g));
    sync.finish(&mut grads)?;
    let updates = ctx.into_updates();
    drop(tctx);
    adam.step(nets.store_mut(), &grads)?;
    updates.apply(nets.store_mut());
    Ok(terms)
}

fn step_error(e: Error, step: u64, ckpt: &Path) -> Error {
    match e {
        Error::Numeric(m) | Error::MissingGradient(m) => {
            let kept = if ckpt.is_file() {
                format!("the last good checkpoint {} is kept", ckpt.display())
            } else {
                format!(
                    "no checkpoint was written yet ({} does not exist)",
                    ckpt.display()
                )
            };
            Error::Numeric(format!("step {}: {m}; training stopped, {kept}", step + 1))
        }
        e => e,
    }
}

/// Writes `<out>/weights_<epoch>/<component>.safetensors` for every component.
///
/// # Errors
/// I/O errors naming the file.
pub fn save_epoch_weights(nets: &Networks, out: &Path, epoch: usize) -> Result<()> {
    let dir = out.join(format!("weights_{epoch}"));
    std::fs::create_dir_all(&dir).map_err(|e| Error::io(&dir, e))?;
    for c in nets.components() {
        weights::save_component(
            nets.store(),
            &format!("{c}/"),
            dir.join(format!("{c}.safetensors")),
        )?;
    }
    Ok(())
}

/// Deletes the `weights_<e>/` folders of the run in `out` except the `keep` with the largest
/// `e` (`keep` = 0 keeps all). Only folders named `weights_<number>` are touched.
///
/// # Errors
/// I/O errors naming the folder.
pub fn prune_epoch_weights(out: &Path, keep: usize) -> Result<()> {
    if keep == 0 {
        return Ok(());
    }
    let mut epochs: Vec<(usize, PathBuf)> = std::fs::read_dir(out)
        .map_err(|e| Error::io(out, e))?
        .filter_map(|e| e.ok())
        .filter(|e| e.path().is_dir())
        .filter_map(|e| {
            let n = e
                .file_name()
                .to_str()?
                .strip_prefix("weights_")?
                .parse()
                .ok()?;
            Some((n, e.path()))
        })
        .collect();
    epochs.sort();
    let n = epochs.len().saturating_sub(keep);
    for (_, dir) in &epochs[..n] {
        std::fs::remove_dir_all(dir).map_err(|e| Error::io(dir, e))?;
    }
    Ok(())
}

/// Eigen metrics of the current weights on a validation set, when its samples have ground truth.
///
/// # Errors
/// Data and metric errors.
pub fn validate(
    nets: &Networks,
    ds: Arc<dyn Dataset>,
    opts: &TrainOptions,
) -> Result<Option<EigenReport>> {
    if ds.is_empty() || ds.item(0)?.depth.is_none() {
        return Ok(None);
    }
    let mut gts = Vec::new();
    let mut preds = Vec::new();
    let mut missing = None;
    predict_dataset(
        nets,
        ds.as_ref(),
        (opts.height, opts.width),
        true,
        None,
        |i, batch, disp| {
            // A sample without ground truth: no Eigen metrics for this set (as before).
            let Some(Some(gt)) = batch.depth_gt.first().cloned() else {
                missing = Some(i);
                return Ok(());
            };
            gts.push(gt);
            preds.push(crate::metrics::disp_to_depth(&disp, opts.min_depth, opts.max_depth).0);
            Ok(())
        },
    )?;
    if gts.is_empty() || missing.is_some() {
        return Ok(None);
    }
    evaluate_eigen(&gts, &preds, &EigenOptions::default()).map(Some)
}
