//! All-reduce bandwidth of this machine's MPI (feature `mpi`), for the data-parallel scale model
//! in BENCHMARKS.md: the time of one blocking `MPI_Allreduce` (f32 sum) of the gradient of the
//! published networks, in one message and in DDP-sized buckets.
//!
//! `cargo build --release --features mpi --example allreduce`
//! `mpirun --allow-run-as-root -np 2 target/release/examples/allreduce [MB] [reps]`

use std::time::Instant;

use mpi::collective::SystemOperation;
use mpi::traits::{Communicator, CommunicatorCollectives};

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let mb: f64 = args.get(1).and_then(|s| s.parse().ok()).unwrap_or(171.0);
    let reps: usize = args.get(2).and_then(|s| s.parse().ok()).unwrap_or(5);
    let universe = mpi::initialize().expect("MPI_Init");
    let world = universe.world();
    let n = (mb * 1e6 / 4.0) as usize;
    let send = vec![1.0f32; n];
    let mut recv = vec![0.0f32; n];
    let mut time = |bucket: usize| {
        let mut best = f64::INFINITY;
        for _ in 0..reps {
            world.barrier();
            let t = Instant::now();
            for (s, r) in send.chunks(bucket).zip(recv.chunks_mut(bucket)) {
                world.all_reduce_into(s, r, SystemOperation::sum());
            }
            best = best.min(t.elapsed().as_secs_f64());
        }
        best
    };
    let whole = time(n);
    let bucketed = time((25 << 20) / 4);
    if world.rank() == 0 {
        let p = world.size();
        // A ring all-reduce moves 2(p−1)/p of the data through each rank's link.
        let bus = |t: f64| 2.0 * (p as f64 - 1.0) / p as f64 * mb / t / 1e3;
        println!("ranks {p}, {mb} MB of f32, best of {reps}:");
        println!(
            "  one message    {:8.1} ms  ({:.2} GB/s bus bandwidth)",
            1e3 * whole,
            bus(whole)
        );
        println!(
            "  25 MiB buckets {:8.1} ms  ({:.2} GB/s bus bandwidth)",
            1e3 * bucketed,
            bus(bucketed)
        );
    }
}
