//! `tcdepth refine`: test-time refinement ([`crate::train::refine`]) of a checkpoint on every
//! sample of a data set, then its prediction — written so `tcdepth eval --ext-disp` and
//! `tcdepth tcm --pred` read it like any other predictions.
//!
//! Output folder:
//!
//! | file | what |
//! |---|---|
//! | `disp.npy` | float32 `[N, h, w]` scaled disparities `disp_to_depth(σ)` at the training size, map i = sample i: the split's order for `kitti-raw` (`eval --ext-disp`), frame i of the sequence for `kitti-odom` / `folder` (`tcm --pred … --pred-kind scaled-disp`) |
//! | `refine.json` | the options, and per sample the loss before / after refinement and the seconds it took |
//!
//! For sequences every frame is a sample (the first and last with their missing neighbour
//! replaced by the frame itself), so the stack covers every frame TCM may look at.

use std::path::PathBuf;
use std::sync::Arc;

use clap::Args;

use crate::cli::write_text;
use crate::data::cityscapes::Cityscapes;
use crate::data::npy::{NpyArray, write_npy};
use crate::data::pipeline::{LoaderOptions, make_batch};
use crate::data::{Dataset, DatasetKind, FolderDataset, KittiOdom, KittiRaw, Side};
use crate::error::{Error, Result};
use crate::train::open_networks;
use crate::train::refine::{RefineOptions, RefineRecord, Refiner};

const EXAMPLES: &str = "\
Examples:
  # refined predictions of a synthetic drive's test split, then Eigen metrics
  tcdepth refine --checkpoint runs/tc --dataset kitti-raw --data-path synth \\
      --split synth/splits/synth/test_files.txt --steps 20 --out refined/
  tcdepth eval --ext-disp refined/disp.npy --gt synth/gt_depths.npz

  # every frame of sequence 00, then TCM (map i = frame i)
  tcdepth refine --checkpoint runs/tc --dataset kitti-odom --data-path synth/odometry \\
      --sequence 00 --out refined00/
  tcdepth tcm --dataset synth --data-path synth --pred refined00/disp.npy \\
      --pred-kind scaled-disp --k 3

  # the same code path without refinement (the baseline to compare with)
  tcdepth refine --checkpoint runs/tc --dataset folder --data-path my_video --steps 0 --out plain/

Each sample: a fresh copy of the checkpoint's weights, --steps Adam steps (lr --lr) on the sample's
triplet [t, t-1, t+1] with the training objective (no motion loss, no augmentation, BatchNorm in
evaluation mode), then the prediction. The checkpoint file is only read.";

/// `tcdepth refine`: test-time refinement, then prediction, for every sample of a data set.
#[derive(Args, Debug, Clone)]
#[command(after_help = EXAMPLES)]
pub struct RefineArgs {
    /// Training run folder (`tcdepth train --out`) or checkpoint file; never modified.
    #[arg(long, value_name = "DIR")]
    pub checkpoint: PathBuf,
    /// Kind of data set.
    #[arg(long, value_enum)]
    pub dataset: DatasetKind,
    /// Root of the data set (KITTI raw root, odometry root, folder, Cityscapes root).
    #[arg(long, value_name = "DIR")]
    pub data_path: PathBuf,
    /// Split file (kitti-raw, required); Cityscapes: split name or file of `<split>/<city>` lines.
    #[arg(long, value_name = "FILE")]
    pub split: Option<PathBuf>,
    /// Sequence of a KITTI odometry root.
    #[arg(long, default_value = "00")]
    pub sequence: String,
    /// Adam steps per sample (0: plain prediction through the same code path).
    #[arg(long, default_value_t = 20)]
    pub steps: usize,
    /// Adam learning rate.
    #[arg(long, default_value_t = 1e-4, allow_negative_numbers = true)]
    pub lr: f64,
    /// Seed of the auto-mask tie noise.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Output folder (disp.npy, refine.json).
    #[arg(long, value_name = "DIR")]
    pub out: PathBuf,
}

/// What `tcdepth refine` did.
#[derive(Clone, Debug, serde::Serialize)]
pub struct RefineSummary {
    /// The refinement options.
    pub options: RefineOptions,
    /// The checkpoint refined.
    pub checkpoint: PathBuf,
    /// One record per sample.
    pub samples: Vec<RefineRecord>,
    /// Mean seconds per sample.
    pub seconds_per_sample: f64,
}

impl RefineArgs {
    fn open_dataset(&self) -> Result<Arc<dyn Dataset>> {
        let root = &self.data_path;
        Ok(match self.dataset {
            DatasetKind::KittiRaw => {
                let split = self.split.as_ref().ok_or_else(|| {
                    Error::Config("--dataset kitti-raw needs --split FILE".into())
                })?;
                Arc::new(KittiRaw::open(root, split)?)
            }
            DatasetKind::KittiOdom => Arc::new(KittiOdom::open(
                root,
                &[self.sequence.as_str()],
                Side::Left,
                true,
            )?),
            DatasetKind::Folder => Arc::new(FolderDataset::open(root, true)?),
            DatasetKind::Cityscapes => Arc::new(Cityscapes::open(root, self.split.as_deref())?),
        })
    }

    /// Refines and predicts every sample, writes `disp.npy` and `refine.json`.
    ///
    /// # Errors
    /// Bad options (naming them), data, checkpoint and numeric errors, I/O errors naming the file.
    pub fn run(&self) -> Result<RefineSummary> {
        if !(self.lr > 0.0 && self.lr.is_finite()) {
            return Err(Error::Config(format!(
                "--lr {}: must be a positive number",
                self.lr
            )));
        }
        let ds = self.open_dataset()?;
        let (nets, train) = open_networks(&self.checkpoint)?;
        let (h, w) = (train.height, train.width);
        let opts = RefineOptions {
            steps: self.steps,
            lr: self.lr,
            seed: self.seed,
        };
        let mut refiner = Refiner::new(nets, train, opts.clone());
        let lopts = LoaderOptions {
            height: h,
            width: w,
            load_depth: false,
            ..LoaderOptions::eval()
        };
        let order: Vec<usize> = (0..ds.len()).collect();
        let bar = crate::progress::bar("refine", ds.len() as u64, 0, true);
        let mut maps = Vec::with_capacity(ds.len() * h * w);
        let mut records = Vec::with_capacity(ds.len());
        for i in 0..ds.len() {
            let batch = make_batch(ds.as_ref(), &order, i, &lopts, 0)?;
            let (sigmoid, rec) = refiner
                .refine_and_predict(&batch)
                .map_err(|e| Error::Numeric(format!("sample {i}: {e}")))?;
            let (lo, hi) = refiner.depth_range();
            let (scaled, _) = crate::metrics::disp_to_depth(&sigmoid, lo, hi);
            maps.extend_from_slice(scaled.data());
            records.push(rec);
            bar.inc(1);
        }
        bar.finish_and_clear();
        std::fs::create_dir_all(&self.out).map_err(|e| Error::io(&self.out, e))?;
        write_npy(
            &self.out.join("disp.npy"),
            &NpyArray::f32(&[ds.len(), h, w], maps),
        )?;
        let n = records.len().max(1) as f64;
        let summary = RefineSummary {
            options: opts,
            checkpoint: self.checkpoint.clone(),
            seconds_per_sample: records.iter().map(|r| r.seconds).sum::<f64>() / n,
            samples: records,
        };
        let text = serde_json::to_string_pretty(&summary)
            .map_err(|e| Error::Data(format!("JSON: {e}")))?;
        write_text(&self.out.join("refine.json"), &text)?;
        Ok(summary)
    }
}
