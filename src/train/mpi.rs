//! Data-parallel training over MPI (feature `mpi`): `mpirun -np N tcdepth train …`.
//!
//! * [`Mpi::from_env`] starts MPI when the process was launched by `mpirun` (OpenMPI's
//!   `OMPI_COMM_WORLD_SIZE`, PMIx's `PMIX_RANK`, MPICH's `PMI_SIZE`); a plain `tcdepth train`
//!   stays a single process and never touches MPI.
//! * [`World`] is the [`Collective`] of `MPI_COMM_WORLD` (blocking `MPI_Allreduce` /
//!   `MPI_Allgather`) used for the objective's batch-wide sums and `--sync-bn`.
//! * [`MpiSync`] is the [`GradientSync`]: as the backward pass finishes parameter gradients
//!   (reverse order of first use) it copies them into buckets of `bucket_bytes`, and starts a
//!   non-blocking `MPI_Iallreduce` on each full bucket while the backward pass goes on (DDP's
//!   gradient buckets); every hook call also tests the outstanding requests, which is what lets
//!   OpenMPI progress them without a progress thread. After the backward pass it starts the last
//!   bucket, waits for all, and writes `sum / N` back into the gradients. The time spent in that
//!   wait is the communication the backward pass did not hide ([`MpiSync::report`]).
//!
//! Element `i` of a bucket is summed over the ranks by MPI in an order that depends only on N
//! and the message size, and every rank receives the same sum, so every rank applies the same
//! Adam update; [`GradientSync::check_identical`] verifies it with a hash of the parameters.
//!
//! Failure: a rank whose forward pass fails tells the others through [`GradientSync::agree`], so
//! all ranks stop at the same step with an error; a rank that dies makes `mpirun` end the job
//! (rank 0 writes its checkpoint atomically, so the last good one stays). On error the process
//! must exit without `MPI_Finalize` ([`Mpi::abandon`]), which would wait for the other ranks.

use std::ffi::c_int;
use std::rc::Rc;
use std::time::Instant;

use mpi::collective::SystemOperation;
use mpi::datatype::Equivalence;
use mpi::environment::Universe;
use mpi::ffi;
use mpi::raw::AsRaw;
use mpi::topology::SimpleCommunicator;
use mpi::traits::{Communicator, CommunicatorCollectives};

use crate::autograd::Grads;
use crate::autograd::collective::Collective;
use crate::error::{Error, Result};
use crate::nn::{ParamId, ParamStore};
use crate::tensor::Tensor;

use super::dist::{GradientSync, params_hash};
use super::trainer::Terms;

/// Default gradient bucket size (PyTorch DDP's `bucket_cap_mb` default, 25 MiB).
pub const DEFAULT_BUCKET_BYTES: usize = 25 << 20;

/// True when this process was started by an MPI launcher.
pub fn launched_by_mpirun() -> bool {
    ["OMPI_COMM_WORLD_SIZE", "PMIX_RANK", "PMI_SIZE"]
        .iter()
        .any(|k| std::env::var_os(k).is_some())
}

/// The MPI environment of a job: initialised once, finalised when dropped.
pub struct Mpi {
    universe: Option<Universe>,
}

impl Mpi {
    /// Initialises MPI when launched by `mpirun` (`None` otherwise). Only the calling thread
    /// makes MPI calls (`MPI_THREAD_FUNNELED`; rayon's workers never do).
    ///
    /// # Errors
    /// [`Error::Config`] when MPI cannot be initialised.
    pub fn from_env() -> Result<Option<Mpi>> {
        if !launched_by_mpirun() {
            return Ok(None);
        }
        let (universe, _level) = mpi::initialize_with_threading(mpi::Threading::Funneled)
            .ok_or_else(|| {
                Error::Config("MPI: MPI_Init_thread failed or MPI was already initialised".into())
            })?;
        Ok(Some(Mpi {
            universe: Some(universe),
        }))
    }

    /// `MPI_COMM_WORLD`.
    ///
    /// # Panics
    /// After [`Mpi::abandon`].
    pub fn world(&self) -> World {
        World {
            comm: self
                .universe
                .as_ref()
                .expect("MPI environment in use")
                .world(),
        }
    }

    /// Leaves MPI without `MPI_Finalize`: after an error, finalising would wait for ranks that
    /// may never get there; exiting lets `mpirun` end the job.
    pub fn abandon(mut self) {
        std::mem::forget(self.universe.take());
    }
}

/// `MPI_COMM_WORLD` as a [`Collective`].
pub struct World {
    comm: SimpleCommunicator,
}

impl World {
    /// The communicator.
    pub fn comm(&self) -> &SimpleCommunicator {
        &self.comm
    }

    /// Every rank's `v` in rank order.
    pub fn gather_u64(&self, v: u64) -> Vec<u64> {
        let mut out = vec![0u64; self.size()];
        self.comm.all_gather_into(&v, &mut out[..]);
        out
    }
}

impl Collective for World {
    fn rank(&self) -> usize {
        self.comm.rank() as usize
    }
    fn size(&self) -> usize {
        self.comm.size() as usize
    }
    fn sum_f64(&self, v: &mut [f64]) {
        let send = v.to_vec();
        self.comm
            .all_reduce_into(&send[..], v, SystemOperation::sum());
    }
    fn gather_f32(&self, local: &[f32]) -> Vec<f32> {
        let mut out = vec![0f32; local.len() * self.size()];
        self.comm.all_gather_into(local, &mut out[..]);
        out
    }
}

/// A bucket of gradients being summed: `send` holds this rank's, `recv` receives the sum.
struct Bucket {
    send: Vec<f32>,
    recv: Vec<f32>,
    request: ffi::MPI_Request,
    done: bool,
}

/// Where one parameter's gradient sits in the buckets.
struct Slot {
    id: ParamId,
    bucket: usize,
    offset: usize,
    len: usize,
}

/// Communication totals over the steps of a run.
#[derive(Clone, Copy, Debug, Default)]
pub struct CommStats {
    /// Steps synchronised.
    pub steps: u64,
    /// Gradient bytes all-reduced per step (the last step's).
    pub bytes_per_step: usize,
    /// Buckets per step (the last step's).
    pub buckets_per_step: usize,
    /// Seconds spent after the backward pass waiting for the all-reduces (not hidden), summed.
    pub exposed_seconds: f64,
    /// Seconds from the first bucket's start to the end of the backward pass (the window in
    /// which communication can hide), summed.
    pub overlap_window_seconds: f64,
}

/// DDP-style gradient averaging over `MPI_COMM_WORLD` (see the module doc).
pub struct MpiSync {
    world: Rc<World>,
    bucket_elems: usize,
    filling: Vec<f32>,
    buckets: Vec<Bucket>,
    slots: Vec<Slot>,
    first_start: Option<Instant>,
    stats: CommStats,
}

impl MpiSync {
    /// Averaging over every rank of `world` with buckets of about `bucket_bytes` (a gradient
    /// larger than that is a bucket of its own).
    pub fn new(world: World, bucket_bytes: usize) -> MpiSync {
        MpiSync {
            world: Rc::new(world),
            bucket_elems: (bucket_bytes / 4).max(1),
            filling: Vec::new(),
            buckets: Vec::new(),
            slots: Vec::new(),
            first_start: None,
            stats: CommStats::default(),
        }
    }

    /// The totals so far.
    pub fn stats(&self) -> CommStats {
        self.stats
    }

    fn start_bucket(&mut self) {
        if self.filling.is_empty() {
            return;
        }
        let send = std::mem::take(&mut self.filling);
        let mut bucket = Bucket {
            recv: vec![0.0; send.len()],
            send,
            // SAFETY: an MPI_Request is a plain handle; it is written by MPI_Iallreduce below.
            request: unsafe { std::mem::zeroed() },
            done: false,
        };
        let count = c_int::try_from(bucket.send.len()).expect("bucket of fewer than 2³¹ floats");
        // SAFETY: both buffers live in `self.buckets` (their heap storage never moves) until
        // the request completes in `finish`, which waits for every request before touching them.
        unsafe {
            ffi::MPI_Iallreduce(
                bucket.send.as_ptr().cast(),
                bucket.recv.as_mut_ptr().cast(),
                count,
                f32::equivalent_datatype().as_raw(),
                SystemOperation::sum().as_raw(),
                self.world.comm.as_raw(),
                &mut bucket.request,
            );
        }
        self.first_start.get_or_insert_with(Instant::now);
        self.buckets.push(bucket);
    }

    /// Lets MPI progress the outstanding requests (OpenMPI moves non-blocking collectives
    /// forward only inside MPI calls).
    fn progress(&mut self) {
        for b in self.buckets.iter_mut().filter(|b| !b.done) {
            let mut flag: c_int = 0;
            // SAFETY: a live request of this rank; MPI_Test frees it when complete.
            unsafe {
                ffi::MPI_Test(&mut b.request, &mut flag, ffi::RSMPI_STATUS_IGNORE);
            }
            b.done = flag != 0;
            if !b.done {
                // Later buckets were started later; testing them now would mostly fail.
                break;
            }
        }
    }
}

impl GradientSync for MpiSync {
    fn rank(&self) -> usize {
        self.world.rank()
    }
    fn ranks(&self) -> usize {
        self.world.size()
    }
    fn collective(&self) -> Option<Rc<dyn Collective>> {
        Some(self.world.clone())
    }

    fn agree(&mut self, local: Result<Terms>) -> Result<Terms> {
        let (rank, n) = (self.rank(), self.ranks());
        let mut failed = vec![0.0f64; n];
        if local.is_err() {
            failed[rank] = 1.0;
        }
        self.world.sum_f64(&mut failed);
        if let Some(first) = failed.iter().position(|&f| f > 0.0) {
            return Err(match local {
                Err(Error::Numeric(m)) => Error::Numeric(format!("rank {rank} of {n}: {m}")),
                Err(e) => e,
                Ok(_) => Error::Numeric(format!(
                    "rank {first} of {n} failed its forward pass (its own message names the \
                     term); every rank stopped at the same step"
                )),
            });
        }
        let mut terms = local?;
        let mut v: Vec<f64> = terms.iter().map(|t| t.1 as f64).collect();
        self.world.sum_f64(&mut v);
        for (t, s) in terms.iter_mut().zip(v) {
            t.1 = (s / n as f64) as f32;
        }
        Ok(terms)
    }

    fn gradient_ready(&mut self, id: ParamId, grad: &Tensor) {
        self.slots.push(Slot {
            id,
            bucket: self.buckets.len(),
            offset: self.filling.len(),
            len: grad.numel(),
        });
        self.filling.extend_from_slice(grad.data());
        if self.filling.len() >= self.bucket_elems {
            self.start_bucket();
        }
        self.progress();
    }

    fn finish(&mut self, grads: &mut Grads) -> Result<()> {
        let backward_end = Instant::now();
        self.start_bucket();
        let mut requests: Vec<ffi::MPI_Request> = self
            .buckets
            .iter()
            .filter(|b| !b.done)
            .map(|b| b.request)
            .collect();
        // SAFETY: the requests are live (not yet completed) requests of this rank.
        unsafe {
            ffi::MPI_Waitall(
                requests.len() as c_int,
                requests.as_mut_ptr(),
                ffi::RSMPI_STATUSES_IGNORE,
            );
        }
        let waited = backward_end.elapsed().as_secs_f64();
        let window = self
            .first_start
            .take()
            .map_or(0.0, |t| (backward_end - t).as_secs_f64());
        let buckets = std::mem::take(&mut self.buckets);
        let slots = std::mem::take(&mut self.slots);
        let inv = 1.0 / self.ranks() as f32;
        let mut bytes = 0;
        for s in &slots {
            let g = grads.param_mut(s.id).ok_or_else(|| {
                Error::Numeric(format!(
                    "gradient all-reduce: parameter #{} has no gradient slot",
                    s.id.index()
                ))
            })?;
            let src = &buckets[s.bucket].recv[s.offset..s.offset + s.len];
            for (d, &v) in g.data_mut().iter_mut().zip(src) {
                *d = v * inv;
            }
            bytes += 4 * s.len;
        }
        self.stats.steps += 1;
        self.stats.bytes_per_step = bytes;
        self.stats.buckets_per_step = buckets.len();
        self.stats.exposed_seconds += waited;
        self.stats.overlap_window_seconds += window;
        Ok(())
    }

    fn check_identical(&mut self, store: &ParamStore, step: u64) -> Result<()> {
        let hashes = self.world.gather_u64(params_hash(store));
        if hashes.iter().all(|&h| h == hashes[0]) {
            return Ok(());
        }
        let list: Vec<String> = hashes
            .iter()
            .enumerate()
            .map(|(r, h)| format!("rank {r} {h:016x}"))
            .collect();
        Err(Error::Numeric(format!(
            "after step {step} the parameters differ between ranks ({}); every rank must apply \
             the same update",
            list.join(", ")
        )))
    }

    fn report(&self) -> Option<String> {
        let s = self.stats;
        let steps = s.steps.max(1) as f64;
        Some(format!(
            "{} ranks: {:.1} MB of gradients per step in {} bucket(s); {:.1} ms per step waited \
             for the all-reduce after the backward pass ({:.1} ms of backward ran after the \
             first bucket started), over {} steps",
            self.ranks(),
            s.bytes_per_step as f64 / 1e6,
            s.buckets_per_step,
            1e3 * s.exposed_seconds / steps,
            1e3 * s.overlap_window_seconds / steps,
            s.steps
        ))
    }
}

/// How a job starts.
#[derive(Clone, Copy, Debug)]
pub struct Resume {
    /// Continue from `<out>/checkpoint.safetensors`.
    pub resume: bool,
    /// Refuse options that differ from the checkpoint's (`--resume` without `--force-resume`).
    pub check: bool,
}

/// Runs `tcdepth train` as one rank of the MPI job `job`: with one rank exactly the plain
/// trainer (bit-identical), with more [`MpiSync`] over `MPI_COMM_WORLD`. `opts.ranks` is set
/// from the job. On error MPI is left without finalising ([`Mpi::abandon`]).
///
/// # Errors
/// As [`train_with`](super::trainer::train_with).
pub fn train_job(
    job: Mpi,
    mut opts: super::TrainOptions,
    resume: Resume,
    bucket_bytes: usize,
) -> Result<super::TrainSummary> {
    let world = job.world();
    opts.ranks = world.size();
    let result = (|| {
        if resume.check {
            opts.validate()?;
            super::resume::check_resume(&super::trainer::checkpoint_path(&opts.out), &opts)?;
        }
        if opts.ranks == 1 {
            return super::train(&opts, resume.resume);
        }
        let mut sync = MpiSync::new(world, bucket_bytes);
        super::trainer::train_with(&opts, resume.resume, &mut sync)
    })();
    match result {
        Ok(s) => {
            drop(job);
            Ok(s)
        }
        Err(e) => {
            job.abandon();
            Err(e)
        }
    }
}
