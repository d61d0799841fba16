//! Single-thread convolution timings measured as **on-CPU time** of the worker thread
//! (`/proc/thread-self/schedstat`), next to wall time. On the shared 2-core machine other jobs
//! steal the core, so wall time overstates the kernel's cost; on-CPU time does not (cache
//! contention from the other jobs still shows).
//!
//! `[THREADS=n] [FWD_ONLY=1] [ALGO=direct|winograd|winograd4] cargo run --release --example
//! conv_cputime [filter]`: `ALGO` forces one algorithm for all three passes (where a shape
//! cannot use it, the default runs), else each pass runs the default (`conv::forward`, …).

use std::time::Instant;
use tcdepth::Tensor;
use tcdepth::tensor::kernels::conv::{self, Algo, Geom};

fn cpu_ns() -> u64 {
    std::fs::read_to_string("/proc/thread-self/schedstat")
        .ok()
        .and_then(|s| s.split_whitespace().next().and_then(|v| v.parse().ok()))
        .unwrap_or(0)
}

/// (name, input, weight, stride, padding, dilation).
type Shape = (&'static str, [usize; 4], [usize; 4], usize, usize, usize);

fn main() {
    // As the tcdepth binary does: freed buffers are reused instead of re-faulted from the OS.
    tcdepth::tensor::alloc::tune_allocator();
    let filter = std::env::args().nth(1).unwrap_or_default();
    // `FWD_ONLY=1`: time the forward alone (for profiling it with `perf record`).
    let fwd_only = std::env::var("FWD_ONLY").is_ok_and(|v| v == "1");
    let algo = match std::env::var("ALGO").as_deref() {
        Err(_) | Ok("") => None,
        Ok("direct") => Some(Algo::Direct),
        Ok("winograd") => Some(Algo::Winograd),
        Ok("winograd4") => Some(Algo::Winograd4),
        Ok(other) => {
            eprintln!("ALGO={other} is not one of direct, winograd, winograd4");
            std::process::exit(2);
        }
    };
    #[rustfmt::skip]
    let shapes: &[Shape] = &[
        ("3x3_64-64_96x320_b3", [3, 64, 96, 320], [64, 64, 3, 3], 1, 1, 1),
        ("3x3_512-512_d4_24x80_b3", [3, 512, 24, 80], [512, 512, 3, 3], 1, 4, 4),
        ("3x3_512-512_d2_24x80_b3", [3, 512, 24, 80], [512, 512, 3, 3], 1, 2, 2),
        ("3x3_512-512_d1_24x80_b3", [3, 512, 24, 80], [512, 512, 3, 3], 1, 1, 1),
        ("3x3_256-256_d2_24x80_b1", [1, 256, 24, 80], [256, 256, 3, 3], 1, 2, 2),
        ("7x7s2_3-16_192x640_b1", [1, 3, 192, 640], [16, 3, 7, 7], 2, 3, 1),
        ("wg_512-512_d2_48x160_b1", [1, 512, 48, 160], [512, 512, 3, 3], 1, 2, 2),
        ("wg_256-256_d2_48x160_b1", [1, 256, 48, 160], [256, 256, 3, 3], 1, 2, 2),
        ("wg_512-512_d1_12x40_b1", [1, 512, 12, 40], [512, 512, 3, 3], 1, 1, 1),
        ("wg_512-512_d1_6x20_b1", [1, 512, 6, 20], [512, 512, 3, 3], 1, 1, 1),
        ("wg_256-256_24x80_b3", [3, 256, 24, 80], [256, 256, 3, 3], 1, 1, 1),
        ("wg_128-128_24x80_b3", [3, 128, 24, 80], [128, 128, 3, 3], 1, 1, 1),
        ("wg_128-128_48x160_b3", [3, 128, 48, 160], [128, 128, 3, 3], 1, 1, 1),
        ("wg_256-128_48x160_b3", [3, 256, 48, 160], [128, 256, 3, 3], 1, 1, 1),
        ("wg_64-64_96x320_b3", [3, 64, 96, 320], [64, 64, 3, 3], 1, 1, 1),
        ("wg_128-64_96x320_b3", [3, 128, 96, 320], [64, 128, 3, 3], 1, 1, 1),
        ("wg_64-128_48x160_b3", [3, 64, 48, 160], [128, 64, 3, 3], 1, 1, 1),
        ("dispatch_32-32_96x320_b3", [3, 32, 98, 322], [32, 32, 3, 3], 1, 0, 1),
        ("dispatch_16-24_96x320_b3", [3, 16, 98, 322], [24, 16, 3, 3], 1, 0, 1),
        ("1x1_512-64_12x40_b1", [1, 512, 12, 40], [64, 512, 1, 1], 1, 0, 1),
        ("dispatch_16-1_192x640_b3", [3, 16, 194, 642], [1, 16, 3, 3], 1, 0, 1),
        ("dispatch_32-16_96x320_b3", [3, 32, 98, 322], [16, 32, 3, 3], 1, 0, 1),
        ("dispatch_64-16_96x320_b3", [3, 64, 98, 322], [16, 64, 3, 3], 1, 0, 1),
        ("dispatch_128-1_24x80_b3", [3, 128, 26, 82], [1, 128, 3, 3], 1, 0, 1),
        ("dispatch_64-8_48x160_b3", [3, 64, 50, 162], [8, 64, 3, 3], 1, 0, 1),
        ("1x1_512-64_24x80_b1", [1, 512, 24, 80], [64, 512, 1, 1], 1, 0, 1),
        ("1x1_512-512_24x80_b3", [3, 512, 24, 80], [512, 512, 1, 1], 1, 0, 1),
        ("1x1_1024-512_24x80_b1", [1, 1024, 24, 80], [512, 1024, 1, 1], 1, 0, 1),
        ("3x3_32-16_reflpad_192x640_b3", [3, 32, 194, 642], [16, 32, 3, 3], 1, 0, 1),
    ];
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(
            std::env::var("THREADS")
                .ok()
                .and_then(|t| t.parse().ok())
                .unwrap_or(1),
        )
        .build()
        .unwrap();
    println!("| shape | pass | wall ms | on-CPU ms | GFLOP/s (on-CPU) |");
    println!("|---|---|---|---|---|");
    for &(name, xs, ws, s, p, d) in shapes {
        if !name.contains(&filter) {
            continue;
        }
        let g = Geom::new(xs, ws, (s, s), (p, p), (d, d)).unwrap();
        let x = Tensor::rand_uniform(&xs, -1.0, 1.0, 1);
        let w = Tensor::rand_uniform(&ws, -0.1, 0.1, 2);
        let gy = Tensor::rand_uniform(&[g.n, g.o, g.oh, g.ow], -1.0, 1.0, 4);
        let fwd = || match algo {
            Some(a) => conv::forward_with(a, &g, x.data(), w.data(), None),
            None => conv::forward(&g, x.data(), w.data(), None),
        };
        let bwd_input = |dx: &mut [f32]| match algo {
            Some(a) => conv::backward_input_with(a, &g, gy.data(), w.data(), dx),
            None => conv::backward_input(&g, gy.data(), w.data(), dx),
        };
        let bwd_weight = |dw: &mut [f32]| match algo {
            Some(a) => conv::backward_weight_with(a, &g, gy.data(), x.data(), dw),
            None => conv::backward_weight(&g, gy.data(), x.data(), dw),
        };
        let bwd = || {
            let mut dx = vec![0.0f32; x.numel()];
            let mut dw = vec![0.0f32; w.numel()];
            bwd_input(&mut dx);
            bwd_weight(&mut dw);
        };
        let time = |f: &(dyn Fn() + Sync)| {
            pool.install(|| {
                // Warm-up, then enough repetitions for ≥ 0.5 s of on-CPU time (schedstat is
                // updated at scheduler ticks, so short single runs read as 0); means per run.
                let c = cpu_ns();
                f();
                let first = ((cpu_ns() - c) as f64 / 1e9).max(1e-3);
                let reps = ((0.5 / first).ceil() as usize).clamp(5, 500);
                let (t, c) = (Instant::now(), cpu_ns());
                for _ in 0..reps {
                    f();
                }
                (
                    t.elapsed().as_secs_f64() * 1e3 / reps as f64,
                    (cpu_ns() - c) as f64 / 1e6 / reps as f64,
                )
            })
        };
        let (fw, fc) = time(&|| {
            fwd();
        });
        if fwd_only {
            let gf = 2.0 * g.macs() as f64 / fc / 1e6;
            println!("| {name} | fwd | {fw:.2} | {fc:.2} | {gf:.1} |");
            continue;
        }
        let (bw, bc) = time(&bwd);
        let (_, dxc) = time(&|| {
            let mut dx = vec![0.0f32; x.numel()];
            bwd_input(&mut dx);
        });
        let (_, dwc) = time(&|| {
            let mut dw = vec![0.0f32; w.numel()];
            bwd_weight(&mut dw);
        });
        let gf = |flops: f64, ms: f64| flops / ms / 1e6;
        let m = g.macs() as f64;
        println!(
            "| {name} | fwd | {fw:.2} | {fc:.2} | {:.1} |",
            gf(2.0 * m, fc)
        );
        println!(
            "| {name} | bwd (dx+dw) | {bw:.2} | {bc:.2} | {:.1} |",
            gf(4.0 * m, bc)
        );
        println!(
            "| {name} | bwd dx | – | {dxc:.2} | {:.1} |",
            gf(2.0 * m, dxc)
        );
        println!(
            "| {name} | bwd dw | – | {dwc:.2} | {:.1} |",
            gf(2.0 * m, dwc)
        );
        println!(
            "| {name} | fwd+bwd | {:.2} | {:.2} | {:.1} |",
            fw + bw,
            fc + bc,
            gf(6.0 * m, fc + bc)
        );
    }
}
