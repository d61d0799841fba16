//! `tcdepth reproduce`: the paper's central experiment (spec §8.2, Table 1's Monodepth2 vs
//! TC-Depth rows; with `--ablation` the rows of §8.3) at a size this machine trains.
//!
//! # What it does
//!
//! 1. Renders the training drives and, from another seed (other worlds), the held-out test drive
//!    (`tcdepth synth`), or takes the training drives from `--data`; with `--test-data`, trains on
//!    the folder data set `--data` and evaluates on the folder data set `--test-data` (its
//!    `depth/` and `poses.txt`), e.g. two frame ranges of one video.
//! 2. For every seed: trains the Monodepth2 baseline for `baseline_steps`; trains TC-Depth for
//!    `steps` with that baseline as its teacher and its pose network as the starting pose network
//!    (the stand-in for the reference's ImageNet-pretrained encoders and its separately trained
//!    teacher); continues the baseline for another `steps` so that one Monodepth2 row has seen as
//!    many optimiser steps as the baseline and TC-Depth together (the equal-compute control).
//! 3. Evaluates every model on the held-out drive: the Eigen metrics (median scaling, simulated
//!    LiDAR ground truth, every interior frame) and the TCM for k = 3, 5, 7 under the paper's joint
//!    protocol ([`TcmProtocol::Joint`]; dense rendered ground-truth depth, true poses, no crop),
//!    plus the k = 3 TCM under the per-frame protocol and the scale-free relative TCM. The
//!    constant-depth prediction is the reference line: it has no flicker at all, so any model
//!    scoring above it is less consistent than a flat wall.
//! 4. Writes `report.md`, `results.json` ([`Results`]) and the plots after every evaluated model,
//!    so a stopped run (Ctrl-C) leaves a partial report; `--resume` continues it (finished runs
//!    are kept, an unfinished training run resumes from its checkpoint bit-exactly).
//!
//! Every model of a seed sees the same data in the same order (the loader's seed is the run's
//! seed); seeds change the initial weights and the data order.

use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};
use std::time::Instant;

use clap::{Args, ValueEnum};
use serde::{Deserialize, Serialize};

use crate::cli::PredKind;
use crate::cli::tcm::{CropMode, TargetDepth, TcmArgs, TcmDataset, TcmModel, TcmProtocol};
use crate::cli::write_text;
use crate::data::DatasetKind;
use crate::data::pipeline::{Batch, LoaderOptions, make_batch};
use crate::data::synth::{SynthOptions, drive_folder, generate};
use crate::data::{Dataset, FolderDataset, KittiRaw};
use crate::error::{Error, Result};
use crate::export::plot::{BarPlot, LinePlot};
use crate::geometry::PoseRotation;
use crate::infer::{ModelKind, Predictor, predict_dataset};
use crate::loss::{GeometricMask, Switch};
use crate::metrics::tcm::sig4;
use crate::metrics::{EigenOptions, evaluate_eigen};
use crate::model::Attention;
use crate::tensor::Tensor;
use crate::train::options::PoseSource;
use crate::train::{TrainOptions, open_networks, train};

const EXAMPLES: &str = "\
Examples:
  tcdepth reproduce                          # 3 seeds, planned for about an hour on 2 idle cores
  tcdepth reproduce --budget 15m --seeds 1   # a quick look (noisier numbers)
  tcdepth reproduce --budget 4h --out big    # longer runs
  tcdepth reproduce --resume                 # continue a stopped run in the same --out
  tcdepth reproduce --true-poses --min-depth 1   # true poses, metric depth: where depth is learned
  # real frames: train on frames 1-28 of the ViSP castle, evaluate on 29-40 (its true depth and poses)
  tcdepth visp-to-folder --src Castle-simu --out castle_train --last 28
  tcdepth visp-to-folder --src Castle-simu --out castle_test --first 29
  tcdepth reproduce --data castle_train --test-data castle_test --track-threshold 0.05 --out castle

The report folder holds report.md (tables in the paper's shape), results.json (every number,
per seed and mean ± sd) and the plots. A stopped run keeps the report of what finished.";

/// How much this machine trains: sizes and steps of every run (see [`Budget::plan`]).
#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum, Serialize, Deserialize)]
pub enum Budget {
    /// About 15 minutes for 3 seeds on 2 cores.
    #[value(name = "15m")]
    Quarter,
    /// About an hour for 3 seeds on 2 cores (the default; 44 minutes on a shared 2-core AVX2
    /// machine, BENCHMARKS.md).
    #[value(name = "1h")]
    Hour,
    /// About four hours for 3 seeds on 2 cores.
    #[value(name = "4h")]
    FourHours,
}

/// Sizes and steps of one experiment.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Plan {
    /// Image and training height.
    pub height: usize,
    /// Image and training width.
    pub width: usize,
    /// Channel multiplier of all networks.
    pub width_multiplier: f64,
    /// Training drives and frames per drive.
    pub train_drives: usize,
    /// Frames per training drive.
    pub train_frames: usize,
    /// Frames of the held-out test drive.
    pub test_frames: usize,
    /// Batch size of every run.
    pub batch_size: usize,
    /// Adam learning rate (constant).
    pub learning_rate: f64,
    /// Steps of the Monodepth2 baseline (= TC-Depth's teacher).
    pub baseline_steps: u64,
    /// Steps of TC-Depth (and of the baseline's continuation).
    pub steps: u64,
    /// `disp_to_depth` min_depth of the baseline (see `tcdepth demo --help`).
    pub baseline_min_depth: f64,
    /// `disp_to_depth` min_depth of the TC-Depth rows (the reference's 0.1: its reference
    /// decoder's disparity bins end at 1/0.1).
    #[serde(default = "reference_min_depth")]
    pub min_depth: f64,
    /// Factor on the baseline pose decoder's initial output layer.
    pub pose_init_scale: f64,
    /// Axis-angle → rotation of every run: `smooth` has a rotation gradient at the zero start.
    pub pose_rotation: PoseRotation,
    /// The TCM's ground-truth track threshold in metres (the paper's 0.3 for driving scenes).
    #[serde(default = "paper_track_threshold")]
    pub track_threshold: f64,
}

fn paper_track_threshold() -> f64 {
    0.3
}

fn reference_min_depth() -> f64 {
    TrainOptions::default().min_depth
}

impl Budget {
    /// The plan of a budget. Step counts come from the measured step times at 64×192, width
    /// ×0.25, batch 2 on a 2-core AVX2 machine (BENCHMARKS.md): ≈ 0.22 s per baseline step and
    /// ≈ 0.87 s per TC-Depth step.
    pub fn plan(self) -> Plan {
        let (baseline_steps, steps, train_drives, train_frames) = match self {
            Budget::Quarter => (400, 200, 1, 80),
            Budget::Hour => (1000, 700, 2, 80),
            Budget::FourHours => (3000, 2500, 3, 120),
        };
        Plan {
            height: 64,
            width: 192,
            width_multiplier: 0.25,
            train_drives,
            train_frames,
            test_frames: 60,
            batch_size: 2,
            learning_rate: 2e-4,
            baseline_steps,
            steps,
            baseline_min_depth: 0.01,
            min_depth: reference_min_depth(),
            pose_init_scale: 0.0,
            pose_rotation: PoseRotation::Smooth,
            track_threshold: paper_track_threshold(),
        }
    }
}

/// `tcdepth reproduce`: Monodepth2 against TC-Depth (and the ablation rows) over several seeds.
#[derive(Args, Debug, Clone)]
#[command(after_help = EXAMPLES)]
pub struct ReproduceArgs {
    /// Report folder (the data and runs go inside it).
    #[arg(long, default_value = "tcdepth_reproduce")]
    pub out: PathBuf,
    /// Size of the experiment.
    #[arg(long, value_enum, default_value_t = Budget::Hour)]
    pub budget: Budget,
    /// Number of seeds (--first-seed, +1, …): every model is trained once per seed.
    #[arg(long, default_value_t = 3)]
    pub seeds: u64,
    /// The first seed.
    #[arg(long, default_value_t = 0)]
    pub first_seed: u64,
    /// Train on this `tcdepth synth` root (its train split) instead of rendering drives; the
    /// held-out test drive is still rendered at the plan's size. With --test-data: a folder data
    /// set (the training frames).
    #[arg(long, value_name = "DIR")]
    pub data: Option<PathBuf>,
    /// Evaluate on this folder data set instead of a rendered drive (`images/`,
    /// `intrinsics.txt`, `poses.txt` and `depth/`: see the README's own-video section); --data is
    /// then a folder data set too, e.g. two frame ranges of one video (`tcdepth visp-to-folder
    /// --first/--last`).
    #[arg(long, value_name = "DIR", requires = "data")]
    pub test_data: Option<PathBuf>,
    /// Training and evaluation height, a multiple of 32 [default: the budget's 64; with
    /// --test-data: the frames' aspect at the budget's pixel count, e.g. 96×128 for 4:3].
    #[arg(long)]
    pub height: Option<usize>,
    /// Training and evaluation width, a multiple of 32 [default: the budget's 192, or as --height].
    #[arg(long)]
    pub width: Option<usize>,
    /// `disp_to_depth` min_depth of every run, baseline and TC-Depth [default: 0.01 for the
    /// baseline, whose fresh pose network moves by millimetres, and the reference's 0.1 for
    /// TC-Depth]. With --true-poses the depth is metric and must start near the scene's scale
    /// (a fresh network starts at 2·min_depth): e.g. 1 for driving.
    #[arg(long, value_name = "METRES")]
    pub min_depth: Option<f64>,
    /// The TCM's ground-truth track threshold in metres [default: 0.3, the paper's, for driving
    /// scenes; a scene a metre deep wants a few centimetres].
    #[arg(long, value_name = "METRES")]
    pub track_threshold: Option<f64>,
    /// Continue a stopped run in --out (finished runs are kept).
    #[arg(long)]
    pub resume: bool,
    /// Override the plan's TC-Depth steps.
    #[arg(long)]
    pub steps: Option<u64>,
    /// Override the plan's baseline steps.
    #[arg(long)]
    pub baseline_steps: Option<u64>,
    /// Skip the equal-compute baseline continuation (faster).
    #[arg(long)]
    pub no_control: bool,
    /// Also train the paper's ablation rows (spec §8.3): TC-Depth without attention, with only
    /// spatial or only temporal attention, without the geometric loss, with the M_min mask,
    /// without the motion-consistency loss — six more TC-Depth runs per seed.
    #[arg(long)]
    pub ablation: bool,
    /// Train every run with the true camera poses instead of the pose network (a drive's
    /// KITTI-odometry copy, or a folder's poses.txt; `--pose-source ground-truth`): tells whether
    /// the predicted poses are what holds the networks back. The depth is then metric: give
    /// --min-depth at the scene's scale with it (1 for the synthetic drives, README).
    #[arg(long)]
    pub true_poses: bool,
    /// A whole plan instead of the budget's (library use, e.g. toy sizes in tests).
    #[arg(skip)]
    pub custom_plan: Option<Plan>,
}

/// One trained (or reference) model's numbers on one seed.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct SeedResult {
    /// The seed.
    pub seed: u64,
    /// Optimiser steps the model has seen (the baseline's included for TC-Depth's warm start:
    /// no).
    pub steps: u64,
    /// Seconds of training of this run (0 for reference rows).
    pub train_seconds: f64,
    /// Eigen abs_rel (median-scaled), mean over the test frames.
    pub abs_rel: f64,
    /// Eigen δ < 1.25.
    pub a1: f64,
    /// TCM (mean AbsErr, metres) per k under the joint protocol, keys "3", "5", "7".
    pub tcm: BTreeMap<String, f64>,
    /// Scale-free TCM (mean RelErr) per k under the joint protocol.
    pub tcm_rel: BTreeMap<String, f64>,
    /// k = 3 TCM under the per-frame protocol.
    pub tcm3_per_frame: f64,
    /// k = 3 TCM (joint) of every snippet along the test drive, in frame order.
    pub tcm3_per_snippet: Vec<f64>,
}

/// Mean and sample standard deviation over seeds.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct MeanSd {
    /// Arithmetic mean.
    pub mean: f64,
    /// Sample standard deviation (n − 1; 0 for one seed).
    pub sd: f64,
}

impl MeanSd {
    fn of(v: &[f64]) -> MeanSd {
        let n = v.len() as f64;
        let mean = v.iter().sum::<f64>() / n;
        let sd = if v.len() > 1 {
            (v.iter().map(|x| (x - mean) * (x - mean)).sum::<f64>() / (n - 1.0)).sqrt()
        } else {
            0.0
        };
        MeanSd { mean, sd }
    }
}

/// One row of the results table.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ModelResults {
    /// Row name.
    pub name: String,
    /// Short name for plots.
    pub label: String,
    /// `monodepth2`, `tcdepth` or `reference`.
    pub kind: String,
    /// The training switches (the run's `options.json` without paths), null for references.
    pub switches: serde_json::Value,
    /// Seeds evaluated so far.
    pub seeds: Vec<u64>,
    /// Per seed.
    pub runs: Vec<SeedResult>,
    /// Over seeds: abs_rel, a1, tcm3, tcm5, tcm7, tcm3_rel, tcm3_per_frame.
    pub summary: BTreeMap<String, MeanSd>,
}

/// `results.json`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Results {
    /// tcdepth version.
    pub version: String,
    /// The budget preset.
    pub budget: Budget,
    /// Sizes and steps.
    pub plan: Plan,
    /// The TCM protocol of the `tcm` fields.
    pub protocol: String,
    /// How the metrics were computed.
    pub evaluation: String,
    /// False while seeds or models are missing.
    pub complete: bool,
    /// One entry per row.
    pub models: Vec<ModelResults>,
}

/// The paper's ablation rows (spec §8.3): TC-Depth with one part switched off.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Ablation {
    Full,
    NoAttention,
    SpatialOnly,
    TemporalOnly,
    NoGeometric,
    MinMask,
    NoMotion,
}

impl Ablation {
    const ROWS: [Ablation; 6] = [
        Ablation::NoAttention,
        Ablation::SpatialOnly,
        Ablation::TemporalOnly,
        Ablation::NoGeometric,
        Ablation::MinMask,
        Ablation::NoMotion,
    ];

    fn what(self) -> &'static str {
        match self {
            Ablation::Full => "",
            Ablation::NoAttention => "no attention",
            Ablation::SpatialOnly => "spatial attention only",
            Ablation::TemporalOnly => "temporal attention only",
            Ablation::NoGeometric => "no geometric loss",
            Ablation::MinMask => "geometric loss with M_min",
            Ablation::NoMotion => "no motion-consistency loss",
        }
    }

    fn tag(self) -> &'static str {
        match self {
            Ablation::Full => "",
            Ablation::NoAttention => "_noatt",
            Ablation::SpatialOnly => "_spatial",
            Ablation::TemporalOnly => "_temporal",
            Ablation::NoGeometric => "_nogeo",
            Ablation::MinMask => "_minmask",
            Ablation::NoMotion => "_nomotion",
        }
    }

    fn apply(self, o: &mut TrainOptions) {
        match self {
            Ablation::Full => {}
            Ablation::NoAttention => o.attention = Attention::None,
            Ablation::SpatialOnly => o.attention = Attention::Spatial,
            Ablation::TemporalOnly => o.attention = Attention::Temporal,
            Ablation::NoGeometric => o.geometric_loss = Switch::Off,
            Ablation::MinMask => o.geometric_mask = GeometricMask::Min,
            Ablation::NoMotion => o.motion_loss = Switch::Off,
        }
    }
}

/// What `reproduce` evaluates on: the held-out drive it renders (its root), or the folder data
/// set of --test-data.
enum TestSet<'a> {
    Rendered(PathBuf),
    Folder(&'a Path),
}

impl TestSet<'_> {
    /// The Eigen ground truth, the set's name and the TCM targets, for the report.
    fn description(&self) -> (&'static str, &'static str, &'static str) {
        match self {
            TestSet::Folder(_) => (
                "the depth/ maps of every interior frame of the test folder, no crop",
                "the test folder",
                "the folder's ground-truth depth and poses",
            ),
            TestSet::Rendered(_) => (
                "the simulated LiDAR of every interior frame of the held-out drive, Garg crop",
                "the held-out drive",
                "dense rendered ground-truth depth, true poses",
            ),
        }
    }
}

/// Rows evaluated on the held-out drive.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Row {
    Constant,
    Baseline,
    Control,
    TcDepth(Ablation),
}

/// How a row is named in tables and plot labels, and its model kind.
struct RowNames {
    name: String,
    label: String,
    kind: &'static str,
}

impl Row {
    fn names(self, plan: &Plan) -> RowNames {
        let (b, s) = (plan.baseline_steps, plan.steps);
        let (name, label, kind) = match self {
            Row::Constant => (
                "constant depth (reference)".into(),
                "constant depth".into(),
                "reference",
            ),
            Row::Baseline => (
                format!("Monodepth2 ({b} steps)"),
                format!("MD2 {b}"),
                "monodepth2",
            ),
            Row::Control => (
                format!("Monodepth2 ({} steps, equal compute)", b + s),
                format!("MD2 {} (eq.)", b + s),
                "monodepth2",
            ),
            Row::TcDepth(Ablation::Full) => (
                format!("TC-Depth ({s} steps, from the {b}-step baseline)"),
                format!("TC-Depth {s}"),
                "tcdepth",
            ),
            Row::TcDepth(a) => (
                format!("TC-Depth, {} ({s} steps)", a.what()),
                format!("TC {}", a.what()),
                "tcdepth-ablation",
            ),
        };
        RowNames { name, label, kind }
    }

    /// The row's name in file names.
    fn tag(self) -> String {
        match self {
            Row::Constant => "constant".into(),
            Row::Baseline => "monodepth2".into(),
            Row::Control => "monodepth2_long".into(),
            Row::TcDepth(a) => format!("tcdepth{}", a.tag()),
        }
    }
}

/// The folder of the rendered held-out drive.
const TEST_DIR: &str = "data/test";
/// Seed of the held-out worlds (none of them is a training world).
const TEST_SEED: u64 = 1_000_003;

impl ReproduceArgs {
    /// The effective plan (budget with the step overrides).
    pub fn plan(&self) -> Plan {
        let mut p = self
            .custom_plan
            .clone()
            .unwrap_or_else(|| self.budget.plan());
        if let Some(s) = self.steps {
            p.steps = s;
        }
        if let Some(s) = self.baseline_steps {
            p.baseline_steps = s;
        }
        if let Some(h) = self.height {
            p.height = h;
        }
        if let Some(w) = self.width {
            p.width = w;
        }
        if let Some(t) = self.track_threshold {
            p.track_threshold = t;
        }
        if let Some(m) = self.min_depth {
            p.baseline_min_depth = m;
            p.min_depth = m;
        }
        p
    }

    /// The plan of this run: [`ReproduceArgs::plan`], and with --test-data the folders' frame
    /// counts and, unless given, a size of the frames' aspect.
    fn effective_plan(&self) -> Result<Plan> {
        let mut p = self.plan();
        if let (Some(train), Some(test)) = (&self.data, &self.test_data) {
            let tr = FolderDataset::open(train, false)
                .map_err(|e| Error::Data(format!("--data: {e}")))?;
            let te = FolderDataset::open(test, false)
                .map_err(|e| Error::Data(format!("--test-data: {e}")))?;
            if te.poses.is_none() || te.depth.is_none() {
                return Err(Error::Data(format!(
                    "--test-data {}: the evaluation needs poses.txt and depth/ (true poses and depth)",
                    test.display()
                )));
            }
            p.train_drives = 1;
            p.train_frames = tr.frames.len();
            p.test_frames = te.frames.len();
            if self.height.is_none() && self.width.is_none() {
                (p.height, p.width) = size_of_aspect(p.height * p.width, te.size);
            }
        }
        for (name, v) in [("--height", p.height), ("--width", p.width)] {
            if v == 0 || v % 32 != 0 {
                return Err(Error::Config(format!(
                    "{name} {v}: must be a positive multiple of 32"
                )));
            }
        }
        if !(p.min_depth > 0.0 && p.min_depth < 100.0 && p.baseline_min_depth > 0.0) {
            return Err(Error::Config(format!(
                "--min-depth {}: must be in (0, 100) m (the depth range ends at 100 m)",
                p.min_depth.min(p.baseline_min_depth)
            )));
        }
        if !(p.track_threshold > 0.0 && p.track_threshold.is_finite()) {
            return Err(Error::Config(format!(
                "--track-threshold {}: must be a positive number of metres",
                p.track_threshold
            )));
        }
        Ok(p)
    }

    fn rows(&self) -> Vec<Row> {
        let mut r = vec![Row::Constant, Row::Baseline];
        if !self.no_control {
            r.push(Row::Control);
        }
        r.push(Row::TcDepth(Ablation::Full));
        if self.ablation {
            r.extend(Ablation::ROWS.map(Row::TcDepth));
        }
        r
    }

    /// What the models are evaluated on.
    fn test_set(&self) -> TestSet<'_> {
        match &self.test_data {
            Some(dir) => TestSet::Folder(dir),
            None => TestSet::Rendered(self.out.join(TEST_DIR)),
        }
    }

    fn train_root(&self) -> PathBuf {
        self.data
            .clone()
            .unwrap_or_else(|| self.out.join("data/train"))
    }

    /// The run folder of the Monodepth2 baseline of `seed`.
    pub fn baseline_run(&self, seed: u64) -> PathBuf {
        self.run_dir(Row::Baseline, seed)
    }

    /// The run folder of TC-Depth of `seed`.
    pub fn tcdepth_run(&self, seed: u64) -> PathBuf {
        self.run_dir(Row::TcDepth(Ablation::Full), seed)
    }

    /// The rendered held-out test root (a `tcdepth synth` root with one drive).
    pub fn test_root(&self) -> PathBuf {
        self.out.join(TEST_DIR)
    }

    fn run_dir(&self, row: Row, seed: u64) -> PathBuf {
        self.out.join(format!("runs/{}_seed{seed}", row.tag()))
    }

    fn train_options(&self, plan: &Plan, row: Row, seed: u64) -> TrainOptions {
        let (model, steps, min_depth) = match row {
            Row::Baseline => (
                ModelKind::Monodepth2,
                plan.baseline_steps,
                plan.baseline_min_depth,
            ),
            Row::Control => (
                ModelKind::Monodepth2,
                plan.baseline_steps + plan.steps,
                plan.baseline_min_depth,
            ),
            _ => (ModelKind::TcDepth, plan.steps, plan.min_depth),
        };
        let mut o = TrainOptions {
            model,
            data: self.train_root(),
            out: self.run_dir(row, seed),
            height: plan.height,
            width: plan.width,
            batch_size: plan.batch_size,
            epochs: 1_000_000,
            max_steps: Some(steps),
            learning_rate: plan.learning_rate,
            width_multiplier: plan.width_multiplier,
            seed,
            validate: false,
            min_depth,
            pose_init_scale: plan.pose_init_scale,
            // The reference's milestones are epochs of a 30-epoch schedule; these runs are a
            // handful of epochs, so the rate stays constant.
            lr_milestones: Vec::new(),
            checkpoint_every: 100,
            pose_rotation: plan.pose_rotation,
            ..TrainOptions::default()
        };
        if let Row::TcDepth(a) = row {
            a.apply(&mut o);
        }
        if row == Row::Baseline {
            // Every TC-Depth row's teacher, epoch e for its epoch e: all of its epochs are kept.
            o.keep_epochs = 0;
        }
        let rendered = matches!(self.test_set(), TestSet::Rendered(_));
        if !rendered {
            o.dataset = DatasetKind::Folder;
        }
        if self.true_poses {
            if rendered {
                o.dataset = DatasetKind::KittiOdom;
                o.data = self.train_root().join("odometry");
            }
            o.pose_source = PoseSource::GroundTruth;
        }
        o
    }

    /// Renders the data sets that are not there yet.
    fn render(&self, plan: &Plan) -> Result<()> {
        if let TestSet::Folder(_) = self.test_set() {
            return Ok(());
        }
        if self.data.is_none() {
            let root = self.train_root();
            if !root.join("splits/synth/train_files.txt").is_file() {
                eprintln!(
                    "rendering {} training drive(s) of {} frames …",
                    plan.train_drives, plan.train_frames
                );
                generate(&SynthOptions {
                    out: root,
                    width: plan.width,
                    height: plan.height,
                    frames: plan.train_frames,
                    drives: plan.train_drives,
                    seed: 0,
                    ..SynthOptions::default()
                })?;
            }
        }
        let test = self.out.join(TEST_DIR);
        let all = test.join("splits/synth/all_files.txt");
        if !all.is_file() {
            eprintln!(
                "rendering the held-out test drive ({} frames) …",
                plan.test_frames
            );
            generate(&SynthOptions {
                out: test.clone(),
                width: plan.width,
                height: plan.height,
                frames: plan.test_frames,
                drives: 1,
                seed: TEST_SEED,
                ..SynthOptions::default()
            })?;
            let folder = drive_folder(1);
            let lines: String = (1..plan.test_frames - 1)
                .map(|i| format!("{folder} {i} l\n"))
                .collect();
            write_text(&all, &lines)?;
        }
        Ok(())
    }

    /// Trains one run unless it finished before; returns its training seconds.
    fn train_row(&self, plan: &Plan, row: Row, seed: u64) -> Result<f64> {
        let dir = self.run_dir(row, seed);
        let done = dir.join("done.json");
        if done.is_file() {
            let text = std::fs::read_to_string(&done).map_err(|e| Error::io(&done, e))?;
            let v: serde_json::Value = serde_json::from_str(&text)
                .map_err(|e| Error::Data(format!("{}: {e}", done.display())))?;
            return Ok(v["train_seconds"].as_f64().unwrap_or(0.0));
        }
        let mut opts = self.train_options(plan, row, seed);
        let ckpt = crate::train::trainer::checkpoint_path(&dir);
        let mut resume = ckpt.is_file();
        match row {
            Row::TcDepth(_) => {
                // The teacher is the finished baseline at every epoch, and its pose network
                // starts TC-Depth's.
                let base = self.run_dir(Row::Baseline, seed);
                let last = last_weights(&base)?;
                let teacher = dir.join("teacher");
                let t0 = teacher.join("weights_0");
                std::fs::create_dir_all(&t0).map_err(|e| Error::io(&t0, e))?;
                for c in ["teacher_encoder", "teacher_depth"] {
                    let f = format!("{c}.safetensors");
                    copy(&last.join(&f), &t0.join(&f))?;
                }
                opts.teacher = Some(teacher);
                opts.init_pose = Some(last);
            }
            Row::Control if !resume => {
                // Continues the finished baseline: same weights, Adam state and data order.
                let base = self.run_dir(Row::Baseline, seed);
                std::fs::create_dir_all(&dir).map_err(|e| Error::io(&dir, e))?;
                copy(&crate::train::trainer::checkpoint_path(&base), &ckpt)?;
                copy(&base.join("log.csv"), &dir.join("log.csv"))?;
                resume = true;
            }
            _ => {}
        }
        let t0 = Instant::now();
        train(&opts, resume)?;
        let secs = t0.elapsed().as_secs_f64();
        write_text(
            &done,
            &serde_json::json!({ "train_seconds": secs, "steps": opts.max_steps }).to_string(),
        )?;
        Ok(secs)
    }

    /// Eigen + TCM of one model on the held-out drive.
    fn evaluate(&self, plan: &Plan, model: Option<&Predictor>) -> Result<SeedResult> {
        let (all, garg_crop, tcm_dataset, tcm_root): (Box<dyn Dataset>, _, _, _) =
            match self.test_set() {
                TestSet::Folder(dir) => (
                    Box::new(FolderDataset::open(dir, false)?),
                    false,
                    TcmDataset::Folder,
                    dir.to_path_buf(),
                ),
                TestSet::Rendered(test) => (
                    Box::new(KittiRaw::open(
                        &test,
                        &test.join("splits/synth/all_files.txt"),
                    )?),
                    true,
                    TcmDataset::Synth,
                    test,
                ),
            };
        let all = all.as_ref();
        let (mut gts, mut preds) = (Vec::new(), Vec::new());
        let gt_of = |i: usize, batch: &Batch| {
            batch
                .depth_gt
                .first()
                .cloned()
                .flatten()
                .ok_or_else(|| Error::Data(format!("test frame {i} has no ground truth")))
        };
        let nets_for_eigen = model.map(|p| (&p.nets, p.options.min_depth, p.options.max_depth));
        match nets_for_eigen {
            Some((nets, lo, hi)) => {
                predict_dataset(
                    nets,
                    all,
                    (plan.height, plan.width),
                    true,
                    None,
                    |b, batch, d| {
                        gts.push(gt_of(b, batch)?);
                        // evaluate_eigen takes scaled disparities.
                        preds.push(crate::metrics::disp_to_depth(&d, lo, hi).0);
                        Ok(())
                    },
                )?;
            }
            None => {
                // The constant reference: one depth everywhere, against the same ground truth.
                let lopts = LoaderOptions {
                    height: plan.height,
                    width: plan.width,
                    load_depth: true,
                    ..LoaderOptions::eval()
                };
                let order: Vec<usize> = (0..all.len()).collect();
                for i in 0..all.len() {
                    let batch = make_batch(all, &order, i, &lopts, 0)?;
                    gts.push(gt_of(i, &batch)?);
                    preds.push(Tensor::full(&[plan.height, plan.width], 1.0));
                }
            }
        }
        let eigen = evaluate_eigen(
            &gts,
            &preds,
            &EigenOptions {
                garg_crop,
                ..EigenOptions::default()
            },
        )?;
        let tcm_args = |k: Vec<usize>, protocol| TcmArgs {
            dataset: tcm_dataset,
            data_path: tcm_root.clone(),
            sequence: "00".into(),
            pred: None,
            checkpoint: None,
            pred_kind: PredKind::Depth,
            k,
            frames: None,
            stride: 1,
            target_depth: TargetDepth::Dense,
            densify_radius: None,
            garg_crop: CropMode::Off,
            max_depth: 50.0,
            protocol: Some(protocol),
            track_threshold: plan.track_threshold,
            json: None,
        };
        let which = || match model {
            Some(p) => TcmModel::Predictor(p),
            None => TcmModel::ConstantDepth,
        };
        let joint = tcm_args(vec![3, 5, 7], TcmProtocol::Joint).run_with(which())?;
        // All k again so that both protocols are scored on the same targets.
        let per_frame = tcm_args(vec![3, 5, 7], TcmProtocol::PerFrame).run_with(which())?;
        let mut tcm = BTreeMap::new();
        let mut tcm_rel = BTreeMap::new();
        for r in &joint.reports {
            tcm.insert(r.k.to_string(), r.abs);
            tcm_rel.insert(r.k.to_string(), r.rel_abs);
        }
        // The 3-frame snippets of the joint run are the k = 3 report's, in target order.
        let tcm3_per_snippet = joint
            .reports
            .iter()
            .find(|r| r.k == 3)
            .map(|r| r.per_snippet().into_iter().map(|s| s.1).collect())
            .unwrap_or_default();
        Ok(SeedResult {
            seed: 0,
            steps: 0,
            train_seconds: 0.0,
            abs_rel: eigen.mean.abs_rel,
            a1: eigen.mean.a1,
            tcm,
            tcm_rel,
            tcm3_per_frame: per_frame
                .reports
                .iter()
                .find(|r| r.k == 3)
                .map_or(f64::NAN, |r| r.abs),
            tcm3_per_snippet,
        })
    }

    /// Runs (or continues) the experiment.
    ///
    /// # Errors
    /// An existing report without `--resume`, and any stage's error naming the file or value.
    pub fn run(&self) -> Result<Results> {
        if self.seeds == 0 {
            return Err(Error::Config("--seeds must be at least 1".into()));
        }
        let plan = self.effective_plan()?;
        if plan.steps == 0 || plan.baseline_steps == 0 {
            return Err(Error::Config(
                "--steps and --baseline-steps must be at least 1".into(),
            ));
        }
        let results_path = self.out.join("results.json");
        let plan_path = self.out.join("plan.json");
        if plan_path.is_file() {
            if !self.resume {
                return Err(Error::Config(format!(
                    "{}: a report is already there; continue it with --resume or choose another --out",
                    self.out.display()
                )));
            }
            let text = std::fs::read_to_string(&plan_path).map_err(|e| Error::io(&plan_path, e))?;
            let old: Plan = serde_json::from_str(&text)
                .map_err(|e| Error::Data(format!("{}: {e}", plan_path.display())))?;
            if old != plan {
                return Err(Error::Config(format!(
                    "{}: --resume with another plan (was {old:?}, now {plan:?}); use the same --budget and step options",
                    plan_path.display()
                )));
            }
        }
        if let Some(d) = &self.data
            && matches!(self.test_set(), TestSet::Rendered(_))
            && !d.join("splits/synth/train_files.txt").is_file()
        {
            return Err(Error::Data(format!(
                "--data {}: no splits/synth/train_files.txt (a `tcdepth synth` root)",
                d.display()
            )));
        }
        std::fs::create_dir_all(&self.out).map_err(|e| Error::io(&self.out, e))?;
        write_text(
            &plan_path,
            &serde_json::to_string_pretty(&plan).map_err(|e| Error::Config(e.to_string()))?,
        )?;
        let started = Instant::now();
        self.render(&plan)?;

        let rows = self.rows();
        let mut results = Results {
            version: env!("CARGO_PKG_VERSION").into(),
            budget: self.budget,
            plan: plan.clone(),
            protocol: TcmProtocol::Joint.describe().into(),
            evaluation: self.evaluation(&plan),
            complete: false,
            models: rows
                .iter()
                .map(|&r| r.names(&plan))
                .map(|n| ModelResults {
                    name: n.name,
                    label: n.label,
                    kind: n.kind.into(),
                    switches: serde_json::Value::Null,
                    seeds: Vec::new(),
                    runs: Vec::new(),
                    summary: BTreeMap::new(),
                })
                .collect(),
        };
        // Seconds per optimiser step of each model kind, measured as runs finish (a TC-Depth step
        // costs about 4 baseline steps until measured).
        let mut rate: BTreeMap<&str, f64> = BTreeMap::new();
        let steps_of = |row: Row| -> f64 {
            match row {
                Row::Constant => 0.0,
                Row::Baseline => plan.baseline_steps as f64,
                Row::Control | Row::TcDepth(_) => plan.steps as f64,
            }
        };
        let n_stages = rows.len() as u64 * self.seeds;
        let mut stage = 0u64;
        let last_seed = self.first_seed.checked_add(self.seeds - 1).ok_or_else(|| {
            Error::Config(format!(
                "--first-seed {} + --seeds {} overflows",
                self.first_seed, self.seeds
            ))
        })?;
        for (si, seed) in (self.first_seed..=last_seed).enumerate() {
            for &row in &rows {
                stage += 1;
                let left: Option<f64> = rate.get("monodepth2").map(|&md2| {
                    let tc = rate.get("tcdepth").copied().unwrap_or(4.0 * md2);
                    let per_seed = |r: Row| {
                        steps_of(r)
                            * if matches!(r, Row::TcDepth(_)) {
                                tc
                            } else {
                                md2
                            }
                    };
                    let this_seed: f64 = rows
                        .iter()
                        .skip_while(|&&r| r != row)
                        .map(|&r| per_seed(r))
                        .sum();
                    let all_rows: f64 = rows.iter().map(|&r| per_seed(r)).sum();
                    this_seed + all_rows * (self.seeds - si as u64 - 1) as f64
                });
                let eta = left
                    .map(|s| format!(", about {} left", minutes(s)))
                    .unwrap_or_default();
                eprintln!(
                    "[{stage}/{n_stages}] seed {seed}: {} (elapsed {}{eta})",
                    row.names(&plan).name,
                    minutes(started.elapsed().as_secs_f64())
                );
                let eval_file = self
                    .out
                    .join(format!("runs/eval_{}_seed{seed}.json", row.tag()));
                let r = if self.resume && eval_file.is_file() {
                    let text = std::fs::read_to_string(&eval_file)
                        .map_err(|e| Error::io(&eval_file, e))?;
                    serde_json::from_str(&text)
                        .map_err(|e| Error::Data(format!("{}: {e}", eval_file.display())))?
                } else {
                    let mut r = if row == Row::Constant {
                        self.evaluate(&plan, None)?
                    } else {
                        let secs = self.train_row(&plan, row, seed)?;
                        let (nets, options) = open_networks(&self.run_dir(row, seed))?;
                        let p = Predictor::new(nets, options.inference());
                        let mut r = self.evaluate(&plan, Some(&p))?;
                        r.train_seconds = secs;
                        r.steps = options.max_steps.unwrap_or(0);
                        r
                    };
                    r.seed = seed;
                    write_text(
                        &eval_file,
                        &serde_json::to_string_pretty(&r)
                            .map_err(|e| Error::Config(e.to_string()))?,
                    )?;
                    r
                };
                if steps_of(row) > 0.0 && r.train_seconds > 0.0 {
                    rate.insert(row.names(&plan).kind, r.train_seconds / steps_of(row));
                }
                let m = results
                    .models
                    .iter_mut()
                    .find(|m| m.name == row.names(&plan).name)
                    .expect("every row has an entry");
                if row != Row::Constant && m.switches.is_null() {
                    m.switches = switches(&self.run_dir(row, seed))?;
                }
                if !m.seeds.contains(&seed) {
                    m.seeds.push(seed);
                    m.runs.push(r);
                }
                m.summary = summarise(&m.runs);
                results.complete = stage == n_stages;
                self.write_plots(&results)?;
                self.write_report(&results, started.elapsed().as_secs_f64())?;
                write_text(
                    &results_path,
                    &serde_json::to_string_pretty(&results)
                        .map_err(|e| Error::Config(e.to_string()))?,
                )?;
            }
        }
        Ok(results)
    }

    /// `tcm.png` (TCM per k, mean ± sd over seeds), `abs_rel.png` and `tcm_along_drive.png`
    /// (k = 3 TCM of every snippet of the held-out drive, first seed).
    fn write_plots(&self, res: &Results) -> Result<()> {
        let done: Vec<&ModelResults> = res.models.iter().filter(|m| !m.runs.is_empty()).collect();
        let n = done.iter().map(|m| m.runs.len()).max().unwrap_or(0);
        let sd = |v: &MeanSd, m: &ModelResults| if m.runs.len() > 1 { v.sd } else { f64::NAN };
        // Indoor scenes' errors are millimetres: plotted in mm so that labels stay short.
        let max_tcm = done
            .iter()
            .flat_map(|m| ["tcm3", "tcm5", "tcm7"].map(|k| m.summary.get(k).map(|v| v.mean)))
            .flatten()
            .fold(0.0f64, f64::max);
        let (unit, per_m) = if max_tcm < 0.1 {
            ("mm", 1000.0)
        } else {
            ("m", 1.0)
        };
        let mut tcm = BarPlot::new(&format!(
            "TCM, joint protocol (mean ± sd over {n} seed{})",
            if n == 1 { "" } else { "s" }
        ))
        .y_label(&format!("TCM ({unit}), lower is more consistent"));
        for k in ["3", "5", "7"] {
            let bars: Vec<(&str, f64, f64)> = done
                .iter()
                .filter_map(|m| {
                    let v = m.summary.get(&format!("tcm{k}"))?;
                    Some((m.label.as_str(), v.mean * per_m, sd(v, m) * per_m))
                })
                .collect();
            tcm = tcm.group(&format!("k = {k}"), &bars);
        }
        tcm.save(&self.out.join("tcm.png"))?;
        let bars: Vec<(&str, f64, f64)> = done
            .iter()
            .filter(|m| m.kind != "reference")
            .filter_map(|m| {
                let v = m.summary.get("abs_rel")?;
                Some((m.label.as_str(), v.mean, sd(v, m)))
            })
            .collect();
        let mut acc = BarPlot::new(&format!("abs_rel on {} (mean ± sd)", self.held_out()))
            .y_label("abs_rel, lower is better");
        if !bars.is_empty() {
            acc = acc.group("Eigen abs_rel", &bars);
        }
        if let Some(c) = done.iter().find(|m| m.kind == "reference")
            && let Some(v) = c.summary.get("abs_rel")
        {
            acc = acc.reference_line("constant depth", v.mean);
        }
        if !bars.is_empty() {
            acc.save(&self.out.join("abs_rel.png"))?;
        }
        let mut line = LinePlot::new(&format!("k = 3 TCM along {}, first seed", self.held_out()))
            .x_label("target frame")
            .y_label(&format!("TCM ({unit}), joint protocol"));
        let half = 3;
        for m in &done {
            let ys: Vec<f64> = m.runs[0]
                .tcm3_per_snippet
                .iter()
                .map(|y| y * per_m)
                .collect();
            let xs: Vec<f64> = (0..ys.len()).map(|i| (i + half) as f64).collect();
            line = line.series(&m.label, &xs, &ys);
        }
        line.save(&self.out.join("tcm_along_drive.png"))
    }

    /// What the models are evaluated on, for titles.
    fn held_out(&self) -> &'static str {
        self.test_set().description().1
    }

    /// What was trained on and evaluated on, for the report's first line.
    fn data_sentence(&self, p: &Plan) -> String {
        match (&self.data, &self.test_data) {
            (Some(train), Some(test)) => format!(
                "training frames from the folder `{}` ({} frames), evaluated on the folder `{}` ({} frames)",
                train.display(),
                p.train_frames,
                test.display(),
                p.test_frames
            ),
            _ => format!(
                "{} training drive(s) × {} frames and a held-out drive of {} frames (other worlds)",
                p.train_drives, p.train_frames, p.test_frames
            ),
        }
    }

    /// How the metrics were computed (`results.json`'s `evaluation`, the report's note).
    fn evaluation(&self, p: &Plan) -> String {
        let (gt, crop, target) = self.test_set().description();
        format!(
            "abs_rel and δ<1.25: Eigen metrics with per-image median scaling against {gt} (cap 80 m). TCM: mean absolute track error in metres over k-frame snippets of {crop} ({target}, no crop, {} m track threshold, per-snippet median scaling); rel = the same error divided by the target's ground-truth depth. The constant-depth row predicts one depth everywhere",
            p.track_threshold
        )
    }

    /// `report.md`: the tables in the paper's shape and the verdict.
    fn write_report(&self, res: &Results, elapsed: f64) -> Result<()> {
        let p = &res.plan;
        let mut s = String::new();
        let _ = writeln!(
            s,
            "# tcdepth reproduce — Monodepth2 vs TC-Depth\n\n{}Budget `{}`: {}, {}×{}, width ×{}, batch {}, lr {}; the baseline trains {} steps (min_depth {}, pose output layer ×{}), TC-Depth {} steps from it (min_depth {}).{} Seeds: {}. Elapsed: {}.\n",
            if res.complete {
                ""
            } else {
                "**Partial report: the experiment has not finished.**\n\n"
            },
            budget_name(res.budget),
            self.data_sentence(p),
            p.width,
            p.height,
            p.width_multiplier,
            p.batch_size,
            p.learning_rate,
            p.baseline_steps,
            p.baseline_min_depth,
            p.pose_init_scale,
            p.steps,
            p.min_depth,
            if self.true_poses {
                " Every run warps with the true camera poses (no pose network)."
            } else {
                ""
            },
            self.seeds,
            minutes(elapsed)
        );
        let _ = writeln!(
            s,
            "## Results (mean ± sd over seeds)\n\n| model | seeds | abs_rel ↓ | δ<1.25 ↑ | TCM k=3 ↓ | TCM k=5 ↓ | TCM k=7 ↓ | TCM k=3 rel ↓ | TCM k=3 per-frame ↓ |\n|---|---|---|---|---|---|---|---|---|"
        );
        for m in &res.models {
            let c = |k: &str| {
                m.summary
                    .get(k)
                    .map(|v| format!("{} ± {}", sig4(v.mean), sig4(v.sd)))
                    .unwrap_or_else(|| "–".into())
            };
            let _ = writeln!(
                s,
                "| {} | {} | {} | {} | {} | {} | {} | {} | {} |",
                m.name,
                m.seeds.len(),
                c("abs_rel"),
                c("a1"),
                c("tcm3"),
                c("tcm5"),
                c("tcm7"),
                c("tcm3_rel"),
                c("tcm3_per_frame")
            );
        }
        let _ = writeln!(
            s,
            "\n{}\n\nTCM protocol: {}.\n",
            res.evaluation, res.protocol
        );
        if let Some(v) = verdict(res) {
            let _ = writeln!(s, "## Verdict\n\n{v}\n");
        }
        let _ = writeln!(
            s,
            "## Plots\n\n![TCM per k](tcm.png)\n\n![abs_rel](abs_rel.png)\n\n![TCM along the drive](tcm_along_drive.png)\n"
        );
        write_text(&self.out.join("report.md"), &s)
    }
}

/// TC-Depth against the baseline rows, in words.
fn verdict(res: &Results) -> Option<String> {
    let get = |kind: &str, control: bool| {
        res.models.iter().find(|m| {
            m.kind == kind && m.name.contains("equal compute") == control && !m.runs.is_empty()
        })
    };
    let tc = get("tcdepth", false)?;
    let mut out = String::new();
    for base in [get("monodepth2", false), get("monodepth2", true)]
        .into_iter()
        .flatten()
    {
        let (t3, b3) = (tc.summary.get("tcm3")?.mean, base.summary.get("tcm3")?.mean);
        let (ta, ba) = (
            tc.summary.get("abs_rel")?.mean,
            base.summary.get("abs_rel")?.mean,
        );
        let ratio = t3 / b3;
        let _ = writeln!(
            out,
            "- against {}: TCM (k = 3) ratio {:.3} ({}), abs_rel {} vs {} ({}).",
            base.name,
            ratio,
            if ratio <= 0.7 {
                "TC-Depth ≤ 0.7× — the paper's direction and size"
            } else if ratio < 1.0 {
                "TC-Depth more consistent, but by less than the paper's 0.58×"
            } else {
                "TC-Depth is NOT more consistent here"
            },
            sig4(ta),
            sig4(ba),
            if ta <= ba {
                "equal or better accuracy"
            } else {
                "worse accuracy"
            }
        );
    }
    if let Some(c) = res.models.iter().find(|m| m.kind == "reference")
        && let Some(v) = c.summary.get("tcm3")
    {
        let _ = writeln!(
            out,
            "- constant depth scores TCM (k = 3) {}: a model above it flickers more than a flat wall.",
            sig4(v.mean)
        );
        if let Some(ca) = c.summary.get("abs_rel")
            && tc
                .summary
                .get("abs_rel")
                .is_some_and(|t| t.mean > 0.9 * ca.mean)
        {
            let _ = writeln!(
                out,
                "- TC-Depth is not clearly more accurate than constant depth (abs_rel {} against {}): where the depth's structure is this poor, the TCM measures depth error as much as flicker (README, \"Reproducing the consistency claim\").",
                sig4(tc.summary.get("abs_rel").map_or(f64::NAN, |t| t.mean)),
                sig4(ca.mean)
            );
        }
        if let (Some(ca), Some(base)) = (c.summary.get("abs_rel"), get("monodepth2", false))
            && base
                .summary
                .get("abs_rel")
                .is_some_and(|b| b.mean > ca.mean)
            && base.switches["pose_source"] == "network"
        {
            let _ = writeln!(
                out,
                "- Monodepth2 is less accurate than constant depth: the networks have not learned the scene's depth. On the synthetic drives the diagnosed cause is the pose network trained from scratch, which learns a sideways drift instead of the forward motion (`tcdepth eval-pose` on a training drive shows it); `--true-poses --min-depth 1` trains with the drives' true poses instead (README, \"Reproducing the consistency claim\")."
            );
        }
    }
    Some(out)
}

/// One summarised column: its key in [`ModelResults::summary`] and how a seed gives it.
type Column = (&'static str, fn(&SeedResult) -> Option<f64>);

const COLUMNS: [Column; 7] = [
    ("abs_rel", |r| Some(r.abs_rel)),
    ("a1", |r| Some(r.a1)),
    ("tcm3", |r| r.tcm.get("3").copied()),
    ("tcm5", |r| r.tcm.get("5").copied()),
    ("tcm7", |r| r.tcm.get("7").copied()),
    ("tcm3_rel", |r| r.tcm_rel.get("3").copied()),
    ("tcm3_per_frame", |r| Some(r.tcm3_per_frame)),
];

fn summarise(runs: &[SeedResult]) -> BTreeMap<String, MeanSd> {
    let mut m = BTreeMap::new();
    for (k, f) in COLUMNS {
        let v: Vec<f64> = runs.iter().filter_map(f).collect();
        if v.len() == runs.len() && !v.is_empty() {
            m.insert(k.to_string(), MeanSd::of(&v));
        }
    }
    m
}

/// The run's `options.json` without its paths (the switches a row was trained with).
fn switches(run: &Path) -> Result<serde_json::Value> {
    let p = run.join(crate::train::checkpoint::OPTIONS_FILE);
    let text = std::fs::read_to_string(&p).map_err(|e| Error::io(&p, e))?;
    let mut v: serde_json::Value =
        serde_json::from_str(&text).map_err(|e| Error::Data(format!("{}: {e}", p.display())))?;
    if let Some(o) = v.as_object_mut() {
        for k in ["data", "out", "split_dir", "teacher", "init_pose"] {
            o.remove(k);
        }
    }
    Ok(v)
}

fn budget_name(b: Budget) -> &'static str {
    match b {
        Budget::Quarter => "15m",
        Budget::Hour => "1h",
        Budget::FourHours => "4h",
    }
}

fn minutes(s: f64) -> String {
    if s < 90.0 {
        format!("{s:.0} s")
    } else {
        format!("{:.1} min", s / 60.0)
    }
}

/// The `weights_<e>/` folder of a run with the largest e.
pub(crate) fn last_weights(run: &Path) -> Result<PathBuf> {
    let rd = std::fs::read_dir(run).map_err(|e| Error::io(run, e))?;
    rd.filter_map(|e| {
        let e = e.ok()?;
        let n: usize = e
            .file_name()
            .to_str()?
            .strip_prefix("weights_")?
            .parse()
            .ok()?;
        Some((n, e.path()))
    })
    .max_by_key(|(n, _)| *n)
    .map(|(_, p)| p)
    .ok_or_else(|| Error::Data(format!("{}: no weights_<epoch>/ folder", run.display())))
}

pub(crate) fn copy(from: &Path, to: &Path) -> Result<()> {
    std::fs::copy(from, to)
        .map(|_| ())
        .map_err(|e| Error::io(from, e))
}

/// The size (height, width), multiples of 32, with about `pixels` pixels and the aspect of
/// `(width, height)`.
fn size_of_aspect(pixels: usize, (w, h): (usize, usize)) -> (usize, usize) {
    let aspect = w as f64 / h as f64;
    let exact_h = (pixels as f64 / aspect).sqrt();
    let round32 = |x: f64| ((x / 32.0).round() as usize).max(1) * 32;
    (round32(exact_h), round32(exact_h * aspect))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn mean_and_sample_sd() {
        let m = MeanSd::of(&[1.0, 2.0, 3.0]);
        assert_eq!(m.mean, 2.0);
        assert!((m.sd - 1.0).abs() < 1e-12);
        assert_eq!(MeanSd::of(&[5.0]).sd, 0.0);
    }

    #[test]
    fn rows_get_their_switches() {
        use clap::Parser;
        #[derive(Parser)]
        struct Cli {
            #[command(flatten)]
            r: ReproduceArgs,
        }
        let args = Cli::try_parse_from(["x", "--true-poses", "--ablation"])
            .unwrap()
            .r;
        let plan = args.plan();
        let o = args.train_options(&plan, Row::TcDepth(Ablation::NoGeometric), 2);
        assert_eq!(o.pose_source, PoseSource::GroundTruth);
        assert_eq!(o.dataset, DatasetKind::KittiOdom);
        assert!(o.data.ends_with("data/train/odometry"));
        assert_eq!(o.geometric_loss, Switch::Off);
        assert_eq!(o.pose_rotation, PoseRotation::Smooth);
        assert_eq!((o.seed, o.max_steps), (2, Some(plan.steps)));
        let b = args.train_options(&plan, Row::Control, 0);
        assert_eq!(b.model, ModelKind::Monodepth2);
        assert_eq!(b.max_steps, Some(plan.baseline_steps + plan.steps));
        assert_eq!(args.rows().len(), 4 + 6);
    }

    #[test]
    fn folder_runs_train_on_the_folder() {
        use clap::Parser;
        #[derive(Parser)]
        struct Cli {
            #[command(flatten)]
            r: ReproduceArgs,
        }
        let args = Cli::try_parse_from([
            "x",
            "--data",
            "castle_train",
            "--test-data",
            "castle_test",
            "--true-poses",
            "--track-threshold",
            "0.05",
            "--min-depth",
            "0.2",
        ])
        .unwrap()
        .r;
        let plan = args.plan();
        assert_eq!(plan.track_threshold, 0.05);
        let b = args.train_options(&plan, Row::Baseline, 0);
        assert_eq!(b.min_depth, 0.2, "--min-depth reaches the baseline");
        let o = args.train_options(&plan, Row::TcDepth(Ablation::Full), 0);
        assert_eq!(o.dataset, DatasetKind::Folder);
        assert_eq!(o.data, PathBuf::from("castle_train"));
        assert_eq!(o.pose_source, PoseSource::GroundTruth);
        assert_eq!(o.min_depth, 0.2, "and TC-Depth");
        assert!(
            Cli::try_parse_from(["x", "--test-data", "t"]).is_err(),
            "--test-data needs --data"
        );
    }

    #[test]
    fn sizes_keep_the_aspect_in_multiples_of_32() {
        assert_eq!(size_of_aspect(64 * 192, (640, 480)), (96, 128));
        assert_eq!(size_of_aspect(64 * 192, (1242, 375)), (64, 192));
        assert_eq!(size_of_aspect(64 * 192, (1920, 1080)), (96, 160));
        assert_eq!(size_of_aspect(16, (10, 1000)), (32, 32), "never below 32");
    }

    #[test]
    fn the_verdict_names_the_pose_network_when_the_baseline_is_worse_than_a_flat_wall() {
        let row = |kind: &str, name: &str, abs_rel: f64, tcm3: f64, pose: &str| {
            let mut summary = BTreeMap::new();
            summary.insert(
                "abs_rel".into(),
                MeanSd {
                    mean: abs_rel,
                    sd: 0.0,
                },
            );
            summary.insert(
                "tcm3".into(),
                MeanSd {
                    mean: tcm3,
                    sd: 0.0,
                },
            );
            ModelResults {
                name: name.into(),
                label: name.into(),
                kind: kind.into(),
                switches: serde_json::json!({ "pose_source": pose }),
                seeds: vec![0],
                runs: vec![SeedResult {
                    seed: 0,
                    steps: 1,
                    train_seconds: 0.0,
                    abs_rel,
                    a1: 0.0,
                    tcm: BTreeMap::new(),
                    tcm_rel: BTreeMap::new(),
                    tcm3_per_frame: tcm3,
                    tcm3_per_snippet: Vec::new(),
                }],
                summary,
            }
        };
        let results = |base_abs_rel: f64, pose: &str| Results {
            version: String::new(),
            budget: Budget::Hour,
            plan: Budget::Hour.plan(),
            protocol: String::new(),
            evaluation: String::new(),
            complete: true,
            models: vec![
                row("reference", "constant depth", 0.46, 1.08, "network"),
                row("monodepth2", "Monodepth2", base_abs_rel, 1.0, pose),
                row("tcdepth", "TC-Depth", 0.5, 0.9, pose),
            ],
        };
        let v = verdict(&results(0.6, "network")).unwrap();
        assert!(v.contains("ratio 0.900"), "{v}");
        assert!(v.contains("sideways drift"), "{v}");
        for quiet in [results(0.3, "network"), results(0.6, "ground-truth")] {
            let v = verdict(&quiet).unwrap();
            assert!(!v.contains("sideways drift"), "{v}");
        }
    }

    #[test]
    fn budgets_grow() {
        let (a, b, c) = (
            Budget::Quarter.plan(),
            Budget::Hour.plan(),
            Budget::FourHours.plan(),
        );
        assert!(a.steps < b.steps && b.steps < c.steps);
        assert!(a.baseline_steps < b.baseline_steps && b.baseline_steps < c.baseline_steps);
    }
}
