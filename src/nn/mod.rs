//! Neural-network building blocks: the parameter store (PyTorch `state_dict` names), layers that
//! hold parameter ids, optimisers and weight files.

pub mod optim;
mod params;

pub use params::{Kind, ParamId, ParamStore};
