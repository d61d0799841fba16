//! Convolution kernels at TC-Depth's real shapes (issue 3), forward and forward+backward
//! (input + weight gradients), on 1 and 2 threads. Throughput is reported as FLOP/s with
//! FLOPs = 2·MACs (forward) and 6·MACs (forward + both backward products).
//!
//! `cargo bench --bench conv -- <filter>`; e.g. `-- 'conv/3x3_64'` or `-- '/t1'`.

use criterion::{BenchmarkId, Criterion, Throughput, criterion_group, criterion_main};
use std::time::Duration;
use tcdepth::Tensor;
use tcdepth::tensor::kernels::conv::{self, Geom};

struct Shape {
    name: &'static str,
    x: [usize; 4],
    w: [usize; 4],
    stride: usize,
    pad: usize,
    dil: usize,
}

const SHAPES: &[Shape] = &[
    Shape {
        name: "3x3_64-64_96x320_b3",
        x: [3, 64, 96, 320],
        w: [64, 64, 3, 3],
        stride: 1,
        pad: 1,
        dil: 1,
    },
    Shape {
        name: "3x3_256-256_d2_24x80_b1",
        x: [1, 256, 24, 80],
        w: [256, 256, 3, 3],
        stride: 1,
        pad: 2,
        dil: 2,
    },
    Shape {
        name: "3x3_256-256_d2_24x80_b3",
        x: [3, 256, 24, 80],
        w: [256, 256, 3, 3],
        stride: 1,
        pad: 2,
        dil: 2,
    },
    Shape {
        name: "3x3_512-512_d4_24x80_b3",
        x: [3, 512, 24, 80],
        w: [512, 512, 3, 3],
        stride: 1,
        pad: 4,
        dil: 4,
    },
    Shape {
        name: "7x7s2_3-16_192x640_b1",
        x: [1, 3, 192, 640],
        w: [16, 3, 7, 7],
        stride: 2,
        pad: 3,
        dil: 1,
    },
    Shape {
        name: "1x1_512-64_24x80_b1",
        x: [1, 512, 24, 80],
        w: [64, 512, 1, 1],
        stride: 1,
        pad: 0,
        dil: 1,
    },
    // Decoder's last blocks: reflection pad 1 happens before (another op), the conv is unpadded.
    Shape {
        name: "3x3_32-16_reflpad_192x640_b3",
        x: [3, 32, 194, 642],
        w: [16, 32, 3, 3],
        stride: 1,
        pad: 0,
        dil: 1,
    },
];

fn bench(c: &mut Criterion) {
    tcdepth::tensor::alloc::tune_allocator();
    let mut group = c.benchmark_group("conv");
    group
        .sample_size(10)
        .warm_up_time(Duration::from_secs(1))
        .measurement_time(Duration::from_secs(3));
    for s in SHAPES {
        let g = Geom::new(
            s.x,
            s.w,
            (s.stride, s.stride),
            (s.pad, s.pad),
            (s.dil, s.dil),
        )
        .unwrap();
        let x = Tensor::rand_uniform(&s.x, -1.0, 1.0, 1);
        let w = Tensor::rand_uniform(&s.w, -0.1, 0.1, 2);
        let b = Tensor::rand_uniform(&[s.w[0]], -0.1, 0.1, 3);
        let gy = Tensor::rand_uniform(&[g.n, g.o, g.oh, g.ow], -1.0, 1.0, 4);
        for threads in [1usize, 2] {
            let pool = rayon::ThreadPoolBuilder::new()
                .num_threads(threads)
                .build()
                .unwrap();
            group.throughput(Throughput::Elements(2 * g.macs() as u64));
            group.bench_function(
                BenchmarkId::new(format!("{}/fwd", s.name), format!("t{threads}")),
                |bch| {
                    pool.install(|| {
                        bch.iter(|| conv::forward(&g, x.data(), w.data(), Some(b.data())))
                    })
                },
            );
            group.throughput(Throughput::Elements(6 * g.macs() as u64));
            group.bench_function(
                BenchmarkId::new(format!("{}/fwdbwd", s.name), format!("t{threads}")),
                |bch| {
                    pool.install(|| {
                        bch.iter(|| {
                            let y = conv::forward(&g, x.data(), w.data(), Some(b.data()));
                            let mut dx = vec![0.0f32; x.numel()];
                            let mut dw = vec![0.0f32; w.numel()];
                            let mut db = vec![0.0f32; s.w[0]];
                            conv::backward_input(&g, gy.data(), w.data(), &mut dx);
                            conv::backward_weight(&g, gy.data(), x.data(), &mut dw);
                            conv::backward_bias(&g, gy.data(), &mut db);
                            (y, dx, dw, db)
                        })
                    })
                },
            );
        }
    }
    group.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
