//! Engine-core benchmarks: GEMM at the attention shapes and at 1024³, and large elementwise ops,
//! at 1 and 2 threads.
//!
//! `cargo bench --bench core` (GFLOP/s = 2·MACs / time; see BENCHMARKS.md).

use criterion::{Criterion, Throughput, criterion_group, criterion_main};
use tcdepth::Tensor;
use tcdepth::tensor::kernels::elementwise::{self as ek, Unary};
use tcdepth::tensor::kernels::gemm::{Operand, gemm};
use tcdepth::tensor::kernels::reduce;

fn pool(n: usize) -> rayon::ThreadPool {
    rayon::ThreadPoolBuilder::new()
        .num_threads(n)
        .build()
        .unwrap()
}

fn bench_gemm(c: &mut Criterion) {
    let mut g = c.benchmark_group("gemm");
    g.sample_size(10);
    // (label, m, k, n, a transposed?, b transposed?)
    let shapes = [
        ("QKt_1920x64x1920", 1920, 64, 1920, false, true),
        ("AV_1920x1920x64", 1920, 1920, 64, false, false),
        ("AV_1920x1920x512", 1920, 1920, 512, false, false),
        ("square_1024", 1024, 1024, 1024, false, false),
    ];
    for (label, m, k, n, ta, tb) in shapes {
        let a = Tensor::rand_uniform(&[m * k], -1.0, 1.0, 1);
        let b = Tensor::rand_uniform(&[k * n], -1.0, 1.0, 2);
        let mut out = vec![0.0f32; m * n];
        g.throughput(Throughput::Elements((2 * m * k * n) as u64));
        for threads in [1, 2] {
            let p = pool(threads);
            g.bench_function(format!("{label}/t{threads}"), |bch| {
                bch.iter(|| {
                    p.install(|| {
                        let ao = if ta {
                            Operand::t(a.data(), k, m)
                        } else {
                            Operand::n(a.data(), m, k)
                        };
                        let bo = if tb {
                            Operand::t(b.data(), n, k)
                        } else {
                            Operand::n(b.data(), k, n)
                        };
                        gemm(&mut out, m, n, ao, bo, 1.0, false)
                    })
                })
            });
        }
    }
    g.finish();
}

fn bench_elementwise(c: &mut Criterion) {
    let mut g = c.benchmark_group("elementwise");
    g.sample_size(20);
    let n = 3 * 16 * 192 * 640; // a decoder activation of a triplet
    let x = Tensor::rand_uniform(&[n], -4.0, 4.0, 3);
    let y = Tensor::rand_uniform(&[n], -4.0, 4.0, 4);
    g.throughput(Throughput::Elements(n as u64));
    for threads in [1, 2] {
        let p = pool(threads);
        for op in [Unary::Relu, Unary::Elu, Unary::Sigmoid, Unary::Exp] {
            g.bench_function(format!("{op:?}_{n}/t{threads}"), |b| {
                b.iter(|| p.install(|| ek::unary(op, x.data())))
            });
        }
        g.bench_function(format!("mul_{n}/t{threads}"), |b| {
            b.iter(|| p.install(|| ek::binary(ek::Binary::Mul, x.data(), y.data())))
        });
        g.bench_function(format!("sum_{n}/t{threads}"), |b| {
            b.iter(|| p.install(|| reduce::sum(x.data())))
        });
    }
    g.finish();
}

criterion_group!(benches, bench_gemm, bench_elementwise);
criterion_main!(benches);
