//! Data-parallel training: the hook through which the trainer combines the ranks' gradients.
//!
//! The trainer calls a [`GradientSync`] at fixed points of every step: after the forward pass
//! ([`GradientSync::agree`]: every rank learns whether any rank failed, and the logged terms
//! become the global batch's), during the backward pass ([`GradientSync::gradient_ready`] for
//! each finished parameter gradient: the place to start communication early), after it
//! ([`GradientSync::finish`]: every gradient replaced by the mean over the ranks, so every rank
//! applies the same Adam update) and now and then ([`GradientSync::check_identical`]).
//!
//! [`SingleProcess`] does nothing at all, so a run without MPI (or `mpirun -np 1`) is
//! bit-identical to the plain trainer. The MPI implementation is `crate::train::mpi` (feature
//! `mpi`).
//!
//! Why the *mean* of the ranks' gradients: rank r's loss is its shard's part of the global
//! batch's loss such that the global loss is the mean of the ranks' losses
//! ([`crate::loss::shard`]; equal shards), and the gradient of a mean is the mean of the
//! gradients.

use std::rc::Rc;

use crate::autograd::Grads;
use crate::autograd::collective::Collective;
use crate::error::Result;
use crate::nn::{Kind, ParamId, ParamStore};
use crate::tensor::Tensor;
use crate::tensor::rng::fnv1a64_bytes;

use super::trainer::Terms;

/// How the ranks of a data-parallel job combine their steps (see the module doc for the order
/// of the calls). Every rank makes the same calls in the same order.
pub trait GradientSync {
    /// This process's rank, `0..ranks()`; rank 0 alone writes files.
    fn rank(&self) -> usize;
    /// Number of ranks.
    fn ranks(&self) -> usize;
    /// The collective for batch-wide quantities of the objective; `None` with one process.
    fn collective(&self) -> Option<Rc<dyn Collective>>;
    /// Combines every rank's outcome of the forward pass: `Ok` with the terms averaged over the
    /// ranks when all succeeded, otherwise `Err` on every rank (this rank's own error, or one
    /// naming the rank that failed). Returns `Err` whenever `local` is.
    ///
    /// # Errors
    /// As described.
    fn agree(&mut self, local: Result<Terms>) -> Result<Terms>;
    /// Parameter `id`'s gradient is final (called by the backward pass, in the same order on
    /// every rank).
    fn gradient_ready(&mut self, id: ParamId, grad: &Tensor);
    /// Completes the reduction: every parameter gradient of `grads` becomes the mean over the
    /// ranks.
    ///
    /// # Errors
    /// [`crate::Error::Numeric`] if the ranks' gradients do not line up.
    fn finish(&mut self, grads: &mut Grads) -> Result<()>;
    /// Fails on every rank when the parameters differ between ranks.
    ///
    /// # Errors
    /// [`crate::Error::Numeric`] naming the step and the ranks' hashes.
    fn check_identical(&mut self, store: &ParamStore, step: u64) -> Result<()>;
    /// What the communication cost, for the run's summary; `None` with one process.
    fn report(&self) -> Option<String>;
}

/// One process: nothing to combine.
#[derive(Clone, Copy, Debug, Default)]
pub struct SingleProcess;

impl GradientSync for SingleProcess {
    fn rank(&self) -> usize {
        0
    }
    fn ranks(&self) -> usize {
        1
    }
    fn collective(&self) -> Option<Rc<dyn Collective>> {
        None
    }
    fn agree(&mut self, local: Result<Terms>) -> Result<Terms> {
        local
    }
    fn gradient_ready(&mut self, _id: ParamId, _grad: &Tensor) {}
    fn finish(&mut self, _grads: &mut Grads) -> Result<()> {
        Ok(())
    }
    fn check_identical(&mut self, _store: &ParamStore, _step: u64) -> Result<()> {
        Ok(())
    }
    fn report(&self) -> Option<String> {
        None
    }
}

/// FNV-1a of the bytes of every parameter (not the buffers: with per-rank BatchNorm statistics
/// the running statistics legitimately differ between ranks), in store order.
pub fn params_hash(store: &ParamStore) -> u64 {
    let mut h = 0u64;
    for id in store.ids() {
        if store.kind(id) == Kind::Param {
            let t = fnv1a64_bytes(bytemuck::cast_slice(store.get(id).data()));
            h = fnv1a64_bytes(&[h.to_le_bytes(), t.to_le_bytes()].concat());
        }
    }
    h
}

/// The environment variable of [`NanInjection`].
pub const INJECT_NAN_ENV: &str = "TCDEPTH_INJECT_NAN";

/// A fault for checking the non-finite guard end to end: `TCDEPTH_INJECT_NAN=<rank>:<step>`
/// makes that rank's batch of that (0-based) step carry a NaN in its first input pixel, so its
/// forward pass fails as a diverged run's would, and every rank must stop at that step with the
/// last good checkpoint kept. Unset in normal use.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct NanInjection {
    pub rank: usize,
    pub step: u64,
}

impl NanInjection {
    /// The injection [`INJECT_NAN_ENV`] asks for, if set.
    ///
    /// # Errors
    /// [`crate::Error::Config`] naming the variable and its value when it is not `<rank>:<step>`.
    pub fn from_env() -> Result<Option<NanInjection>> {
        match std::env::var(INJECT_NAN_ENV) {
            Ok(v) => NanInjection::parse(&v).map(Some),
            Err(_) => Ok(None),
        }
    }

    /// Parses `<rank>:<step>`.
    ///
    /// # Errors
    /// As [`NanInjection::from_env`].
    pub fn parse(v: &str) -> Result<NanInjection> {
        let bad = || {
            crate::Error::Config(format!(
                "{INJECT_NAN_ENV}=`{v}`: expected <rank>:<step>, e.g. 1:3"
            ))
        };
        let (r, s) = v.split_once(':').ok_or_else(bad)?;
        Ok(NanInjection {
            rank: r.trim().parse().map_err(|_| bad())?,
            step: s.trim().parse().map_err(|_| bad())?,
        })
    }

    /// Poisons `batch` when this is the rank and step of the injection.
    pub fn apply(&self, batch: &mut crate::data::Batch, rank: usize, step: u64) {
        if rank == self.rank && step == self.step {
            for t in batch.color_aug.iter_mut().chain(batch.color.iter_mut()) {
                if let Some(v) = t.data_mut().first_mut() {
                    *v = f32::NAN;
                }
            }
        }
    }
}

#[cfg(test)]
mod injection_tests {
    use super::*;

    #[test]
    fn the_injection_is_parsed_or_refused_by_name() {
        assert_eq!(
            NanInjection::parse("1:3").unwrap(),
            NanInjection { rank: 1, step: 3 }
        );
        for bad in ["", "1", "a:3", "1:-2", "1:3:4"] {
            let e = NanInjection::parse(bad).unwrap_err().to_string();
            assert!(e.contains(INJECT_NAN_ENV) && e.contains(bad), "{e}");
        }
    }
}
