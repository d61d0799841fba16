//! Measures this core's FP32 FMA peak (AVX-512, 24 independent accumulators, no memory traffic)
//! as on-CPU time (`/proc/thread-self/schedstat`) and wall time.
//!
//! `cargo run --release --example fma_peak`

use std::time::Instant;

fn cpu_ns() -> u64 {
    std::fs::read_to_string("/proc/thread-self/schedstat")
        .ok()
        .and_then(|s| s.split_whitespace().next().and_then(|v| v.parse().ok()))
        .unwrap_or(0)
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
fn fma_loop(iters: usize) -> f32 {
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

fn main() {
    #[cfg(target_arch = "x86_64")]
    if std::arch::is_x86_feature_detected!("avx512f") {
        let iters = 50_000_000;
        let mut best = (f64::MAX, f64::MAX);
        for _ in 0..5 {
            let (t, c) = (Instant::now(), cpu_ns());
            // SAFETY: AVX-512F detected above.
            let r = unsafe { fma_loop(iters) };
            std::hint::black_box(r);
            best.0 = best.0.min(t.elapsed().as_secs_f64());
            best.1 = best.1.min((cpu_ns() - c) as f64 * 1e-9);
        }
        let flops = (iters * 24 * 16 * 2) as f64;
        println!(
            "AVX-512 FMA peak: {:.1} GFLOP/s on-CPU, {:.1} GFLOP/s wall",
            flops / best.1 / 1e9,
            flops / best.0 / 1e9
        );
    }
}
