//! Test-time refinement (TTR): before predicting a test sample, a fresh copy of the checkpoint's
//! networks is fine-tuned on that sample's own frames with the self-supervised objective — the
//! scheme of McCraith et al. (2020) that the paper's "TTR" rows follow (spec §8.1; the authors
//! released no code for it). What is not given anywhere is our reading, stated here:
//!
//! | choice | ours | why |
//! |---|---|---|
//! | snippet | the sample's triplet `[t, t−1, t+1]` (batch 1), the frames its prediction uses | one test snippet = what the network sees at test time |
//! | objective | the run's training objective ([`forward_loss`]) without the motion loss (as in the last training epochs, 20+); no augmentation | the motion loss needs the per-epoch teacher, which does not exist at test time |
//! | parameters | every parameter the run trained (depth network incl. attention and reference decoder, pose network); a frozen teacher stays frozen | McCraith et al. adapt the whole network |
//! | BatchNorm | evaluation mode during refinement (running statistics normalise, are never updated); affine weights move | batch statistics of one triplet are noise, and the prediction uses running statistics anyway |
//! | optimiser | fresh Adam (β = 0.9, 0.999, ε = 1e−8), lr `--lr` (default 1e−4, the training rate), `--steps` steps (default 20), no schedule | the training optimiser; its moments belong to the training run, not to the test sample |
//! | reset | weights restored from the unmodified checkpoint copy before every sample | samples are refined independently, in any order |
//!
//! The checkpoint on disk is only read. Tie-breaking noise is seeded by `--seed` and the step, so a
//! refinement is reproducible.

use std::time::Instant;

use crate::autograd::Tape;
use crate::data::pipeline::Batch;
use crate::error::Result;
use crate::infer::{Networks, predict_disp};
use crate::nn::layers::Ctx;
use crate::nn::optim::{Adam, AdamConfig};
use crate::nn::{BnMode, ParamStore};
use crate::tensor::{Rng, Tensor};

use super::TrainOptions;
use super::trainer::{Terms, forward_loss};

/// How a sample is refined.
#[derive(Clone, Debug, PartialEq, serde::Serialize)]
pub struct RefineOptions {
    /// Adam steps per sample (0 = plain prediction).
    pub steps: usize,
    /// Adam learning rate.
    pub lr: f64,
    /// Seeds the auto-mask tie noise.
    pub seed: u64,
}

impl Default for RefineOptions {
    fn default() -> Self {
        RefineOptions {
            steps: 20,
            lr: 1e-4,
            seed: 0,
        }
    }
}

/// What refining one sample did.
#[derive(Clone, Debug, serde::Serialize)]
pub struct RefineRecord {
    /// Total loss before the first step (NaN with 0 steps).
    pub loss_first: f32,
    /// Total loss at the last step (NaN with 0 steps).
    pub loss_last: f32,
    /// Wall time of refinement and prediction in seconds.
    pub seconds: f64,
}

/// A checkpoint's networks plus an untouched copy of their weights.
pub struct Refiner {
    nets: Networks,
    original: ParamStore,
    train: TrainOptions,
    opts: RefineOptions,
}

impl Refiner {
    /// Wraps networks loaded from a checkpoint and the options they were trained with.
    pub fn new(nets: Networks, train: TrainOptions, opts: RefineOptions) -> Refiner {
        let original = nets.store().clone();
        Refiner {
            nets,
            original,
            train,
            opts,
        }
    }

    /// The checkpoint's depth range `(min, max)` for `disp_to_depth`.
    pub fn depth_range(&self) -> (f64, f64) {
        (self.train.min_depth, self.train.max_depth)
    }

    /// Refines a fresh copy of the weights on `batch` (one sample of the evaluation loader) and
    /// returns the scale-0 sigmoid disparity `[1, 1, H, W]` of its centre frame.
    ///
    /// # Errors
    /// [`crate::Error::Numeric`] naming a non-finite loss term or gradient; the networks' errors.
    pub fn refine_and_predict(&mut self, batch: &Batch) -> Result<(Tensor, RefineRecord)> {
        let started = Instant::now();
        *self.nets.store_mut() = self.original.clone();
        let mut adam = Adam::new(AdamConfig {
            lr: self.opts.lr,
            ..AdamConfig::default()
        });
        let (mut first, mut last) = (f32::NAN, f32::NAN);
        for step in 0..self.opts.steps {
            let terms = self.step(&mut adam, batch, step as u64)?;
            let total = terms.last().map(|t| t.1).unwrap_or(f32::NAN);
            if step == 0 {
                first = total;
            }
            last = total;
        }
        let disp = predict_disp(&self.nets, batch)?;
        Ok((
            disp,
            RefineRecord {
                loss_first: first,
                loss_last: last,
                seconds: started.elapsed().as_secs_f64(),
            },
        ))
    }

    fn step(&mut self, adam: &mut Adam, batch: &Batch, step: u64) -> Result<Terms> {
        let mut rng = Rng::new(self.opts.seed ^ 0x7e57_7e57).fork(step);
        let tape = Tape::new();
        let ctx = Ctx::new(&tape, self.nets.store(), BnMode::Eval);
        let (loss, terms) = forward_loss(
            &self.nets,
            &tape,
            &ctx,
            None,
            batch,
            &self.train,
            false,
            &mut rng,
            None,
        )?;
        let grads = tape.backward(loss);
        // evaluation-mode BatchNorm records no running-statistics updates
        drop(ctx.into_updates());
        adam.step(self.nets.store_mut(), &grads)?;
        Ok(terms)
    }
}
