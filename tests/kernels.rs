//! SIMD and parallel kernel paths against the scalar path (the oracle), at sizes just below, at and
//! above lane and tile widths, and across the rayon threshold. All paths are written without fused
//! multiply-add, so they must agree bit for bit.

use tcdepth::tensor::Rng;
use tcdepth::tensor::kernels::elementwise::{self as ek, Binary, Unary};
use tcdepth::tensor::kernels::reduce;
use tcdepth::tensor::kernels::simd::{Isa, with_isa};

const SIZES: [usize; 13] = [1, 7, 8, 9, 15, 16, 17, 127, 128, 129, 1000, 40_000, 70_001];

fn data(n: usize, seed: u64, lo: f64, hi: f64) -> Vec<f32> {
    let mut r = Rng::new(seed);
    (0..n).map(|_| r.uniform(lo, hi) as f32).collect()
}

fn same_bits(a: &[f32], b: &[f32]) -> bool {
    a.len() == b.len()
        && a.iter()
            .zip(b)
            .all(|(x, y)| x.to_bits() == y.to_bits() || (x.is_nan() && y.is_nan()))
}

const UNARY: [Unary; 9] = [
    Unary::Neg,
    Unary::Abs,
    Unary::Relu,
    Unary::Elu,
    Unary::Sigmoid,
    Unary::Exp,
    Unary::Sqrt,
    Unary::Log,
    Unary::Tanh,
];

#[test]
fn unary_paths_agree_with_scalar() {
    for isa in Isa::available() {
        for &n in &SIZES {
            for op in UNARY {
                let (lo, hi) = match op {
                    Unary::Sqrt | Unary::Log => (0.01, 50.0),
                    _ => (-90.0, 90.0),
                };
                let x = data(n, n as u64, lo, hi);
                let want = with_isa(Isa::Scalar, || ek::unary(op, &x));
                let got = with_isa(isa, || ek::unary(op, &x));
                assert!(same_bits(&want, &got), "{op:?} at {isa:?}, n = {n}");
                let g = data(n, 7 + n as u64, -1.0, 1.0);
                let mut dw = data(n, 9, -1.0, 1.0);
                let mut dg = dw.clone();
                with_isa(Isa::Scalar, || {
                    ek::unary_backward(op, &x, &want, &g, &mut dw)
                });
                with_isa(isa, || ek::unary_backward(op, &x, &want, &g, &mut dg));
                assert!(same_bits(&dw, &dg), "{op:?} backward at {isa:?}, n = {n}");
            }
        }
    }
}

#[test]
fn binary_affine_accumulate_and_sum_agree_with_scalar() {
    for isa in Isa::available() {
        for &n in &SIZES {
            let a = data(n, 1 + n as u64, -3.0, 3.0);
            let b = data(n, 2 + n as u64, 0.5, 3.0);
            for op in [
                Binary::Add,
                Binary::Sub,
                Binary::Mul,
                Binary::Div,
                Binary::Min,
                Binary::Max,
            ] {
                let want = with_isa(Isa::Scalar, || ek::binary(op, &a, &b));
                let got = with_isa(isa, || ek::binary(op, &a, &b));
                assert!(same_bits(&want, &got), "{op:?} at {isa:?}, n = {n}");
            }
            let want = with_isa(Isa::Scalar, || ek::affine(&a, 1.7, -0.3));
            let got = with_isa(isa, || ek::affine(&a, 1.7, -0.3));
            assert!(same_bits(&want, &got), "affine at {isa:?}, n = {n}");
            for y in [&b[..], &[][..]] {
                let mut want = a.clone();
                let mut got = a.clone();
                with_isa(Isa::Scalar, || ek::mul_acc(&mut want, 0.5, &b, y));
                with_isa(isa, || ek::mul_acc(&mut got, 0.5, &b, y));
                assert!(same_bits(&want, &got), "mul_acc at {isa:?}, n = {n}");
            }
            let s0 = with_isa(Isa::Scalar, || reduce::sum(&a));
            let s1 = with_isa(isa, || reduce::sum(&a));
            assert_eq!(s0.to_bits(), s1.to_bits(), "sum at {isa:?}, n = {n}");
            let exact: f64 = a.iter().map(|&v| v as f64).sum();
            assert!(
                (s0 as f64 - exact).abs() <= 1e-5 * (n as f64).sqrt() * 3.0,
                "sum accuracy n = {n}"
            );
        }
    }
}

#[test]
fn results_do_not_depend_on_thread_count() {
    let x = data(200_003, 5, -5.0, 5.0);
    let run = |threads: usize| {
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .unwrap();
        pool.install(|| {
            (
                ek::unary(Unary::Sigmoid, &x),
                reduce::sum(&x),
                reduce::sum_axis(&x, 1, 200_003, 1),
            )
        })
    };
    let (a1, s1, r1) = run(1);
    let (a2, s2, r2) = run(2);
    assert!(same_bits(&a1, &a2));
    assert_eq!(s1.to_bits(), s2.to_bits());
    assert!(same_bits(&r1, &r2));
}
