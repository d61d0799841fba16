//! `tcdepth train`: command-line arguments (wiring to [`TrainOptions`]).

use std::path::PathBuf;

use clap::Args;

use super::options::{ModelKind, PoseSource, TrainOptions};
use super::trainer::{TrainSummary, checkpoint_path, train};
use crate::data::DatasetKind;
use crate::error::Result;
use crate::geometry::PoseRotation;
use crate::loss::{GeometricMask, Switch};
use crate::model::{Attention, DrnArch};

// Every default is `TrainOptions::default()`'s, so the two cannot disagree; the tests check that
// each argument reaches its option and that every option is an argument or listed as set elsewhere.
/// Train TC-Depth or the Monodepth2 baseline on a KITTI-raw, KITTI-odometry or own-video data set.
#[derive(Args, Debug)]
#[command(after_help = "Examples:
  tcdepth synth --out data/synth --width 640 --height 192 --frames 100
  tcdepth train --model monodepth2 --data data/synth --out runs/md2 --height 96 --width 320 --width-multiplier 0.25
  tcdepth train --data data/synth --out runs/tc --teacher runs/md2 --height 96 --width 320 --width-multiplier 0.25
  tcdepth train --data data/synth --out runs/tc --resume      # continue a stopped run exactly
  tcdepth train --data data/synth --out runs/tc0 --pose-init-scale 0 --pose-rotation smooth   # identity start that can turn

Ablations (spec §8.3; TC-Depth only, recorded in options.json and the checkpoint):
  tcdepth train --data data/synth --out runs/no-attn --attention none --geometric-loss off --motion-loss off   # DRN-C-26 baseline row
  tcdepth train --data data/synth --out runs/geo-min --attention none --geometric-mask min --motion-loss off   # L_geo with M_min
  tcdepth train --data data/synth --out runs/sa --attention spatial --geometric-loss off --motion-loss off     # S-A row
  tcdepth train --data data/synth --out runs/d54 --encoder drn-d-54 --teacher runs/md2                        # DRN-D-54 (full)
  tcdepth train --dataset kitti-odom --data data/synth/odometry --pose-source ground-truth \
      --out runs/tc_gt --height 96 --width 320 --width-multiplier 0.25   # true poses, no pose network
  tcdepth train --dataset folder --data my_video --out runs/my_video --height 192 --width 320
  tcdepth train --dataset cityscapes --data /data/cityscapes --out runs/cs --height 192 --width 512

--dataset kitti-raw reads <split-dir>/train_files.txt and val_files.txt; kitti-odom (every sequence
with a poses/<XX>.txt, colour camera image_2, intrinsics from calib.txt P2) and folder (images/,
intrinsics.txt, optional poses.txt and depth/) and cityscapes (leftImg8bit_sequence/train, camera/
JSON intrinsics, triplets inside each 30-frame snippet, bottom 25 % cropped off: the ego-car hood)
send every 10th sample (the 10th, 20th, ...) to validation and train on the rest. Intrinsics are
each data set's own, scaled to --width x --height, and recorded in the checkpoint (predict and tcm
use them when given none). --dataset synth is kitti-raw on a `tcdepth synth` root.

Data parallel (a build with `--features mpi`; --batch-size is per rank, the global batch is N × it):
  mpirun -np 2 tcdepth train --data data/synth --out runs/tc2 --batch-size 3 --sync-bn
  mpirun -np 8 --hostfile hosts --map-by ppr:1:node --bind-to none -x RAYON_NUM_THREADS=16 \
      tcdepth train --data /shared/kitti --out /shared/runs/tc8 --batch-size 6
  mpirun -np 2 tcdepth train --data data/synth --out runs/tc2 --resume   # same N as before
Rank 0 alone writes --out; the others only read (the data set, --teacher, the checkpoint).

Outputs in --out: checkpoint.safetensors (full state, written atomically), weights_<epoch>/<component>.safetensors
(every --save-every epochs, the newest --keep-epochs kept), options.json, log.csv (every loss term per
step) and loss.png.")]
pub struct TrainArgs {
    /// Network to train.
    #[arg(long, value_enum, default_value_t = TrainOptions::default().model)]
    pub model: ModelKind,
    /// Data set root: a KITTI-raw root (e.g. the output of `tcdepth synth`), a KITTI odometry root
    /// (e.g. `<synth>/odometry`), an own-video folder or a Cityscapes root, as --dataset says.
    #[arg(long)]
    pub data: PathBuf,
    /// Layout of --data (`synth` = kitti-raw: a `tcdepth synth` root is a KITTI-raw tree with
    /// its split files in splits/synth/, the default --split-dir).
    #[arg(long, value_enum, default_value_t = TrainOptions::default().dataset)]
    pub dataset: DatasetKind,
    /// Where the warps' camera motion comes from: the pose network, or the data set's poses
    /// (T_{0→f} = P_f⁻¹·P_0; the pose network is then frozen; needs kitti-odom or a folder with
    /// poses.txt).
    #[arg(long, value_enum, default_value_t = TrainOptions::default().pose_source)]
    pub pose_source: PoseSource,
    /// Folder with train_files.txt / val_files.txt, --dataset kitti-raw only [default: <data>/splits/synth].
    #[arg(long)]
    pub split_dir: Option<PathBuf>,
    /// Output folder.
    #[arg(long)]
    pub out: PathBuf,
    /// Input height (multiple of 32).
    #[arg(long, default_value_t = TrainOptions::default().height)]
    pub height: usize,
    /// Input width (multiple of 32).
    #[arg(long, default_value_t = TrainOptions::default().width)]
    pub width: usize,
    /// Triplets per batch.
    #[arg(long, default_value_t = TrainOptions::default().batch_size)]
    pub batch_size: usize,
    /// Epochs.
    #[arg(long, default_value_t = TrainOptions::default().epochs)]
    pub epochs: usize,
    /// Stop after this many steps in total.
    #[arg(long)]
    pub max_steps: Option<u64>,
    /// Adam learning rate.
    #[arg(long, default_value_t = TrainOptions::default().learning_rate)]
    pub learning_rate: f64,
    /// Channel multiplier (1.0 = the published networks; 0.25 trains on a CPU).
    #[arg(long, default_value_t = TrainOptions::default().width_multiplier)]
    pub width_multiplier: f64,
    /// Seed of weights, data order, augmentation and noise.
    #[arg(long, default_value_t = TrainOptions::default().seed)]
    pub seed: u64,
    /// Baseline run folder whose weights_<e>/ provide the teacher (enables the motion mask).
    #[arg(long)]
    pub teacher: Option<PathBuf>,
    /// Turn flip / colour-jitter augmentation off.
    #[arg(long)]
    pub no_augment: bool,
    /// Full checkpoint every this many steps (and at every epoch end).
    #[arg(long, default_value_t = TrainOptions::default().checkpoint_every)]
    pub checkpoint_every: u64,
    /// Skip per-epoch validation.
    #[arg(long)]
    pub no_validate: bool,
    /// Resume from <out>/checkpoint.safetensors.
    #[arg(long)]
    pub resume: bool,
    /// With --resume: continue even if seed, learning rate, batch size, input size, data or
    /// model differ from the checkpoint's (the run is then no longer bit-exact).
    #[arg(long, requires = "resume")]
    pub force_resume: bool,
    /// Depth of disparity 1 (`disp_to_depth`'s min_depth; Monodepth2's --min_depth).
    #[arg(long, default_value_t = TrainOptions::default().min_depth)]
    pub min_depth: f64,
    /// Depth of disparity 0 (`disp_to_depth`'s max_depth; Monodepth2's --max_depth).
    #[arg(long, default_value_t = TrainOptions::default().max_depth)]
    pub max_depth: f64,
    /// Initial pose network: a folder with pose_encoder.safetensors and pose.safetensors (e.g. a
    /// baseline run's weights_<e>/), instead of random weights.
    #[arg(long, value_name = "DIR")]
    pub init_pose: Option<PathBuf>,
    /// Factor on the pose decoder's initial output layer (1 = the reference's initialisation;
    /// e.g. 0.01 starts from near-zero motion, which helps short runs from scratch; 0 starts at
    /// exactly the identity, which can only learn to turn with --pose-rotation smooth).
    #[arg(long, default_value_t = TrainOptions::default().pose_init_scale)]
    pub pose_init_scale: f64,
    /// Epochs after which the learning rate is multiplied by 0.25 (MultiStepLR milestones),
    /// comma-separated; an empty list (`--lr-milestones ''`) or `none` keeps it constant.
    #[arg(
        long,
        value_name = "E1,E2,..",
        default_value_t = Milestones(TrainOptions::default().lr_milestones),
        value_parser = parse_milestones
    )]
    pub lr_milestones: Milestones,
    /// Write the per-epoch weights weights_<e>/ every this many epochs (the last epoch always).
    #[arg(long, default_value_t = TrainOptions::default().save_every, value_name = "N")]
    pub save_every: usize,
    /// Keep only the newest N weights_<e>/ folders (0 = keep all; checkpoint.safetensors is
    /// separate and always kept). A baseline used as --teacher for every epoch needs 0.
    #[arg(long, default_value_t = TrainOptions::default().keep_epochs, value_name = "N")]
    pub keep_epochs: usize,
    /// Axis-angle → rotation: `reference` (the released code; no gradient at zero rotation, so
    /// with --pose-init-scale 0 the network never turns) or `smooth` (series near zero; learns to
    /// turn from the identity start).
    #[arg(long, value_enum, default_value_t = TrainOptions::default().pose_rotation)]
    pub pose_rotation: PoseRotation,
    /// TC-Depth attention: `none` (decoder reads the encoder features; no reference decoder),
    /// `spatial`, `temporal` (no reference decoder) or `spatial-temporal` (the paper's).
    #[arg(long, value_enum, default_value_t = TrainOptions::default().attention)]
    pub attention: Attention,
    /// TC-Depth encoder.
    #[arg(long, value_enum, default_value_t = TrainOptions::default().encoder)]
    pub encoder: DrnArch,
    /// TC-Depth geometric consistency loss L_geo.
    #[arg(long, value_enum, default_value_t = TrainOptions::default().geometric_loss)]
    pub geometric_loss: Switch,
    /// Mask of L_geo: `cycle` (the released code: cycle mask, mean over sources) or `min` (the
    /// paper text's M_min: per-pixel minimum over sources, no cycle mask).
    #[arg(long, value_enum, default_value_t = TrainOptions::default().geometric_mask)]
    pub geometric_mask: GeometricMask,
    /// TC-Depth motion mask + motion-consistency loss L_m (needs --teacher; `off` ignores it).
    #[arg(long, value_enum, default_value_t = TrainOptions::default().motion_loss)]
    pub motion_loss: Switch,
    /// Under mpirun: BatchNorm statistics (forward and backward sums) and the cycle-mask
    /// percentile over the global batch of every rank instead of each rank's own (then N ranks
    /// at --batch-size b train as one process at batch N·b). No effect on one process.
    #[arg(long)]
    pub sync_bn: bool,
    /// Under mpirun: check every this many steps that all ranks hold the same parameters.
    #[arg(long, default_value_t = TrainOptions::default().param_check_every)]
    pub param_check_every: u64,
    /// Under mpirun: size of a gradient all-reduce bucket in MiB (each bucket starts as soon as
    /// the backward pass has filled it).
    #[arg(long, default_value_t = 25.0)]
    pub bucket_mb: f64,
}

/// The `--lr-milestones` list (clap treats a `Vec` field as repeated values, which cannot be
/// empty; this one value can).
#[derive(Clone, Debug, PartialEq)]
pub struct Milestones(pub Vec<usize>);

impl std::fmt::Display for Milestones {
    /// The `--lr-milestones` spelling: comma-separated, `none` for an empty list.
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        if self.0.is_empty() {
            return f.write_str("none");
        }
        let list: Vec<String> = self.0.iter().map(usize::to_string).collect();
        f.write_str(&list.join(","))
    }
}

/// Parses `--lr-milestones`: comma-separated epochs, or `''` / `none` for no milestone.
fn parse_milestones(s: &str) -> std::result::Result<Milestones, String> {
    let t = s.trim();
    if t.is_empty() || t.eq_ignore_ascii_case("none") {
        return Ok(Milestones(Vec::new()));
    }
    t.split(',')
        .map(|p| {
            p.trim().parse::<usize>().map_err(|_| {
                format!("{p:?} is not an epoch number (expected e.g. 15,20, or '' for none)")
            })
        })
        .collect::<std::result::Result<Vec<_>, _>>()
        .map(Milestones)
}

impl TrainArgs {
    /// The options these arguments describe.
    pub fn options(&self) -> TrainOptions {
        TrainOptions {
            model: self.model,
            data: self.data.clone(),
            split_dir: self.split_dir.clone(),
            out: self.out.clone(),
            height: self.height,
            width: self.width,
            batch_size: self.batch_size,
            epochs: self.epochs,
            max_steps: self.max_steps,
            learning_rate: self.learning_rate,
            width_multiplier: self.width_multiplier,
            seed: self.seed,
            teacher: self.teacher.clone(),
            augment: !self.no_augment,
            checkpoint_every: self.checkpoint_every,
            validate: !self.no_validate,
            min_depth: self.min_depth,
            max_depth: self.max_depth,
            lr_milestones: self.lr_milestones.0.clone(),
            save_every: self.save_every,
            keep_epochs: self.keep_epochs,
            init_pose: self.init_pose.clone(),
            pose_init_scale: self.pose_init_scale,
            pose_rotation: self.pose_rotation,
            attention: self.attention,
            encoder: self.encoder,
            geometric_loss: self.geometric_loss,
            geometric_mask: self.geometric_mask,
            motion_loss: self.motion_loss,
            dataset: self.dataset,
            pose_source: self.pose_source,
            sync_bn: self.sync_bn,
            param_check_every: self.param_check_every,
            ..TrainOptions::default()
        }
    }

    /// Runs the training.
    ///
    /// # Errors
    /// As [`train`].
    pub fn run(&self) -> Result<TrainSummary> {
        #[cfg(feature = "mpi")]
        if let Some(job) = crate::train::mpi::Mpi::from_env()? {
            let bucket = self.bucket_bytes()?;
            let resume = crate::train::mpi::Resume {
                resume: self.resume,
                check: self.resume && !self.force_resume,
            };
            return crate::train::mpi::train_job(job, self.options(), resume, bucket);
        }
        let opts = self.options();
        if self.resume && !self.force_resume {
            opts.validate()?;
            crate::train::resume::check_resume(&checkpoint_path(&opts.out), &opts)?;
        }
        train(&opts, self.resume)
    }

    /// `--bucket-mb` in bytes.
    #[cfg_attr(not(feature = "mpi"), allow(dead_code))]
    fn bucket_bytes(&self) -> Result<usize> {
        let mb = self.bucket_mb;
        if !(mb.is_finite() && mb > 0.0 && mb <= 4096.0) {
            return Err(crate::Error::Config(format!(
                "--bucket-mb {mb}: must be a size in MiB in (0, 4096]"
            )));
        }
        Ok((mb * (1 << 20) as f64) as usize)
    }
}

#[cfg(test)]
mod tests {
    use std::collections::{BTreeMap, BTreeSet};

    use super::*;
    use clap::{CommandFactory, Parser};

    #[derive(Parser)]
    struct Cmd {
        #[command(flatten)]
        train: TrainArgs,
    }

    fn options(extra: &[&str]) -> std::result::Result<TrainOptions, clap::Error> {
        let mut argv = vec!["train", "--data", "d", "--out", "o"];
        argv.extend_from_slice(extra);
        Cmd::try_parse_from(argv).map(|c| c.train.options())
    }

    #[test]
    fn dataset_and_pose_source_flags() {
        let o = options(&[]).unwrap();
        assert_eq!(
            (o.dataset, o.pose_source),
            (DatasetKind::KittiRaw, PoseSource::Network)
        );
        let o = options(&["--dataset", "kitti-odom", "--pose-source", "ground-truth"]).unwrap();
        assert_eq!(
            (o.dataset, o.pose_source),
            (DatasetKind::KittiOdom, PoseSource::GroundTruth)
        );
        assert_eq!(
            options(&["--dataset", "folder"]).unwrap().dataset,
            DatasetKind::Folder
        );
        assert_eq!(
            options(&["--dataset", "synth"]).unwrap().dataset,
            DatasetKind::KittiRaw
        );
        assert_eq!(options(&[]).unwrap().lr_milestones, vec![15, 20]);
        assert_eq!(
            options(&["--lr-milestones", "3,7"]).unwrap().lr_milestones,
            vec![3, 7]
        );
        for none in ["", "none"] {
            let o = options(&["--lr-milestones", none]).unwrap();
            assert!(o.lr_milestones.is_empty(), "{none:?}");
            assert_eq!(o.lr_at(100), o.learning_rate);
        }
        let e = options(&["--lr-milestones", "3,x"])
            .err()
            .unwrap()
            .to_string();
        assert!(e.contains("\"x\""), "{e}");
        let o = options(&["--save-every", "5", "--keep-epochs", "0"]).unwrap();
        assert_eq!((o.save_every, o.keep_epochs), (5, 0));
        let e = options(&["--pose-source", "gps"])
            .err()
            .unwrap()
            .to_string();
        assert!(e.contains("gps") && e.contains("ground-truth"), "{e}");
    }

    /// Options that are no `train` argument, and why.
    const NOT_ARGUMENTS: &[(&str, &str)] = &[
        ("lr_gamma", "the reference's MultiStepLR factor"),
        ("disparity_smoothness", "the reference's smoothness weight"),
        ("geo_weight", "the reference's λ_geo"),
        (
            "motion_masking_begin",
            "the reference's motion-masking epochs",
        ),
        (
            "motion_masking_end",
            "the reference's motion-masking epochs",
        ),
        ("prefetch", "a loader setting for library callers"),
        (
            "progress",
            "for library callers; the command line always shows it",
        ),
        ("ranks", "set from the MPI job"),
        ("intrinsics", "recorded by the trainer from the data set"),
    ];
    /// Arguments that are no option: how to run, not what to train.
    const NOT_OPTIONS: &[&str] = &["resume", "force_resume", "bucket_mb"];
    /// Arguments that set an option to its negation.
    const NEGATED: &[(&str, &str)] = &[("no_augment", "augment"), ("no_validate", "validate")];

    fn json_map(o: &TrainOptions) -> BTreeMap<String, serde_json::Value> {
        match serde_json::to_value(o).unwrap() {
            serde_json::Value::Object(m) => m.into_iter().collect(),
            v => panic!("options are not a JSON object: {v}"),
        }
    }

    #[test]
    fn no_arguments_give_the_default_options() {
        let want = TrainOptions {
            data: "d".into(),
            out: "o".into(),
            ..TrainOptions::default()
        };
        assert_eq!(options(&[]).unwrap(), want);
    }

    #[test]
    fn every_option_is_an_argument_or_listed() {
        let args: BTreeSet<String> = Cmd::command()
            .get_arguments()
            .map(|a| a.get_id().to_string())
            .filter(|id| id != "help" && !NOT_OPTIONS.contains(&id.as_str()))
            .map(|id| match NEGATED.iter().find(|(a, _)| *a == id) {
                Some((_, o)) => o.to_string(),
                None => id,
            })
            .collect();
        let from_options: BTreeSet<String> = json_map(&TrainOptions::default())
            .into_keys()
            .filter(|k| NOT_ARGUMENTS.iter().all(|(n, _)| n != k))
            .collect();
        assert_eq!(
            args, from_options,
            "train arguments and TrainOptions fields"
        );
    }

    #[test]
    fn every_argument_reaches_its_option() {
        let cases: &[(&[&str], &str)] = &[
            (&["--model", "monodepth2"], "model"),
            (&["--dataset", "folder"], "dataset"),
            (&["--pose-source", "ground-truth"], "pose_source"),
            (&["--split-dir", "s"], "split_dir"),
            (&["--height", "96"], "height"),
            (&["--width", "320"], "width"),
            (&["--batch-size", "2"], "batch_size"),
            (&["--epochs", "3"], "epochs"),
            (&["--max-steps", "7"], "max_steps"),
            (&["--learning-rate", "0.001"], "learning_rate"),
            (&["--width-multiplier", "0.5"], "width_multiplier"),
            (&["--seed", "9"], "seed"),
            (&["--teacher", "t"], "teacher"),
            (&["--no-augment"], "augment"),
            (&["--checkpoint-every", "9"], "checkpoint_every"),
            (&["--no-validate"], "validate"),
            (&["--min-depth", "0.5"], "min_depth"),
            (&["--max-depth", "50"], "max_depth"),
            (&["--init-pose", "p"], "init_pose"),
            (&["--pose-init-scale", "0.5"], "pose_init_scale"),
            (&["--lr-milestones", "3"], "lr_milestones"),
            (&["--save-every", "2"], "save_every"),
            (&["--keep-epochs", "0"], "keep_epochs"),
            (&["--pose-rotation", "smooth"], "pose_rotation"),
            (&["--attention", "none"], "attention"),
            (&["--encoder", "drn-d-54"], "encoder"),
            (&["--geometric-loss", "off"], "geometric_loss"),
            (&["--geometric-mask", "min"], "geometric_mask"),
            (&["--motion-loss", "off"], "motion_loss"),
            (&["--sync-bn"], "sync_bn"),
            (&["--param-check-every", "7"], "param_check_every"),
        ];
        let base = json_map(&options(&[]).unwrap());
        for (argv, key) in cases {
            let o = json_map(&options(argv).unwrap());
            let changed: Vec<&String> = o.keys().filter(|k| o[*k] != base[*k]).collect();
            assert_eq!(changed, [key], "{argv:?}");
        }
        // Every argument but the required paths has a case.
        let covered: BTreeSet<&str> = cases.iter().map(|(a, _)| a[0]).collect();
        let cmd = Cmd::command();
        let longs: BTreeSet<String> = cmd
            .get_arguments()
            .filter(|a| !NOT_OPTIONS.contains(&a.get_id().as_str()))
            .filter_map(|a| a.get_long())
            .filter(|l| !["data", "out", "help"].contains(l))
            .map(|l| format!("--{l}"))
            .collect();
        let covered: BTreeSet<String> = covered.into_iter().map(String::from).collect();
        assert_eq!(covered, longs);
    }
}
