//! The TC-Depth objective, exactly as the reference code computes it (spec §5): photometric error
//! (SSIM + L1), minimum reprojection and auto-mask, edge-aware smoothness, cycle mask, geometric
//! consistency, motion mask and motion consistency, reference loss, and the multi-scale total.
//!
//! Every loss is a free function over tape values ([`Var`](crate::Var)); masks are plain
//! [`Tensor`](crate::Tensor)s (detached, like the reference's). Inputs and outputs are named
//! structs, and the total returns every term separately so a non-finite value can be named.
//!
//! | file | spec |
//! |---|---|
//! | [`photometric`] | §5.3 E_pe = 0.85·SSIM term + 0.15·L1 |
//! | [`automask`] | §5.4–5.5 min reprojection, identity reprojection + tie noise, auto-mask, masked mean |
//! | [`smoothness`] | §5.9 edge-aware smoothness on mean-normalised disparity |
//! | [`cycle`] | §5.7 cycle mask (batch-wide 70th percentile, soft values at ties) |
//! | [`geometric`] | §5.8 1 − min/max depth ratio, cycle- and auto-masked, averaged over sources |
//! | [`motion`] | §5.6 teacher motion mask and inverse-depth consistency loss |
//! | [`reference`] | §5.10 reference-decoder loss (disparity space, full resolution) |
//! | [`shard`] | the terms on one rank's shard of a data-parallel global batch |
//! | [`total`] | §5.1–5.11 the multi-scale total with every term and mask ([`full_loss`]) |
//! | [`monodepth2`] | §4.4 the Monodepth2 baseline's (and teacher's) objective ([`monodepth2_loss`]) |

pub mod automask;
pub mod cycle;
pub mod geometric;
pub mod monodepth2;
pub mod motion;
pub mod photometric;
pub mod reference;
pub mod shard;
pub mod smoothness;
pub mod total;

use serde::{Deserialize, Serialize};

/// An optional loss term, on or off (`train --geometric-loss`, `--motion-loss`; spec §8.3's
/// ablation columns).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "kebab-case")]
pub enum Switch {
    /// The term is part of the objective (the reference).
    #[default]
    On,
    /// The term is left out.
    Off,
}

pub use automask::{
    TieNoise, add_tie_noise, auto_mask, identity_masked_mean, identity_reprojection, mask_and,
    masked_mean, min_over_sources, min_over_sources_tensor,
};
pub use cycle::{CycleMask, cycle_mask, quantile_linear};
pub use geometric::{GeometricMask, geometric_error, geometric_loss, geometric_loss_min};
pub use monodepth2::{
    Monodepth2Inputs, Monodepth2Loss, Monodepth2Options, Monodepth2Scale, monodepth2_loss,
};
pub use motion::{motion_consistency_loss, motion_mask};
pub use photometric::photometric_error;
pub use reference::reference_loss;
pub use shard::{BatchShard, BatchStatistics};
pub use smoothness::{edge_aware_smoothness, normalise_disp, smooth_loss};
pub use total::{
    LossInputs, LossOptions, LossOutput, NUM_FRAMES, NUM_SCALES, ScaleLoss, SourceOutputs,
    SourcePose, full_loss, full_loss_sharded, upsampled_depth,
};
