//! `tcdepth demo`: the whole method end to end on this machine, in minutes — render a small
//! synthetic drive, train the Monodepth2 baseline (which is also the teacher), train TC-Depth with
//! it, and compare an untrained network, the baseline and TC-Depth on the Eigen metrics (test
//! split, LiDAR ground truth) and the Temporal Consistency Metric (whole drive, dense ground truth
//! and true poses). The report (`report.md` + PNGs + a point cloud) is rewritten after every
//! stage, so stopping the demo (Ctrl-C) leaves a usable partial report.

use std::fmt::Write as _;
use std::path::{Path, PathBuf};
use std::time::Instant;

use clap::Args;
use nalgebra::Matrix3;

use crate::cli::PredKind;
use crate::cli::tcm::{CropMode, TargetDepth, TcmArgs, TcmDataset};
use crate::data::pipeline::{LoaderOptions, make_batch};
use crate::data::synth::{SynthOptions, generate};
use crate::data::{Dataset, KittiRaw};
use crate::error::{Error, Result};
use crate::export::ply::{PlyFormat, backproject, write_ply};
use crate::export::{write_depth_npy, write_disparity_png};
use crate::metrics::{EigenOptions, evaluate_eigen};
use crate::train::trainer::{Networks, predict_dataset, predict_disp, view};
use crate::train::{ModelKind, TrainOptions, train};

/// Run the whole method on a synthetic drive and write a report.
#[derive(Args, Debug, Clone)]
#[command(after_help = "Examples:
  tcdepth demo                              # defaults: about 6 minutes on 2 cores
  tcdepth demo --out /tmp/demo --baseline-steps 200 --steps 60   # a quick look (worse numbers)
  tcdepth demo --pose-init-scale 1 --baseline-min-depth 0.1      # the reference's initialisation

The report folder (printed at the end) holds report.md, loss curves, depth maps and a coloured
point cloud (tcdepth.ply). Stopping with Ctrl-C keeps the report of the stages finished so far.")]
pub struct DemoArgs {
    /// Report folder (the data and runs go inside it).
    #[arg(long, default_value = "tcdepth_demo")]
    pub out: PathBuf,
    /// Optimiser steps of the TC-Depth run.
    #[arg(long, default_value_t = 500)]
    pub steps: u64,
    /// Optimiser steps of the Monodepth2 baseline run (which is also the teacher and provides
    /// TC-Depth's initial pose network). From scratch, the pose network needs several hundred
    /// steps before depth starts to improve (README, "The demo").
    #[arg(long, default_value_t = 1000)]
    pub baseline_steps: u64,
    /// Frames of the synthetic drive.
    #[arg(long, default_value_t = 80)]
    pub frames: usize,
    /// Image and training height (multiple of 32).
    #[arg(long, default_value_t = 64)]
    pub height: usize,
    /// Image and training width (multiple of 32).
    #[arg(long, default_value_t = 192)]
    pub width: usize,
    /// Channel multiplier of the networks.
    #[arg(long, default_value_t = 0.25)]
    pub width_multiplier: f64,
    /// Adam learning rate of both runs (the reference's 1e-4 is slower to get going).
    #[arg(long, default_value_t = 2e-4)]
    pub learning_rate: f64,
    /// `disp_to_depth`'s min_depth for the baseline. The reference's 0.1 assumes pretrained
    /// encoders: from scratch the sigmoid starts at 0.5, which 0.1 maps to a depth ~100× what the
    /// pose network's first millimetre-sized steps imply, so the depth saturates at the bound
    /// while the pose catches up. 0.01 starts the two at a consistent scale. TC-Depth keeps the
    /// reference's 0.1 (its reference decoder's bins end at disparity 10 = 1/0.1).
    #[arg(long, default_value_t = 0.01)]
    pub baseline_min_depth: f64,
    /// Factor on the baseline pose decoder's initial output layer (1 = the reference's). The
    /// default 0 starts from the identity motion, where the photometric gradient points towards
    /// the true motion (the default initialisation's first warps move pixels by tens of pixels in
    /// a random direction), and — because the reference's axis-angle has no gradient at exactly
    /// zero — keeps the rotation at zero: the demo's networks predict translation only, which
    /// suits its nearly straight drive and avoided the rotation/translation confusions short runs
    /// from scratch fell into (README, "The demo").
    #[arg(long, default_value_t = 0.0)]
    pub pose_init_scale: f64,
    /// Seed of the world, the weights and the data order.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
}

/// One evaluated model.
#[derive(Clone, Debug)]
pub struct DemoRow {
    /// Name in the report.
    pub name: String,
    /// Mean abs_rel on the test split (median-scaled).
    pub abs_rel: f64,
    /// Mean δ < 1.25.
    pub a1: f64,
    /// TCM (3 frames), mean absolute error.
    pub tcm3: f64,
}

/// What the demo measured.
#[derive(Debug)]
pub struct DemoSummary {
    /// The report file.
    pub report: PathBuf,
    /// Untrained, baseline, TC-Depth.
    pub rows: Vec<DemoRow>,
}

struct Report {
    path: PathBuf,
    text: String,
}

impl Report {
    fn section(&mut self, s: &str) -> Result<()> {
        self.text.push_str(s);
        self.text.push('\n');
        std::fs::write(&self.path, &self.text).map_err(|e| Error::io(&self.path, e))
    }
}

impl DemoArgs {
    fn train_options(
        &self,
        model: ModelKind,
        out: PathBuf,
        teacher: Option<PathBuf>,
    ) -> TrainOptions {
        let (steps, min_depth) = match model {
            ModelKind::Monodepth2 => (self.baseline_steps, self.baseline_min_depth),
            ModelKind::TcDepth => (self.steps, TrainOptions::default().min_depth),
        };
        TrainOptions {
            model,
            data: self.out.join("data"),
            out,
            height: self.height,
            width: self.width,
            batch_size: 2,
            epochs: 10_000,
            max_steps: Some(steps),
            learning_rate: self.learning_rate,
            width_multiplier: self.width_multiplier,
            seed: self.seed,
            teacher,
            validate: false,
            min_depth,
            pose_init_scale: self.pose_init_scale,
            // The schedule's epochs are the reference's 30-epoch ones; a few hundred steps are
            // a handful of epochs here, so keep the rate constant.
            lr_milestones: Vec::new(),
            checkpoint_every: steps.max(1),
            ..TrainOptions::default()
        }
    }

    /// Runs the demo.
    ///
    /// # Errors
    /// Any stage's error (data, training, evaluation), naming the file or value.
    pub fn run(&self) -> Result<DemoSummary> {
        let t0 = Instant::now();
        std::fs::create_dir_all(&self.out).map_err(|e| Error::io(&self.out, e))?;
        let mut rep = Report {
            path: self.out.join("report.md"),
            text: String::new(),
        };
        rep.section(&format!(
            "# tcdepth demo\n\nSynthetic drive of {} frames at {}×{}, networks at width ×{}, batch 2, lr {}, seed {}: the Monodepth2 baseline trains {} steps from scratch (min_depth {}, pose output layer ×{}), then TC-Depth trains {} steps with the baseline as its teacher and the baseline's pose network as its starting pose network (the stand-in for the reference's ImageNet initialisation).\n",
            self.frames, self.width, self.height, self.width_multiplier, self.learning_rate, self.seed, self.baseline_steps, self.baseline_min_depth, self.pose_init_scale, self.steps
        ))?;

        eprintln!("[1/5] rendering a {}-frame synthetic drive …", self.frames);
        let data = self.out.join("data");
        let synth = SynthOptions {
            out: data.clone(),
            width: self.width,
            height: self.height,
            frames: self.frames,
            seed: self.seed,
            ..SynthOptions::default()
        };
        let s = generate(&synth)?;
        rep.section(&format!(
            "## Data\n\n`{}`: train {} / val {} / test {} samples (KITTI raw layout, LiDAR, dense depth, poses).\n",
            data.display(),
            s.train,
            s.val,
            s.test
        ))?;

        eprintln!(
            "[2/5] training the Monodepth2 baseline (teacher) for {} steps …",
            self.baseline_steps
        );
        let md2_dir = self.out.join("monodepth2");
        let md2 = train(
            &self.train_options(ModelKind::Monodepth2, md2_dir.clone(), None),
            false,
        )?;
        copy(
            &md2_dir.join("loss.png"),
            &self.out.join("loss_monodepth2.png"),
        )?;
        rep.section(&format!(
            "## Monodepth2 baseline\n\nloss {:.4} → {:.4} over {} steps. Curves: `loss_monodepth2.png` (blue: total loss, then the scale-0 terms in `log.csv` order).\n",
            md2.first_loss.unwrap_or(f32::NAN),
            md2.last_loss.unwrap_or(f32::NAN),
            md2.steps
        ))?;

        eprintln!(
            "[3/5] training TC-Depth with the baseline as teacher for {} steps …",
            self.steps
        );
        let tc_dir = self.out.join("tcdepth");
        // The teacher is the finished baseline at every epoch (the reference's teacher run is
        // complete before TC-Depth starts; its first epochs are not the random weights ours
        // start from), and its pose network starts TC-Depth's.
        let last = last_weights(&md2_dir)?;
        let teacher = self.out.join("teacher");
        let t0_dir = teacher.join("weights_0");
        std::fs::create_dir_all(&t0_dir).map_err(|e| Error::io(&t0_dir, e))?;
        for c in ["teacher_encoder", "teacher_depth"] {
            let f = format!("{c}.safetensors");
            copy(&last.join(&f), &t0_dir.join(&f))?;
        }
        let mut tc_opts = self.train_options(ModelKind::TcDepth, tc_dir.clone(), Some(teacher));
        tc_opts.init_pose = Some(last);
        let tc = train(&tc_opts, false)?;
        copy(&tc_dir.join("loss.png"), &self.out.join("loss_tcdepth.png"))?;
        rep.section(&format!(
            "## TC-Depth\n\nloss {:.4} → {:.4} over {} steps. Curves: `loss_tcdepth.png`.\n",
            tc.first_loss.unwrap_or(f32::NAN),
            tc.last_loss.unwrap_or(f32::NAN),
            tc.steps
        ))?;

        eprintln!("[4/5] evaluating (Eigen metrics on the test split, TCM on the whole drive) …");
        let untrained =
            Networks::build(&self.train_options(ModelKind::TcDepth, tc_dir.clone(), None));
        let (md2_nets, md2_opts) = Networks::from_checkpoint(&md2_dir)?;
        let (tc_nets, tc_opts) = Networks::from_checkpoint(&tc_dir)?;
        let models = [
            ("untrained TC-Depth", "untrained", &untrained, &tc_opts),
            ("Monodepth2 baseline", "monodepth2", &md2_nets, &md2_opts),
            ("TC-Depth", "tcdepth", &tc_nets, &tc_opts),
        ];
        let mut rows = Vec::new();
        let mut table = String::from(
            "## Results\n\n| model | abs_rel ↓ | δ<1.25 ↑ | TCM (3 frames, m) ↓ |\n|---|---|---|---|\n",
        );
        for (name, tag, nets, o) in models {
            let row = self.evaluate(name, tag, nets, (o.min_depth, o.max_depth))?;
            writeln!(
                table,
                "| {} | {:.4} | {:.4} | {:.4} |",
                row.name, row.abs_rel, row.a1, row.tcm3
            )
            .ok();
            rows.push(row);
        }
        table.push_str(
            "\nabs_rel and δ are Eigen metrics with per-image median scaling against the simulated LiDAR of the test split; TCM is the mean absolute depth disagreement of 3-frame snippets over the whole drive (dense ground truth, true poses, median-scaled per snippet).\n",
        );
        if let [u, _, tc] = &rows[..] {
            let pct = |a: f64, b: f64| 100.0 * (a - b) / b;
            writeln!(
                table,
                "\nTC-Depth against the untrained network: abs_rel {:+.1} %, TCM {:+.1} % (negative = better).",
                pct(tc.abs_rel, u.abs_rel),
                pct(tc.tcm3, u.tcm3)
            )
            .ok();
        }
        rep.section(&table)?;

        eprintln!("[5/5] writing depth maps and a point cloud …");
        self.pictures(
            &tc_nets,
            (tc_opts.min_depth, tc_opts.max_depth),
            &md2_nets,
            &mut rep,
        )?;
        rep.section(&format!(
            "\nFinished in {:.0} s.\n",
            t0.elapsed().as_secs_f64()
        ))?;
        Ok(DemoSummary {
            report: rep.path,
            rows,
        })
    }

    fn all_frames(&self) -> Result<KittiRaw> {
        let data = self.out.join("data");
        let split = data.join("splits/synth/train_files.txt");
        let first = std::fs::read_to_string(&split).map_err(|e| Error::io(&split, e))?;
        let folder = first
            .split_whitespace()
            .next()
            .ok_or_else(|| Error::parse(&split, 1, "empty split file"))?
            .to_string();
        let all = data.join("splits/synth/all_files.txt");
        let lines: String = (0..self.frames)
            .map(|i| format!("{folder} {i} l\n"))
            .collect();
        std::fs::write(&all, lines).map_err(|e| Error::io(&all, e))?;
        KittiRaw::open(&data, &all)
    }

    fn evaluate(
        &self,
        name: &str,
        tag: &str,
        nets: &Networks,
        (nets_min, nets_max): (f64, f64),
    ) -> Result<DemoRow> {
        let data = self.out.join("data");
        let size = (self.height, self.width);
        // Eigen metrics on the test split.
        let test = KittiRaw::open(&data, &data.join("splits/synth/test_files.txt"))?;
        let (mut gts, mut preds) = (Vec::new(), Vec::new());
        predict_dataset(nets, &test, size, true, None, |b, batch, d| {
            let Some(Some(gt)) = batch.depth_gt.first().cloned() else {
                return Err(Error::Data(format!("test sample {b} has no ground truth")));
            };
            preds.push(crate::metrics::disp_to_depth(&d, nets_min, nets_max).0);
            gts.push(gt);
            Ok(())
        })?;
        let eigen = evaluate_eigen(&gts, &preds, &EigenOptions::default())?;
        // Per-frame depth of the whole drive for the TCM.
        let all = self.all_frames()?;
        let pred_dir = self.out.join(format!("pred_{tag}"));
        std::fs::create_dir_all(&pred_dir).map_err(|e| Error::io(&pred_dir, e))?;
        predict_dataset(nets, &all, size, false, None, |i, _, d| {
            let depth = crate::metrics::disp_to_depth(&d, nets_min, nets_max).1;
            write_depth_npy(&pred_dir.join(format!("{i:06}.npy")), &depth)
        })?;
        let tcm = TcmArgs {
            dataset: TcmDataset::Synth,
            data_path: data,
            sequence: "00".into(),
            pred: Some(pred_dir),
            checkpoint: None,
            pred_kind: PredKind::Depth,
            k: vec![3],
            frames: None,
            stride: 1,
            target_depth: TargetDepth::Dense,
            densify_radius: None,
            garg_crop: CropMode::Off,
            max_depth: 50.0,
            protocol: None,
            track_threshold: 0.3,
            json: None,
        }
        .run()?;
        let tcm3 = tcm.reports.first().map(|r| r.abs).unwrap_or(f64::NAN);
        Ok(DemoRow {
            name: name.to_string(),
            abs_rel: eigen.mean.abs_rel,
            a1: eigen.mean.a1,
            tcm3,
        })
    }

    fn pictures(
        &self,
        tc: &Networks,
        (tc_min, tc_max): (f64, f64),
        md2: &Networks,
        rep: &mut Report,
    ) -> Result<()> {
        let all = self.all_frames()?;
        let lopts = LoaderOptions {
            height: self.height,
            width: self.width,
            ..LoaderOptions::eval()
        };
        let i = all.len() / 2;
        let order: Vec<usize> = (0..all.len()).collect();
        let batch = make_batch(&all, &order, i, &lopts, 0)?;
        let img = view(&batch.color[0], 0);
        let s = img.shape().to_vec();
        crate::tensor::image_io::save_rgb(
            &img.reshape(&[3, s[2], s[3]]),
            &self.out.join("frame.png"),
        )?;
        for (tag, nets) in [("tcdepth", tc), ("monodepth2", md2)] {
            let d = predict_disp(nets, &batch)?;
            let ds = d.shape().to_vec();
            write_disparity_png(
                &self.out.join(format!("disp_{tag}.png")),
                &d.reshape(&[ds[2], ds[3]]),
            )?;
        }
        let d = predict_disp(tc, &batch)?;
        let ds = d.shape().to_vec();
        let depth = crate::metrics::disp_to_depth(&d.reshape(&[ds[2], ds[3]]), tc_min, tc_max).1;
        let kt = &batch.k[0];
        let k = Matrix3::new(
            kt.at(&[0, 0, 0]) as f64,
            0.0,
            kt.at(&[0, 0, 2]) as f64,
            0.0,
            kt.at(&[0, 1, 1]) as f64,
            kt.at(&[0, 1, 2]) as f64,
            0.0,
            0.0,
            1.0,
        );
        let cloud = backproject(&depth, &k, Some(&img.reshape(&[3, s[2], s[3]])), 80.0)?;
        write_ply(&self.out.join("tcdepth.ply"), &cloud, PlyFormat::BinaryLe)?;
        rep.section(&format!(
            "## Pictures (frame {i})\n\n| input | TC-Depth disparity | Monodepth2 disparity |\n|---|---|---|\n| ![](frame.png) | ![](disp_tcdepth.png) | ![](disp_monodepth2.png) |\n\n`tcdepth.ply`: TC-Depth's depth of that frame as a coloured point cloud (unscaled: monocular depth is known up to scale).\n"
        ))
    }
}

/// The `weights_<e>/` folder of a run with the largest e.
fn last_weights(run: &Path) -> Result<PathBuf> {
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

fn copy(from: &Path, to: &Path) -> Result<()> {
    std::fs::copy(from, to)
        .map(|_| ())
        .map_err(|e| Error::io(from, e))
}
