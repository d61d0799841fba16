//! Scratch: CPU time (load-independent) of the vision and attention kernels, single-threaded.
//! `cargo run --release --example vision_cpu_time [filter]`.
use tcdepth::Tensor;
use tcdepth::tensor::kernels::attention as att;
use tcdepth::tensor::kernels::grid_sample::{self as gs, Dims, Padding};
use tcdepth::tensor::kernels::ssim;

/// Process CPU time in seconds (`CLOCK_PROCESS_CPUTIME_ID`: nanosecond resolution, where
/// `/proc/self/stat` counts 10 ms ticks).
fn cpu() -> f64 {
    let mut ts = libc::timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // SAFETY: `ts` is a valid, writable timespec.
    let rc = unsafe { libc::clock_gettime(libc::CLOCK_PROCESS_CPUTIME_ID, &mut ts) };
    assert_eq!(rc, 0, "clock_gettime");
    ts.tv_sec as f64 + ts.tv_nsec as f64 * 1e-9
}

fn time(label: &str, iters: usize, mut f: impl FnMut()) {
    // `vision_cpu_time [filter]`: only the cases whose label contains `filter`.
    if let Some(pat) = std::env::args().nth(1)
        && !label.contains(pat.as_str())
    {
        return;
    }
    f();
    let (c0, t0) = (cpu(), std::time::Instant::now());
    for _ in 0..iters {
        f();
    }
    let (c1, t1) = (cpu(), t0.elapsed().as_secs_f64());
    println!(
        "{label}: cpu {:.3} ms/iter, wall {:.3} ms/iter",
        (c1 - c0) * 1e3 / iters as f64,
        t1 * 1e3 / iters as f64
    );
}

fn main() {
    // As the binary and the benchmarks do: reuse freed buffers instead of fresh zeroed pages.
    tcdepth::tensor::alloc::tune_allocator();
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(1)
        .build()
        .unwrap();
    pool.install(|| {
        let (h, w) = (192, 640);
        let d = Dims {
            n: 1,
            c: 3,
            hi: h,
            wi: w,
            ho: h,
            wo: w,
        };
        let img = Tensor::rand_uniform(&[3 * h * w], 0.0, 1.0, 1).into_vec();
        let mut grid = Vec::new();
        for i in 0..h {
            for j in 0..w {
                grid.push(0.98 * (2.0 * j as f32 / (w - 1) as f32 - 1.0) + 0.003);
                grid.push(0.98 * (2.0 * i as f32 / (h - 1) as f32 - 1.0) + 0.01);
            }
        }
        let gout = Tensor::rand_normal(&[3 * h * w], 0.0, 1.0, 2).into_vec();
        let mut gi = vec![0.0f32; img.len()];
        let mut gg = vec![0.0f32; grid.len()];
        let n = 200;
        time("grid_sample fwd", 2 * n, || {
            std::hint::black_box(gs::forward(&d, &img, &grid, Padding::Border, true));
        });
        time("grid_sample bwd", 2 * n, || {
            gs::backward(
                &d,
                &img,
                &grid,
                &gout,
                Padding::Border,
                true,
                Some(&mut gi),
                Some(&mut gg),
            )
        });
        // The two halves of the backward on their own (where the time goes).
        time("grid_sample bwd-image-only", 2 * n, || {
            gs::backward(
                &d,
                &img,
                &grid,
                &gout,
                Padding::Border,
                true,
                Some(&mut gi),
                None,
            )
        });
        time("grid_sample bwd-grid-only", 2 * n, || {
            gs::backward(
                &d,
                &img,
                &grid,
                &gout,
                Padding::Border,
                true,
                None,
                Some(&mut gg),
            )
        });
        let y = Tensor::rand_uniform(&[3 * h * w], 0.0, 1.0, 3).into_vec();
        let mut dx = vec![0.0f32; img.len()];
        let mut dy = vec![0.0f32; img.len()];
        time("ssim fwd", n, || {
            std::hint::black_box(ssim::forward(&img, &y, h, w));
        });
        time("ssim bwd", n / 4, || {
            ssim::backward(&img, &y, &gout, h, w, Some(&mut dx), Some(&mut dy))
        });
        // Fused attention forward at the model's shape (N = 24·80, d = 64), value widths 64, 512.
        for dv in [64, 512] {
            let nn = 1920;
            let dims = att::AttnDims {
                batch: 1,
                nq: nn,
                nk: nn,
                d: 64,
                dv,
            };
            let q = Tensor::rand_normal(&[nn * 64], 0.0, 1.0, 5).into_vec();
            let k = Tensor::rand_normal(&[nn * 64], 0.0, 1.0, 6).into_vec();
            let v = Tensor::rand_normal(&[nn * dv], 0.0, 1.0, 7).into_vec();
            time(&format!("attention fwd dv{dv}"), 4000 / dv, || {
                std::hint::black_box(att::attention_forward(&q, &k, &v, dims, 0.125));
            });
        }
    });
}
