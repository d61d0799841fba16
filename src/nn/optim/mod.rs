//! Optimisers and learning-rate schedules.
//!
//! * [`Adam`]: `torch.optim.Adam` (β = (0.9, 0.999), ε = 1e-8, no weight decay, no AMSGrad) with
//!   PyTorch's single-tensor update rule and bias correction, over a [`ParamStore`](crate::nn::ParamStore)
//!   and the [`Grads`](crate::autograd::Grads) of one backward pass. Its state ([`AdamState`]) is
//!   plain data for checkpoints.
//! * [`MultiStepLr`]: `torch.optim.lr_scheduler.MultiStepLR` (×γ at each milestone epoch).

mod adam;
mod schedule;

pub use adam::{Adam, AdamConfig, AdamState};
pub use schedule::MultiStepLr;
