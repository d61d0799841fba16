//! Reductions across the processes ("ranks") of a data-parallel job.
//!
//! In data-parallel training every rank holds one shard of the global batch. A few quantities of
//! the objective are statistics of the *whole* batch rather than of one sample: BatchNorm's
//! channel mean and variance (with `--sync-bn`), the number of pixels a masked mean divides by,
//! the cycle mask's percentile. The ops and losses that compute them take an optional
//! [`Collective`] and, when it is given, reduce their per-shard sums over every rank before
//! using them, so that N ranks at batch b compute what one process computes at batch N·b.
//!
//! The trait lives here, below the ops, so that autograd, nn and loss can use it without knowing
//! about MPI; the MPI implementation lives in `crate::train::mpi` (feature `mpi`).

/// Collective reductions over the ranks of a job. Every rank must call the same methods with the
/// same lengths in the same order (MPI's rule for collectives); the results are identical on
/// every rank.
pub trait Collective {
    /// This process's rank, `0..size()`.
    fn rank(&self) -> usize;
    /// Number of ranks.
    fn size(&self) -> usize;
    /// Replaces `v` by the element-wise sum of every rank's `v`.
    fn sum_f64(&self, v: &mut [f64]);
    /// Every rank's `local` concatenated in rank order (all ranks pass the same length).
    fn gather_f32(&self, local: &[f32]) -> Vec<f32>;
}
