//! Attention at the model's shapes (spec §2.5–2.6): N = 24·80 = 1920 positions, d = 64, value
//! widths 64 and 512, forward and forward+backward, in local rayon pools of 1 and 2 threads; and
//! the spatial aggregation at C = 512, N = 1920.
//!
//! `cargo bench --bench attention -- --warm-up-time 1 --measurement-time 3`
//! (filter e.g. `-- attention/fwd`; set `TCDEPTH_BENCH_BATCH3=1` to add batch 3, and
//! `TCDEPTH_BENCH_COMPOSITE=1` to add the unfused compositions for comparison).
//!
//! `TCDEPTH_BENCH_CPU=1` times the 1-thread cases in *CPU time of the worker thread*
//! (`/proc/thread-self/schedstat`, updated at scheduler ticks — ±4 ms per ~300 ms sample) instead
//! of wall time: on the shared 2-core machine, wall time under a load average of ~14 measures the
//! other jobs more than this code. Multi-thread cases always use wall time.

use criterion::{Bencher, BenchmarkId, Criterion, criterion_group, criterion_main};
use std::hint::black_box;
use std::time::{Duration, Instant};
use tcdepth::autograd::ops::attention as att;
use tcdepth::{Tape, Tensor};

const N: usize = 1920;
const D: usize = 64;

fn pool(threads: usize) -> rayon::ThreadPool {
    rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()
        .unwrap()
}

/// CPU time consumed so far by the calling thread (Linux), if readable.
fn thread_cpu() -> Option<Duration> {
    let s = std::fs::read_to_string("/proc/thread-self/schedstat").ok()?;
    Some(Duration::from_nanos(
        s.split_whitespace().next()?.parse().ok()?,
    ))
}

/// Times `f` inside pool `p`: wall time, or worker-thread CPU time for 1-thread pools when
/// `TCDEPTH_BENCH_CPU=1`.
fn time_in(bch: &mut Bencher, p: &rayon::ThreadPool, f: impl Fn() + Sync) {
    let cpu = env("TCDEPTH_BENCH_CPU") && p.current_num_threads() == 1 && thread_cpu().is_some();
    bch.iter_custom(|iters| {
        p.install(|| {
            let (t0, c0) = (Instant::now(), thread_cpu());
            for _ in 0..iters {
                f();
            }
            match (cpu, c0, thread_cpu()) {
                (true, Some(a), Some(b)) => b - a,
                _ => t0.elapsed(),
            }
        })
    });
}

fn env(name: &str) -> bool {
    std::env::var(name).is_ok_and(|v| v == "1")
}

fn attention(c: &mut Criterion) {
    // As the binary does: reuse freed buffers instead of fresh zeroed pages.
    tcdepth::tensor::alloc::tune_allocator();
    let mut g = c.benchmark_group("attention");
    g.sample_size(10);
    let batches: &[usize] = if env("TCDEPTH_BENCH_BATCH3") {
        &[1, 3]
    } else {
        &[1]
    };
    let composite = env("TCDEPTH_BENCH_COMPOSITE");
    for &b in batches {
        for dv in [64, 512] {
            let q = Tensor::rand_normal(&[b, N, D], 0.0, 1.0, 1);
            let k = Tensor::rand_normal(&[b, N, D], 0.0, 1.0, 2);
            let v = Tensor::rand_normal(&[b, N, dv], 0.0, 1.0, 3);
            let seed = Tensor::rand_normal(&[b, N, dv], 0.0, 1.0, 4);
            let scale = 1.0 / (D as f32).sqrt();
            for threads in [1, 2] {
                let p = pool(threads);
                let id = format!("b{b}_dv{dv}_t{threads}");
                let fwd = |fused: bool| {
                    let tape = Tape::no_grad();
                    let (q, k, v) = (
                        tape.leaf(q.clone()),
                        tape.leaf(k.clone()),
                        tape.leaf(v.clone()),
                    );
                    let y = if fused {
                        q.attention(k, v, scale)
                    } else {
                        att::attention_composite(q, k, v, scale)
                    };
                    black_box(y.value().data()[0]);
                };
                let fwd_bwd = |fused: bool| {
                    let tape = Tape::new();
                    let (q, k, v) = (
                        tape.leaf(q.clone()),
                        tape.leaf(k.clone()),
                        tape.leaf(v.clone()),
                    );
                    let y = if fused {
                        q.attention(k, v, scale)
                    } else {
                        att::attention_composite(q, k, v, scale)
                    };
                    let gr = tape.backward_with(y, seed.clone());
                    black_box(gr.get(q).unwrap().data()[0]);
                };
                g.bench_function(BenchmarkId::new("fwd", &id), |bch| {
                    time_in(bch, &p, || fwd(true))
                });
                g.bench_function(BenchmarkId::new("fwd_bwd", &id), |bch| {
                    time_in(bch, &p, || fwd_bwd(true))
                });
                if composite {
                    g.bench_function(BenchmarkId::new("composite_fwd", &id), |bch| {
                        time_in(bch, &p, || fwd(false))
                    });
                    g.bench_function(BenchmarkId::new("composite_fwd_bwd", &id), |bch| {
                        time_in(bch, &p, || fwd_bwd(false))
                    });
                }
            }
        }
    }
    g.finish();
}

fn spatial(c: &mut Criterion) {
    let mut g = c.benchmark_group("spatial_aggregate");
    g.sample_size(10);
    let ch = 512;
    // Points like a back-projected 24×80 latent depth map (depth 1–20).
    let mut pts = Tensor::rand_uniform(&[1, 3, N], -1.0, 1.0, 5);
    for i in 0..N {
        let z = 10.5 + 9.5 * pts.at(&[0, 2, i]);
        pts.set(&[0, 0, i], pts.at(&[0, 0, i]) * z);
        pts.set(&[0, 1, i], pts.at(&[0, 1, i]) * 0.3 * z);
        pts.set(&[0, 2, i], z);
    }
    let v = Tensor::rand_normal(&[1, ch, N], 0.0, 1.0, 6);
    let seed = Tensor::rand_normal(&[1, ch, N], 0.0, 1.0, 7);
    for threads in [1, 2] {
        let p = pool(threads);
        let id = format!("c{ch}_n{N}_t{threads}");
        let dist = p.install(|| att::pairwise_distance(&pts));
        g.bench_function(BenchmarkId::new("pairwise_distance", &id), |bch| {
            time_in(bch, &p, || {
                black_box(att::pairwise_distance(&pts).data()[1]);
            })
        });
        g.bench_function(BenchmarkId::new("fwd", &id), |bch| {
            time_in(bch, &p, || {
                let tape = Tape::no_grad();
                let (v, d) = (tape.leaf(v.clone()), tape.constant(dist.clone()));
                black_box(v.spatial_aggregate(d, 0.25).value().data()[0]);
            })
        });
        g.bench_function(BenchmarkId::new("fwd_bwd", &id), |bch| {
            time_in(bch, &p, || {
                let tape = Tape::new();
                let (vv, d) = (tape.leaf(v.clone()), tape.constant(dist.clone()));
                let y = vv.spatial_aggregate(d, 0.25);
                let gr = tape.backward_with(y, seed.clone());
                black_box(gr.get(vv).unwrap().data()[0]);
            })
        });
    }
    g.finish();
}

criterion_group!(benches, attention, spatial);
criterion_main!(benches);
