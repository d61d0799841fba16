//! Measures the FP32 FMA peak of every SIMD level this CPU can run (AVX2 + FMA, and AVX-512F when
//! present), on one core and on all cores at once: independent FMA chains with no memory traffic,
//! enough of them to cover the FMA latency on two ports. One core is timed as on-CPU time
//! (`/proc/thread-self/schedstat`) and wall time; all cores as wall time of one thread per core
//! started together (best of five rounds).
//!
//! `cargo run --release --example fma_peak`

use std::time::Instant;

fn cpu_ns() -> u64 {
    std::fs::read_to_string("/proc/thread-self/schedstat")
        .ok()
        .and_then(|s| s.split_whitespace().next().and_then(|v| v.parse().ok()))
        .unwrap_or(0)
}

/// 24 zmm chains of `iters` FMAs each (24 · 16 lanes · 2 FLOP per iteration).
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
fn fma_loop_avx512(iters: usize) -> f32 {
    use std::arch::x86_64::*;
    let mut acc = [_mm512_set1_ps(0.0); 24];
    let a = _mm512_set1_ps(0.999_999);
    let b = _mm512_set1_ps(1e-7);
    for _ in 0..iters {
        for v in acc.iter_mut() {
            *v = _mm512_fmadd_ps(*v, a, b);
        }
    }
    let mut s = _mm512_setzero_ps();
    for v in acc {
        s = _mm512_add_ps(s, v);
    }
    _mm512_reduce_add_ps(s)
}

/// 12 ymm chains of `iters` FMAs each (12 · 8 lanes · 2 FLOP per iteration): enough for two FMA
/// ports of latency up to 6, leaving registers for the constants.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
fn fma_loop_avx2(iters: usize) -> f32 {
    use std::arch::x86_64::*;
    let mut acc = [_mm256_set1_ps(0.0); 12];
    let a = _mm256_set1_ps(0.999_999);
    let b = _mm256_set1_ps(1e-7);
    for _ in 0..iters {
        for v in acc.iter_mut() {
            *v = _mm256_fmadd_ps(*v, a, b);
        }
    }
    let mut s = _mm256_setzero_ps();
    for v in acc {
        s = _mm256_add_ps(s, v);
    }
    let mut l = [0.0f32; 8];
    // SAFETY: `l` holds 8 floats.
    unsafe { _mm256_storeu_ps(l.as_mut_ptr(), s) };
    l.iter().sum()
}

/// One level: its name, the loop, and FLOPs per iteration of the loop.
struct Level {
    name: &'static str,
    run: fn(usize) -> f32,
    flops_per_iter: usize,
}

fn levels() -> Vec<Level> {
    let mut v = Vec::new();
    #[cfg(target_arch = "x86_64")]
    {
        if std::arch::is_x86_feature_detected!("avx2") && std::arch::is_x86_feature_detected!("fma")
        {
            v.push(Level {
                name: "AVX2",
                // SAFETY: AVX2 and FMA detected above.
                run: |n| unsafe { fma_loop_avx2(n) },
                flops_per_iter: 12 * 8 * 2,
            });
        }
        if std::arch::is_x86_feature_detected!("avx512f") {
            v.push(Level {
                name: "AVX-512F",
                // SAFETY: AVX-512F detected above.
                run: |n| unsafe { fma_loop_avx512(n) },
                flops_per_iter: 24 * 16 * 2,
            });
        }
    }
    v
}

fn main() {
    let levels = levels();
    if levels.is_empty() {
        println!(
            "no FMA level this example can measure on this CPU (it needs x86-64 with AVX2 + FMA)"
        );
        return;
    }
    let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
    let iters = 50_000_000;
    for l in &levels {
        let flops = (iters * l.flops_per_iter) as f64;
        let mut best = (f64::MAX, f64::MAX);
        for _ in 0..5 {
            let (t, c) = (Instant::now(), cpu_ns());
            std::hint::black_box((l.run)(std::hint::black_box(iters)));
            best.0 = best.0.min(t.elapsed().as_secs_f64());
            best.1 = best.1.min((cpu_ns() - c) as f64 * 1e-9);
        }
        println!(
            "{} FMA peak, 1 core: {:.1} GFLOP/s on-CPU, {:.1} GFLOP/s wall",
            l.name,
            flops / best.1 / 1e9,
            flops / best.0 / 1e9
        );
        let mut wall = f64::MAX;
        for _ in 0..5 {
            let t = Instant::now();
            std::thread::scope(|s| {
                for _ in 0..cores {
                    s.spawn(|| std::hint::black_box((l.run)(std::hint::black_box(iters))));
                }
            });
            wall = wall.min(t.elapsed().as_secs_f64());
        }
        println!(
            "{} FMA peak, {cores} cores: {:.1} GFLOP/s wall ({:.1} per core)",
            l.name,
            cores as f64 * flops / wall / 1e9,
            flops / wall / 1e9
        );
    }
}
