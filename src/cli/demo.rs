//! `tcdepth demo`: the whole method end to end on this machine, in minutes — the machinery of
//! [`crate::cli::reproduce`] with one seed and a small plan: render a synthetic training drive and a
//! held-out one, train the Monodepth2 baseline (which is also the teacher), TC-Depth from it, and the
//! baseline continued for as many steps as TC-Depth (the equal-compute control), then compare them
//! with each other and with a constant-depth prediction on the Eigen metrics and the Temporal
//! Consistency Metric (the paper's joint protocol), and add pictures. The report is rewritten after
//! every stage, so stopping the demo (Ctrl-C) leaves a usable partial report; running it again
//! with the same options reuses the finished runs.

use std::path::PathBuf;

use clap::Args;
use nalgebra::Matrix3;

use crate::cli::reproduce::{Budget, Plan, ReproduceArgs, Results, copy};
use crate::data::depth_png::{KITTI_DEPTH_SCALE, read_depth_png};
use crate::data::pipeline::{LoaderOptions, make_batch};
use crate::data::synth::drive_folder;
use crate::data::{Dataset, KittiRaw};
use crate::error::{Error, Result};
use crate::export::colorize;
use crate::export::colormap::magma;
use crate::export::gif::{grid_frames, write_gif};
use crate::export::plot::{FlickerPlot, ImageGrid, SliceAt};
use crate::export::ply::{PlyFormat, backproject, write_ply};
use crate::export::write_disparity_png;
use crate::geometry::PoseRotation;
use crate::infer::{FrameWindow, Predictor, predict_disp, view};
use crate::train::open_predictor;

/// Run the whole method on a synthetic drive and write a report.
#[derive(Args, Debug, Clone)]
#[command(after_help = "Examples:
  tcdepth demo                              # defaults: about 12 minutes on 2 idle cores
  tcdepth demo --out /tmp/demo --baseline-steps 200 --steps 60   # a quick look (worse numbers)
  tcdepth demo --pose-init-scale 1 --baseline-min-depth 0.1      # the reference's initialisation
  tcdepth demo --true-poses --min-depth 1   # the drive's true poses: depth is learned (README)
  tcdepth reproduce                          # the same experiment over 3 seeds (about an hour)

The report folder (printed at the end) holds report.md, results.json, loss curves, depth maps and a
coloured point cloud (tcdepth.ply). Stopping with Ctrl-C keeps the report of the stages finished so
far; running the demo again with the same options reuses the finished runs.")]
pub struct DemoArgs {
    /// Report folder (the data and runs go inside it).
    #[arg(long, default_value = "tcdepth_demo")]
    pub out: PathBuf,
    /// Optimiser steps of the TC-Depth run (and of the baseline's equal-compute continuation).
    #[arg(long, default_value_t = 400)]
    pub steps: u64,
    /// Optimiser steps of the Monodepth2 baseline run (which is also the teacher and provides
    /// TC-Depth's initial pose network). From scratch, the pose network needs several hundred
    /// steps before depth starts to improve (README, "The demo").
    #[arg(long, default_value_t = 800)]
    pub baseline_steps: u64,
    /// Frames of the synthetic training drive.
    #[arg(long, default_value_t = 80)]
    pub frames: usize,
    /// Frames of the held-out test drive (another world).
    #[arg(long, default_value_t = 60)]
    pub test_frames: usize,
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
    /// a random direction). With `--pose-rotation smooth` the rotation can still grow from there;
    /// with `reference` it stays exactly zero (README, "The demo").
    #[arg(long, default_value_t = 0.0)]
    pub pose_init_scale: f64,
    /// Axis-angle → rotation: `smooth` (default) has a rotation gradient at the zero start, so
    /// the pose networks learn to turn; `reference` (the reference's) keeps the rotation at zero
    /// from `--pose-init-scale 0`.
    #[arg(long, value_enum, default_value_t = PoseRotation::Smooth)]
    pub pose_rotation: PoseRotation,
    /// Seed of the world, the weights and the data order.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Warp with the drive's true camera poses instead of a pose network (`tcdepth reproduce
    /// --true-poses`); give `--min-depth` with it, e.g. 1 (README, "The demo").
    #[arg(long)]
    pub true_poses: bool,
    /// `disp_to_depth`'s min_depth of every run, baseline and TC-Depth (overrides
    /// `--baseline-min-depth`): with `--true-poses` the depth is metric, and a fresh network starts
    /// at 2·min_depth.
    #[arg(long, value_name = "METRES")]
    pub min_depth: Option<f64>,
}

/// One evaluated model.
#[derive(Clone, Debug)]
pub struct DemoRow {
    /// Name in the report.
    pub name: String,
    /// Mean abs_rel on the held-out drive (median-scaled).
    pub abs_rel: f64,
    /// Mean δ < 1.25.
    pub a1: f64,
    /// TCM (3 frames, joint protocol), mean absolute error in metres.
    pub tcm3: f64,
}

/// What the demo measured.
#[derive(Debug)]
pub struct DemoSummary {
    /// The report file.
    pub report: PathBuf,
    /// Constant depth, baseline, equal-compute baseline, TC-Depth.
    pub rows: Vec<DemoRow>,
    /// Everything, as in `results.json`.
    pub results: Results,
}

impl DemoArgs {
    fn experiment(&self) -> ReproduceArgs {
        ReproduceArgs {
            out: self.out.clone(),
            budget: Budget::Quarter,
            seeds: 1,
            first_seed: self.seed,
            data: None,
            test_data: None,
            height: None,
            width: None,
            track_threshold: None,
            min_depth: self.min_depth,
            resume: true,
            steps: None,
            baseline_steps: None,
            no_control: false,
            ablation: false,
            true_poses: self.true_poses,
            custom_plan: Some(Plan {
                height: self.height,
                width: self.width,
                width_multiplier: self.width_multiplier,
                train_drives: 1,
                train_frames: self.frames,
                test_frames: self.test_frames,
                batch_size: 2,
                learning_rate: self.learning_rate,
                baseline_steps: self.baseline_steps,
                steps: self.steps,
                baseline_min_depth: self.baseline_min_depth,
                pose_init_scale: self.pose_init_scale,
                pose_rotation: self.pose_rotation,
                track_threshold: 0.3,
                min_depth: 0.1,
            }),
        }
    }

    /// Runs the demo.
    ///
    /// # Errors
    /// Any stage's error (data, training, evaluation), naming the file or value.
    pub fn run(&self) -> Result<DemoSummary> {
        let exp = self.experiment();
        let plan_file = self.out.join("plan.json");
        if plan_file.is_file() {
            let same = std::fs::read_to_string(&plan_file)
                .ok()
                .and_then(|t| serde_json::from_str::<Plan>(&t).ok())
                .is_some_and(|p| p == exp.plan());
            if same {
                eprintln!(
                    "{}: reusing the finished runs of an earlier demo with these options",
                    self.out.display()
                );
            } else {
                eprintln!(
                    "{}: an earlier demo with other options is there; starting over",
                    self.out.display()
                );
                for d in ["runs", "data"] {
                    let p = self.out.join(d);
                    if p.exists() {
                        std::fs::remove_dir_all(&p).map_err(|e| Error::io(&p, e))?;
                    }
                }
                std::fs::remove_file(&plan_file).map_err(|e| Error::io(&plan_file, e))?;
            }
        }
        let results = exp.run()?;
        let rows = results
            .models
            .iter()
            .map(|m| {
                let g = |k: &str| m.summary.get(k).map(|v| v.mean).unwrap_or(f64::NAN);
                DemoRow {
                    name: m.name.clone(),
                    abs_rel: g("abs_rel"),
                    a1: g("a1"),
                    tcm3: g("tcm3"),
                }
            })
            .collect();
        let report = self.out.join("report.md");
        let mut text = std::fs::read_to_string(&report).map_err(|e| Error::io(&report, e))?;
        text = text.replacen(
            "# tcdepth reproduce — Monodepth2 vs TC-Depth",
            "# tcdepth demo — Monodepth2 vs TC-Depth (one seed; `tcdepth reproduce` runs three)",
            1,
        );
        eprintln!("writing pictures …");
        text.push_str(&self.pictures(&exp)?);
        std::fs::write(&report, text).map_err(|e| Error::io(&report, e))?;
        Ok(DemoSummary {
            report,
            rows,
            results,
        })
    }

    /// `depth_grid.png` (RGB | ground truth | Monodepth2 | TC-Depth for three frames),
    /// `flicker.png` (the x–t slice of the centre column over the held-out drive) and `drive.gif`
    /// (every frame of that drive, the four columns side by side).
    fn grid_and_flicker(&self, exp: &ReproduceArgs, tc: &Predictor, md2: &Predictor) -> Result<()> {
        let test = exp.test_root();
        let drive = test.join(drive_folder(1));
        let n = self.test_frames;
        let frames: Vec<PathBuf> = (0..n)
            .map(|i| drive.join(format!("image_02/data/{i:010}.png")))
            .collect();
        // Both checkpoints train at the demo's size, so one window of decoded frames serves both.
        let mut window = FrameWindow::new(frames);
        let picks = [n / 4, n / 2, 3 * n / 4];
        let (mut gt, mut pred_md2, mut pred_tc, mut rgb) = (vec![], vec![], vec![], vec![]);
        for i in 0..n {
            let g = read_depth_png(
                &drive.join(format!("proj_depth/groundtruth/image_02/{i:010}.png")),
                KITTI_DEPTH_SCALE,
            )?;
            let mut gvals: Vec<f32> = g.data().iter().copied().filter(|&v| v > 0.0).collect();
            let gm = crate::metrics::median_lower(&mut gvals).unwrap_or(1.0);
            let mut models = Vec::new();
            for p in [md2, tc] {
                let depth = p.to_depth(&window.predict(p, i)?).1;
                let mut dv = depth.data().to_vec();
                let dm = crate::metrics::median_lower(&mut dv).unwrap_or(1.0);
                let s = gm / dm;
                models.push(depth.map(|d| if d > 0.0 { 1.0 / (s * d) } else { 0.0 }));
            }
            let f = window.frame(i).expect("loaded by predict");
            rgb.push(f.input.to_rgb_image());
            pred_tc.push(models.pop().expect("two models"));
            pred_md2.push(models.pop().expect("two models"));
            gt.push(g.map(|d| if d > 0.0 { 1.0 / d } else { 0.0 }));
        }
        let hi = gt
            .iter()
            .flat_map(|g| g.data().iter().copied())
            .fold(0.0f32, f32::max)
            .max(1e-3) as f64;
        let hi = (hi * 0.8).min(0.5);
        let mut grid = ImageGrid::new()
            .title("Held-out drive: disparity after per-frame median scaling")
            .column_titles(&["RGB", "ground truth", "Monodepth2", "TC-Depth"])
            .colorbar(magma, 0.0, hi, "disparity (1/m)");
        for &f in &picks {
            grid = grid.labeled_row(
                &format!("frame {f}"),
                &[
                    rgb[f].clone(),
                    colorize(&gt[f], magma, 0.0, hi)?,
                    colorize(&pred_md2[f], magma, 0.0, hi)?,
                    colorize(&pred_tc[f], magma, 0.0, hi)?,
                ],
            );
        }
        grid.save(&self.out.join("depth_grid.png"))?;
        FlickerPlot::new(
            "Flicker over time: the centre column of every frame",
            SliceAt::Column(self.width / 2),
        )
        .context(&rgb[picks[1]])
        .model("ground truth", &gt)
        .model("Monodepth2", &pred_md2)
        .model("TC-Depth", &pred_tc)
        .colorbar(magma, 0.0, hi, "disparity (1/m)")
        .save(&self.out.join("flicker.png"))?;
        let cells = (0..n)
            .map(|f| {
                Ok(vec![
                    rgb[f].clone(),
                    colorize(&gt[f], magma, 0.0, hi)?,
                    colorize(&pred_md2[f], magma, 0.0, hi)?,
                    colorize(&pred_tc[f], magma, 0.0, hi)?,
                ])
            })
            .collect::<Result<Vec<_>>>()?;
        let pictures = grid_frames(
            "Held-out drive, frame by frame: disparity after per-frame median scaling",
            &["RGB", "ground truth", "Monodepth2", "TC-Depth"],
            (magma, 0.0, hi, "disparity (1/m)"),
            &cells,
        )?;
        // 8 frames per second: slow enough to follow one object, fast enough to see flicker.
        write_gif(&self.out.join("drive.gif"), &pictures, 12)
    }

    fn pictures(&self, exp: &ReproduceArgs) -> Result<String> {
        let test = exp.test_root();
        let all = KittiRaw::open(&test, &test.join("splits/synth/all_files.txt"))?;
        let tc = open_predictor(&exp.tcdepth_run(self.seed))?;
        let md2 = open_predictor(&exp.baseline_run(self.seed))?;
        for (tag, run) in [
            ("monodepth2", exp.baseline_run(self.seed)),
            ("tcdepth", exp.tcdepth_run(self.seed)),
        ] {
            copy(
                &run.join("loss.png"),
                &self.out.join(format!("loss_{tag}.png")),
            )?;
        }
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
        let img = img.reshape(&[3, s[2], s[3]]);
        crate::tensor::image_io::save_rgb(&img, &self.out.join("frame.png"))?;
        for (tag, p) in [("tcdepth", &tc), ("monodepth2", &md2)] {
            let d = predict_disp(&p.nets, &batch)?;
            let ds = d.shape().to_vec();
            write_disparity_png(
                &self.out.join(format!("disp_{tag}.png")),
                &d.reshape(&[ds[2], ds[3]]),
            )?;
        }
        let d = predict_disp(&tc.nets, &batch)?;
        let ds = d.shape().to_vec();
        let depth = tc.to_depth(&d.reshape(&[ds[2], ds[3]])).1;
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
        let cloud = backproject(&depth, &k, Some(&img), 80.0)?;
        write_ply(&self.out.join("tcdepth.ply"), &cloud, PlyFormat::BinaryLe)?;
        self.grid_and_flicker(exp, &tc, &md2)?;
        Ok(format!(
            "## Pictures (held-out drive)\n\n![depth of three frames](depth_grid.png)\n\nDisparity (1/m) after per-frame median scaling to the ground truth, one colour bar for all. Flicker over time: one image column (marked in the frame) of every frame's disparity, time left to right — a temporally consistent model draws smooth streaks:\n\n![flicker](flicker.png)\n\nThe whole held-out drive as an animation (RGB, ground truth, Monodepth2, TC-Depth side by side; flicker shows as depth that changes where the scene does not):\n\n![the drive, frame by frame](drive.gif)\n\n### Frame {}\n\n| input | TC-Depth disparity | Monodepth2 disparity |\n|---|---|---|\n| ![](frame.png) | ![](disp_tcdepth.png) | ![](disp_monodepth2.png) |\n\nLoss curves: `loss_monodepth2.png`, `loss_tcdepth.png`. `tcdepth.ply`: TC-Depth's depth of that frame as a coloured point cloud (unscaled: monocular depth is known up to scale).\n",
            i + 1
        ))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn true_poses_and_min_depth_reach_every_run() {
        use clap::Parser;
        #[derive(Parser)]
        struct Cli {
            #[command(flatten)]
            d: DemoArgs,
        }
        let d = Cli::try_parse_from(["x", "--true-poses", "--min-depth", "1"])
            .unwrap()
            .d;
        let exp = d.experiment();
        assert!(exp.true_poses);
        let plan = exp.plan();
        assert_eq!((plan.baseline_min_depth, plan.min_depth), (1.0, 1.0));
        let plain = Cli::try_parse_from(["x"]).unwrap().d.experiment();
        assert!(!plain.true_poses);
        assert_eq!(plain.plan().baseline_min_depth, 0.01);
    }
}
