//! Neural-network building blocks: the parameter store (PyTorch `state_dict` names), layers that
//! hold parameter ids, optimisers and weight files.
//!
//! * [`ParamStore`]: ordered, named tensors (`encoder/encoder.conv1.weight`, …).
//! * [`layers`]: `Conv2d`, `BatchNorm2d`, `Conv3x3`, `ConvBlock`, the forward context [`Ctx`].
//! * [`weights`]: safetensors save/load with validation.

mod fallback;
pub mod layers;
pub mod optim;
mod params;
pub mod weights;

/// The CNN op types the layers use (one place to switch when the kernel branches land).
pub mod compat {
    pub use super::fallback::{BnBatchStats, BnMode, Conv2dParams, update_running_stats};
}

/// The stand-in op methods (`conv2d`, `batch_norm`, …) until the kernel branches are merged;
/// `use crate::nn::fallback_ops::*` where they are called.
pub mod fallback_ops {
    pub use super::fallback::FallbackOps;
}

pub use compat::{BnMode, Conv2dParams};
pub use layers::{BatchNorm2d, Builder, Conv2d, Conv3x3, ConvBlock, Ctx, RunningStatUpdates};
pub use params::{Kind, ParamId, ParamStore};
