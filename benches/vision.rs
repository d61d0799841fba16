//! Vision-op benchmarks at the model's real shapes: bilinear grid_sample on 3×192×640 (batch 1
//! and 3) and the fused SSIM on 3×192×640, forward and forward+backward, at 1 and 2 threads.
//!
//! `cargo bench --bench vision` (figures in BENCHMARKS.md, "Vision ops").

use criterion::{Criterion, criterion_group, criterion_main};
use tcdepth::Tensor;
use tcdepth::tensor::kernels::grid_sample::{self as gs, Dims, Padding};
use tcdepth::tensor::kernels::ssim;

fn pool(n: usize) -> rayon::ThreadPool {
    rayon::ThreadPoolBuilder::new()
        .num_threads(n)
        .build()
        .unwrap()
}

/// A warp-like grid: the identity plus a smooth shift of a few pixels and a slight zoom.
fn warp_grid(n: usize, h: usize, w: usize) -> Vec<f32> {
    let mut g = Vec::with_capacity(n * h * w * 2);
    for b in 0..n {
        for i in 0..h {
            for j in 0..w {
                let x = 2.0 * j as f32 / (w - 1) as f32 - 1.0;
                let y = 2.0 * i as f32 / (h - 1) as f32 - 1.0;
                let s = 0.97 + 0.01 * b as f32;
                g.push(s * x + 0.01 * (0.05 * i as f32).sin());
                g.push(s * y + 0.02 * (0.03 * j as f32).cos());
            }
        }
    }
    g
}

fn bench_grid_sample(c: &mut Criterion) {
    // As the binary does: reuse freed buffers instead of fresh zeroed pages.
    tcdepth::tensor::alloc::tune_allocator();
    let mut g = c.benchmark_group("grid_sample");
    g.sample_size(10);
    for n in [1, 3] {
        let d = Dims {
            n,
            c: 3,
            hi: 192,
            wi: 640,
            ho: 192,
            wo: 640,
        };
        let img = Tensor::rand_uniform(&[n * 3 * 192 * 640], 0.0, 1.0, 1).into_vec();
        let grid = warp_grid(n, 192, 640);
        let gout = Tensor::rand_normal(&[n * 3 * 192 * 640], 0.0, 1.0, 2).into_vec();
        let mut gi = vec![0.0f32; img.len()];
        let mut gg = vec![0.0f32; grid.len()];
        for threads in [1, 2] {
            let p = pool(threads);
            g.bench_function(format!("fwd_{n}x3x192x640_border_ac1/t{threads}"), |b| {
                b.iter(|| p.install(|| gs::forward(&d, &img, &grid, Padding::Border, true)))
            });
            g.bench_function(
                format!("fwd_bwd_{n}x3x192x640_border_ac1/t{threads}"),
                |b| {
                    b.iter(|| {
                        p.install(|| {
                            let out = gs::forward(&d, &img, &grid, Padding::Border, true);
                            gs::backward(
                                &d,
                                &img,
                                &grid,
                                &gout,
                                Padding::Border,
                                true,
                                Some(&mut gi),
                                Some(&mut gg),
                            );
                            out
                        })
                    })
                },
            );
        }
    }
    g.finish();
}

fn bench_ssim(c: &mut Criterion) {
    tcdepth::tensor::alloc::tune_allocator();
    let mut g = c.benchmark_group("ssim_fused");
    g.sample_size(10);
    let (h, w) = (192, 640);
    let x = Tensor::rand_uniform(&[3 * h * w], 0.0, 1.0, 3).into_vec();
    let y = Tensor::rand_uniform(&[3 * h * w], 0.0, 1.0, 4).into_vec();
    let gout = Tensor::rand_normal(&[3 * h * w], 0.0, 1.0, 5).into_vec();
    let mut dx = vec![0.0f32; x.len()];
    let mut dy = vec![0.0f32; x.len()];
    for threads in [1, 2] {
        let p = pool(threads);
        g.bench_function(format!("fwd_1x3x192x640/t{threads}"), |b| {
            b.iter(|| p.install(|| ssim::forward(&x, &y, h, w)))
        });
        g.bench_function(format!("fwd_bwd_1x3x192x640/t{threads}"), |b| {
            b.iter(|| {
                p.install(|| {
                    let o = ssim::forward(&x, &y, h, w);
                    ssim::backward(&x, &y, &gout, h, w, Some(&mut dx), Some(&mut dy));
                    o
                })
            })
        });
    }
    g.finish();
}

criterion_group!(benches, bench_grid_sample, bench_ssim);
criterion_main!(benches);
