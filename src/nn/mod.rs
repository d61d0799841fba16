//! Neural-network building blocks: the parameter store (PyTorch `state_dict` names), layers that
//! hold parameter ids, optimisers and weight files.
//!
//! * [`ParamStore`]: ordered, named tensors (`encoder/encoder.conv1.weight`, …).
//! * [`layers`]: `Conv2d`, `BatchNorm2d`, `Conv3x3`, `ConvBlock`, the forward context [`Ctx`].
//! * [`weights`]: safetensors save/load with validation.

pub mod layers;
pub mod optim;
pub mod weights;

/// The CNN op types the layers use (from `autograd::ops::{conv, norm}`).
pub mod compat {
    pub use crate::autograd::ops::conv::Conv2dParams;
    pub use crate::autograd::ops::norm::{BnBatchStats, BnMode, update_running_stats};
}

pub use crate::autograd::params::{Kind, ParamId, ParamStore};
pub use compat::{BnMode, Conv2dParams};
pub use layers::{BatchNorm2d, Builder, Conv2d, Conv3x3, ConvBlock, Ctx, RunningStatUpdates};
