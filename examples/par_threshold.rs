//! Measures where splitting an elementwise kernel over rayon starts to pay off (the
//! `PAR_MIN_ELEMS` threshold in `tensor::kernels`): time of a sigmoid over n elements on the calling
//! thread versus in CHUNK-sized pieces on a 2-thread pool.
//!
//! `cargo run --release --example par_threshold`

use std::time::Instant;

use rayon::prelude::*;
use tcdepth::tensor::kernels::CHUNK;
use tcdepth::tensor::kernels::elementwise::{Unary, unary_into};

fn best_of(reps: usize, mut f: impl FnMut()) -> f64 {
    (0..reps)
        .map(|_| {
            let t = Instant::now();
            f();
            t.elapsed().as_secs_f64()
        })
        .fold(f64::INFINITY, f64::min)
}

fn main() {
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(2)
        .build()
        .unwrap();
    let one = rayon::ThreadPoolBuilder::new()
        .num_threads(1)
        .build()
        .unwrap();
    println!("{:>9} {:>12} {:>12}", "n", "serial µs", "2 threads µs");
    for n in [2048usize, 8192, 16384, 32768, 65536, 131072, 524288] {
        let x: Vec<f32> = (0..n).map(|i| (i % 97) as f32 * 0.01 - 0.5).collect();
        let mut y = vec![0.0f32; n];
        // A 1-thread pool keeps `unary_into` on one thread at every size.
        let serial = best_of(200, || {
            one.install(|| unary_into(Unary::Sigmoid, &x, &mut y))
        });
        let par = best_of(200, || {
            pool.install(|| {
                y.par_chunks_mut(CHUNK / 4)
                    .zip(x.par_chunks(CHUNK / 4))
                    .for_each(|(y, x)| unary_into(Unary::Sigmoid, x, y))
            })
        });
        println!("{n:>9} {:>12.1} {:>12.1}", serial * 1e6, par * 1e6);
    }
}
