//! The objective on one rank's shard of a global batch (data-parallel training).
//!
//! The global batch's loss is the mean of per-sample terms, except where the reference divides
//! by a batch-wide quantity. Data parallelism averages the ranks' gradients, i.e. it
//! differentiates the mean of the ranks' losses, so each rank's loss is formed such that that
//! mean is the global batch's loss:
//!
//! | term | global batch of R shards | rank r's term |
//! |---|---|---|
//! | plain mean over B·H·W (smoothness, L_geo, L_m, reference loss) | `(1/R) Σ_r mean_r` | `mean_r` (unchanged) |
//! | masked mean `Σ x·m / (Σ m + ε)` (photometric, §5.5) | `Σ_r num_r / (Σ_r den_r + ε)` | `num_r / ((Σ_r den_r + ε)/R)` |
//! | cycle-mask percentile (§5.7, a batch statistic) | over every rank's pixels | with [`BatchStatistics::Global`] the same; with `PerRank` over the shard (as per-rank BatchNorm) |
//! | auto-mask tie noise | one draw per pixel of the global batch | the shard's slice of that draw |
//!
//! With one process ([`BatchShard`] absent) every function here is the plain one.

use crate::autograd::Var;
use crate::autograd::collective::Collective;
use crate::tensor::Tensor;
use crate::tensor::kernels::reduce as rk;

use super::automask::MASKED_MEAN_EPS;
use super::cycle::{CycleMask, cycle_mask, mask_at_threshold, quantile_linear};

/// Where the statistics of the batch (BatchNorm's, the cycle-mask percentile) come from.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum BatchStatistics {
    /// Each rank's own shard (PyTorch DDP's default).
    PerRank,
    /// The global batch (`--sync-bn`): N ranks at batch b compute what one process computes at
    /// batch N·b.
    Global,
}

/// This process's part of a global batch split over the ranks of `ranks`.
#[derive(Clone, Copy)]
pub struct BatchShard<'a> {
    /// The ranks (this process included).
    pub ranks: &'a dyn Collective,
    /// Batch statistics per rank or global.
    pub statistics: BatchStatistics,
}

/// [`masked_mean`](super::masked_mean) of this rank's shard scaled so that the mean over the
/// ranks is the global batch's masked mean: the denominator is `(Σ_ranks Σ mask + ε) / R`.
/// Without a shard it is the plain masked mean.
///
/// # Panics
/// If `mask` does not broadcast to `x`.
#[track_caller]
pub fn masked_mean_sharded<'t>(x: Var<'t>, mask: &Tensor, shard: Option<&BatchShard>) -> Var<'t> {
    let Some(sh) = shard else {
        return super::masked_mean(x, mask);
    };
    let mut den = [rk::sum(mask.data()) as f64];
    sh.ranks.sum_f64(&mut den);
    let denom = ((den[0] + MASKED_MEAN_EPS as f64) / sh.ranks.size() as f64) as f32;
    let d = x.tape().constant(Tensor::scalar(denom));
    x.mask_mul(mask).sum().div(d)
}

/// [`cycle_mask`] with the percentile over the global batch when the shard asks for global
/// statistics (every rank's values are gathered: `R·B·H·W` floats per call).
pub fn cycle_mask_sharded(
    cycle_weight: &Tensor,
    ratio: f32,
    shard: Option<&BatchShard>,
) -> CycleMask {
    match shard {
        Some(sh) if sh.statistics == BatchStatistics::Global => {
            let all = sh.ranks.gather_f32(cycle_weight.data());
            let m: Vec<f32> = all.iter().map(|&e| 1.0 - e).collect();
            mask_at_threshold(cycle_weight, quantile_linear(&m, ratio))
        }
        _ => cycle_mask(cycle_weight, ratio),
    }
}
