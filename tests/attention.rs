//! Fused attention kernels against their compositions of checked primitives, the scalar ISA path
//! and thread counts.
//!
//! Tolerances (documented, f32 rounding only — the fused and composite paths sum in different
//! orders, scale the scores inside vs after the GEMM and normalise P before vs after `P·V`):
//! * values: max |fused − composite| ≤ 2e-5 · max |composite| (+1e-7);
//! * gradients: max |fused − composite| ≤ 1e-4 · max |composite gradient| (+1e-7).
//!
//! Scalar vs SIMD row kernels, and 1 vs 2 rayon threads, must agree **exactly**.

use tcdepth::autograd::ops::attention as att;
use tcdepth::tensor::kernels::attention as ka;
use tcdepth::tensor::kernels::simd::{Isa, with_isa};
use tcdepth::{Tape, Tensor};

fn assert_close(what: &str, got: &Tensor, want: &Tensor, rtol: f32) {
    assert_eq!(got.shape(), want.shape(), "{what}: shapes differ");
    let scale = want.abs_max();
    let err = got.max_abs_diff(want);
    assert!(
        err <= rtol * scale + 1e-7,
        "{what}: max error {err:.3e} > {rtol:.1e} × scale {scale:.3e}"
    );
}

/// Values and gradients (with a random cotangent) of fused vs composite attention.
fn attention_vs_composite(b: usize, nq: usize, nk: usize, d: usize, dv: usize, shared: bool) {
    let label = format!("attention B={b} nq={nq} nk={nk} d={d} dv={dv} shared={shared}");
    let q = Tensor::rand_normal(&[b, nq, d], 0.0, 1.0, 1);
    let k = Tensor::rand_normal(&[b, nk, d], 0.0, 1.0, 2);
    let v = Tensor::rand_normal(&[b, nk, dv], 0.0, 1.0, 3);
    let seed = Tensor::rand_normal(&[b, nq, dv], 0.0, 1.0, 4);
    let scale = 1.0 / (d as f32).sqrt();
    let run = |fused: bool| {
        let tape = Tape::new();
        let (qv, vv) = (tape.leaf(q.clone()), tape.leaf(v.clone()));
        let kv = if shared { qv } else { tape.leaf(k.clone()) };
        let y = if fused {
            qv.attention(kv, vv, scale)
        } else {
            att::attention_composite(qv, kv, vv, scale)
        };
        let out = y.to_tensor();
        let g = tape.backward_with(y, seed.clone());
        let grads = [qv, kv, vv].map(|x| g.get(x).unwrap().clone());
        (out, grads)
    };
    let (yf, gf) = run(true);
    let (yc, gc) = run(false);
    assert_close(&format!("{label}: value"), &yf, &yc, 2e-5);
    for (name, (a, c)) in ["dq", "dk", "dv"].iter().zip(gf.iter().zip(&gc)) {
        assert_close(&format!("{label}: {name}"), a, c, 1e-4);
    }
}

#[test]
fn attention_matches_composite_across_block_edges() {
    // Below, at and above the 16-lane width and the block targets (≤ 128 keys: one strip; 129 and
    // 257 keys: 2 and 4 strips; 300 queries: 2 row blocks).
    attention_vs_composite(1, 7, 16, 1, 1, false);
    attention_vs_composite(2, 17, 33, 9, 5, false);
    attention_vs_composite(2, 128, 128, 16, 17, false);
    attention_vs_composite(2, 129, 257, 9, 33, false);
    attention_vs_composite(1, 300, 129, 64, 64, false);
    attention_vs_composite(3, 130, 130, 8, 7, true);
}

#[test]
fn attention_matches_composite_at_model_shape() {
    // Temporal layer: N = 24·80 = 1920 positions, d = dv = 64, scale 1/8 (spec §2.6).
    attention_vs_composite(1, 1920, 1920, 64, 64, false);
}

#[test]
fn attention_large_scores_do_not_overflow() {
    // Scores up to ~±400: the max-subtracted softmax must stay finite and match the composite.
    let tape = Tape::new();
    let q = tape.leaf(Tensor::rand_normal(&[1, 40, 4], 0.0, 10.0, 7));
    let k = tape.leaf(Tensor::rand_normal(&[1, 50, 4], 0.0, 10.0, 8));
    let v = tape.leaf(Tensor::rand_normal(&[1, 50, 3], 0.0, 1.0, 9));
    let f = q.attention(k, v, 1.0).to_tensor();
    let c = att::attention_composite(q, k, v, 1.0).to_tensor();
    assert!(f.all_finite());
    assert_close("large scores", &f, &c, 2e-5);
}

/// Fused and composite attention on one tape each: `(dq, dk, dv)` for cotangent `g`.
fn attention_grads(q: &Tensor, k: &Tensor, v: &Tensor, g: &Tensor, scale: f32) -> [[Tensor; 3]; 2] {
    [true, false].map(|fused| {
        let tape = Tape::new();
        let (qv, kv, vv) = (
            tape.leaf(q.clone()),
            tape.leaf(k.clone()),
            tape.leaf(v.clone()),
        );
        let y = if fused {
            qv.attention(kv, vv, scale)
        } else {
            att::attention_composite(qv, kv, vv, scale)
        };
        let grads = tape.backward_with(y, g.clone());
        [qv, kv, vv].map(|x| grads.get(x).unwrap().clone())
    })
}

#[test]
fn saturated_attention_backward_is_exactly_zero_like_the_composite() {
    // Every row one-hot (scores ~10⁶ apart): dS = P ⊙ (dP − D) must vanish exactly, as it does in
    // the composition and in float64, however large |V| (rounding of D used to leave ≈ ulp(dO·V),
    // times |K|·scale: max |dq| = 86, max |dk| = 70).
    let (n, d) = (1920, 64);
    let q = Tensor::rand_normal(&[1, n, d], 0.0, 3000.0, 1);
    let k = Tensor::rand_normal(&[1, n, d], 0.0, 3000.0, 2);
    let v = Tensor::rand_normal(&[1, n, d], 0.0, 1e4, 3);
    let g = Tensor::rand_normal(&[1, n, d], 0.0, 1.0, 4);
    let [fused, comp] = attention_grads(&q, &k, &v, &g, 0.125);
    for (name, f, c) in [("dq", &fused[0], &comp[0]), ("dk", &fused[1], &comp[1])] {
        assert_eq!(c.abs_max(), 0.0, "composite {name} should be exactly 0");
        assert_eq!(
            f.abs_max(),
            0.0,
            "fused {name}: max |{name}| {:e}",
            f.abs_max()
        );
    }
    assert_close("saturated dv", &fused[2], &comp[2], 1e-6);
}

/// `(dq, dk, dv)` of `softmax(scale·q kᵀ) v` with cotangent `g`, in float64 (plain loops).
#[allow(clippy::too_many_arguments)]
fn attention_grads_f64(
    q: &[f64],
    k: &[f64],
    v: &[f64],
    g: &[f64],
    nq: usize,
    nk: usize,
    d: usize,
    dv: usize,
    scale: f64,
) -> [Vec<f64>; 3] {
    let (mut gq, mut gk, mut gv) = (vec![0.0; nq * d], vec![0.0; nk * d], vec![0.0; nk * dv]);
    for i in 0..nq {
        let s: Vec<f64> = (0..nk)
            .map(|j| scale * (0..d).map(|t| q[i * d + t] * k[j * d + t]).sum::<f64>())
            .collect();
        let m = s.iter().cloned().fold(f64::NEG_INFINITY, f64::max);
        let e: Vec<f64> = s.iter().map(|x| (x - m).exp()).collect();
        let l: f64 = e.iter().sum();
        let p: Vec<f64> = e.iter().map(|x| x / l).collect();
        let dp: Vec<f64> = (0..nk)
            .map(|j| (0..dv).map(|c| g[i * dv + c] * v[j * dv + c]).sum())
            .collect();
        let dd: f64 = p.iter().zip(&dp).map(|(a, b)| a * b).sum();
        for j in 0..nk {
            let ds = p[j] * (dp[j] - dd);
            for t in 0..d {
                gq[i * d + t] += scale * ds * k[j * d + t];
                gk[j * d + t] += scale * ds * q[i * d + t];
            }
            for c in 0..dv {
                gv[j * dv + c] += p[j] * g[i * dv + c];
            }
        }
    }
    [gq, gk, gv]
}

#[test]
fn attention_gradients_match_float64_at_large_and_mixed_magnitudes() {
    // Saturated, partly saturated and ordinary rows side by side, |V| from 1e-2 to 1e4: every
    // gradient within 1e-4 of its largest float64 entry, exactly 0 where float64 gives exactly 0,
    // for the fused op and the composition alike.
    let (nq, nk, d, dv) = (150, 140, 16, 24);
    let scale = 0.25;
    let row_gain = |i: usize| [1.0f32, 30.0, 3000.0][i % 3];
    let q = Tensor::rand_normal(&[1, nq, d], 0.0, 1.0, 31);
    let q = Tensor::from_vec(
        &[1, nq, d],
        q.data()
            .iter()
            .enumerate()
            .map(|(i, &x)| x * row_gain(i / d))
            .collect(),
    );
    let k = Tensor::rand_normal(&[1, nk, d], 0.0, 2.0, 32);
    let v = Tensor::rand_normal(&[1, nk, dv], 0.0, 1.0, 33);
    let v = Tensor::from_vec(
        &[1, nk, dv],
        v.data()
            .iter()
            .enumerate()
            .map(|(i, &x)| x * [1e4f32, 1e-2, 1.0][i % dv % 3])
            .collect(),
    );
    let g = Tensor::rand_normal(&[1, nq, dv], 0.0, 1.0, 34);
    let f64s = |t: &Tensor| t.data().iter().map(|&x| x as f64).collect::<Vec<f64>>();
    let want = attention_grads_f64(
        &f64s(&q),
        &f64s(&k),
        &f64s(&v),
        &f64s(&g),
        nq,
        nk,
        d,
        dv,
        scale as f64,
    );
    let [fused, comp] = attention_grads(&q, &k, &v, &g, scale);
    for (path, got) in [("fused", &fused), ("composite", &comp)] {
        for (name, (t, w)) in ["dq", "dk", "dv"].iter().zip(got.iter().zip(&want)) {
            let wmax = w.iter().fold(0.0f64, |m, x| m.max(x.abs()));
            let mut zeros = 0;
            for (i, (&a, &b)) in t.data().iter().zip(w).enumerate() {
                let err = (a as f64 - b).abs();
                assert!(
                    err <= 1e-4 * wmax,
                    "{path} {name}[{i}]: {a:e} vs float64 {b:e} (max |{name}| {wmax:e})"
                );
                if b == 0.0 {
                    zeros += 1;
                    assert_eq!(a, 0.0, "{path} {name}[{i}]: {a:e}, float64 gives exactly 0");
                }
            }
            if name == &"dq" {
                // Most of the ×3000 third of the rows is one-hot even in float64.
                assert!(
                    zeros >= nq / 6 * d,
                    "{path}: only {zeros} exact zeros in dq"
                );
            }
        }
    }
}

/// Runs the kernels at `isa` in a pool of `threads`: forward output, lse and all three gradients.
fn attention_kernels(isa: Isa, threads: usize) -> Vec<Vec<f32>> {
    let dims = ka::AttnDims {
        batch: 2,
        nq: 300,
        nk: 290,
        d: 24,
        dv: 40,
    };
    let q = Tensor::rand_normal(&[2, 300, 24], 0.0, 1.0, 11);
    let k = Tensor::rand_normal(&[2, 290, 24], 0.0, 1.0, 12);
    let v = Tensor::rand_normal(&[2, 290, 40], 0.0, 1.0, 13);
    let g = Tensor::rand_normal(&[2, 300, 40], 0.0, 1.0, 14);
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()
        .unwrap();
    pool.install(|| {
        let (out, lse) = with_isa(isa, || {
            ka::attention_forward(q.data(), k.data(), v.data(), dims, 0.2)
        });
        let mut dq = vec![0.5f32; q.numel()];
        let mut dk = vec![0.0f32; k.numel()];
        let mut dv = vec![-0.25f32; v.numel()];
        with_isa(isa, || {
            ka::attention_backward(
                q.data(),
                k.data(),
                v.data(),
                &out,
                &lse,
                g.data(),
                dims,
                0.2,
                ka::AttnGrads {
                    dq: Some(&mut dq),
                    dk: Some(&mut dk),
                    dv: Some(&mut dv),
                },
            )
        });
        vec![out, lse, dq, dk, dv]
    })
}

#[test]
fn attention_kernels_agree_exactly_across_isas_and_threads() {
    let want = attention_kernels(Isa::Scalar, 1);
    for isa in Isa::available() {
        for threads in [1, 2] {
            let got = attention_kernels(isa, threads);
            for (i, (a, b)) in got.iter().zip(&want).enumerate() {
                assert!(
                    a == b,
                    "{isa:?} × {threads} threads: output {i} differs from scalar × 1"
                );
            }
        }
    }
}

#[test]
fn attention_backward_accumulates_and_skips() {
    // Only dv requested: dq/dk work is skipped; existing contents of the buffer are kept (+=).
    let dims = ka::AttnDims {
        batch: 1,
        nq: 20,
        nk: 30,
        d: 5,
        dv: 6,
    };
    let q = Tensor::rand_normal(&[1, 20, 5], 0.0, 1.0, 21);
    let k = Tensor::rand_normal(&[1, 30, 5], 0.0, 1.0, 22);
    let v = Tensor::rand_normal(&[1, 30, 6], 0.0, 1.0, 23);
    let g = Tensor::rand_normal(&[1, 20, 6], 0.0, 1.0, 24);
    let (out, lse) = ka::attention_forward(q.data(), k.data(), v.data(), dims, 0.5);
    let grad_v = |init: f32| {
        let mut dv = vec![init; v.numel()];
        ka::attention_backward(
            q.data(),
            k.data(),
            v.data(),
            &out,
            &lse,
            g.data(),
            dims,
            0.5,
            ka::AttnGrads {
                dq: None,
                dk: None,
                dv: Some(&mut dv),
            },
        );
        dv
    };
    let (a, b) = (grad_v(0.0), grad_v(1.0));
    for (x, y) in a.iter().zip(&b) {
        assert!((x + 1.0 - y).abs() < 1e-6, "{x} + 1 vs {y}");
    }
}

fn points(b: usize, n: usize, seed: u64) -> Tensor {
    // Back-projected-like points: x, y in ±(depth·0.9), z = depth in [1, 20] (homogeneous row 4).
    let mut p = Tensor::rand_uniform(&[b, 4, n], -1.0, 1.0, seed);
    for bi in 0..b {
        for i in 0..n {
            let z = 10.5 + 9.5 * p.at(&[bi, 2, i]);
            p.set(&[bi, 0, i], p.at(&[bi, 0, i]) * 0.9 * z);
            p.set(&[bi, 1, i], p.at(&[bi, 1, i]) * 0.3 * z);
            p.set(&[bi, 2, i], z);
            p.set(&[bi, 3, i], 1.0);
        }
    }
    p
}

#[test]
fn pairwise_distance_matches_reference_and_is_exactly_symmetric() {
    let (b, n) = (2, 133);
    let p = points(b, n, 5);
    let d = att::pairwise_distance(&p);
    assert_eq!(d.shape(), &[b, n, n]);
    let p64: Vec<f64> = p.data().iter().map(|&x| x as f64).collect();
    let want = att::pairwise_distance_reference(&p64, b, 4, n);
    let mut worst = 0.0f64;
    for (&a, &w) in d.data().iter().zip(&want) {
        worst = worst.max((a as f64 - w).abs() / w.max(1e-3));
    }
    assert!(worst < 1e-6, "relative error {worst:.3e}");
    for bi in 0..b {
        for i in 0..n {
            assert_eq!(d.at(&[bi, i, i]), 0.0);
            for j in 0..n {
                assert_eq!(d.at(&[bi, i, j]), d.at(&[bi, j, i]));
            }
        }
    }
    for isa in Isa::available() {
        let di = with_isa(isa, || ka::pairwise_distance(p.data(), b, 4, n));
        assert!(di == d.data(), "{isa:?} distances differ");
    }
}

fn spatial_vs_composite(b: usize, c: usize, n: usize, sigma: f32) {
    let label = format!("spatial_aggregate B={b} C={c} N={n} sigma={sigma}");
    // Scale the points so the kernel spans many magnitudes but the column sums stay ≥ 1.
    let dist = att::pairwise_distance(&points(b, n, 31));
    let v = Tensor::rand_normal(&[b, c, n], 0.0, 1.0, 32);
    let seed = Tensor::rand_normal(&[b, c, n], 0.0, 1.0, 33);
    let run = |fused: bool| {
        let tape = Tape::new();
        let vv = tape.leaf(v.clone());
        let dv = tape.constant(dist.clone());
        let y = if fused {
            vv.spatial_aggregate(dv, sigma)
        } else {
            att::spatial_aggregate_composite(vv, dv, sigma)
        };
        let out = y.to_tensor();
        let g = tape.backward_with(y, seed.clone());
        (out, g.get(vv).unwrap().clone())
    };
    let (yf, gf) = run(true);
    let (yc, gc) = run(false);
    assert_close(&format!("{label}: value"), &yf, &yc, 2e-5);
    assert_close(&format!("{label}: dv"), &gf, &gc, 1e-4);
}

#[test]
fn spatial_aggregate_matches_composite() {
    spatial_vs_composite(1, 1, 7, 0.25);
    spatial_vs_composite(2, 9, 129, 0.25);
    spatial_vs_composite(2, 17, 257, 1.3);
    // The layer's shape at a reduced channel count: N = 1920, σ = 0.25.
    spatial_vs_composite(1, 32, 1920, 0.25);
}

#[test]
fn spatial_kernels_agree_exactly_across_isas_and_threads() {
    let (b, c, n) = (2, 12, 300);
    let dist = att::pairwise_distance(&points(b, n, 41));
    let v = Tensor::rand_normal(&[b, c, n], 0.0, 1.0, 42);
    let g = Tensor::rand_normal(&[b, c, n], 0.0, 1.0, 43);
    let go = |isa: Isa, threads: usize| {
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .unwrap();
        pool.install(|| {
            let (z, cs) = with_isa(isa, || {
                ka::spatial_aggregate_forward(v.data(), dist.data(), b, c, n, 0.25)
            });
            let mut dv = vec![0.125f32; v.numel()];
            with_isa(isa, || {
                ka::spatial_aggregate_backward(dist.data(), &cs, g.data(), &mut dv, b, c, n, 0.25)
            });
            vec![z, cs, dv]
        })
    };
    let want = go(Isa::Scalar, 1);
    for isa in Isa::available() {
        for threads in [1, 2] {
            assert!(
                go(isa, threads) == want,
                "{isa:?} × {threads} threads differ"
            );
        }
    }
}

#[test]
fn spatial_kernel_is_exp_minus_dist_over_two_sigma() {
    let dist = Tensor::from_vec(&[1, 2, 2], vec![0.0, 0.5, 0.5, 0.0]);
    let a = att::spatial_kernel(&dist, 0.25);
    assert_eq!(a.at(&[0, 0, 0]), 1.0);
    assert!((a.at(&[0, 0, 1]) - (-1.0f32).exp()).abs() < 1e-7);
}

#[test]
#[should_panic(expected = "attention: query width 4 differs from key width 5")]
fn attention_rejects_mismatched_widths() {
    let tape = Tape::new();
    let q = tape.leaf(Tensor::zeros(&[1, 3, 4]));
    let k = tape.leaf(Tensor::zeros(&[1, 6, 5]));
    let v = tape.leaf(Tensor::zeros(&[1, 6, 2]));
    q.attention(k, v, 1.0);
}

#[test]
#[should_panic(expected = "attention: 6 keys but 7 values")]
fn attention_rejects_mismatched_key_value_counts() {
    let tape = Tape::new();
    let q = tape.leaf(Tensor::zeros(&[1, 3, 4]));
    let k = tape.leaf(Tensor::zeros(&[1, 6, 4]));
    let v = tape.leaf(Tensor::zeros(&[1, 7, 2]));
    q.attention(k, v, 1.0);
}

#[test]
#[should_panic(expected = "spatial_aggregate: dist [1, 5, 5] is not [B,N,N] for v [1, 3, 4]")]
fn spatial_aggregate_rejects_bad_dist() {
    let tape = Tape::new();
    let v = tape.leaf(Tensor::zeros(&[1, 3, 4]));
    let d = tape.constant(Tensor::zeros(&[1, 5, 5]));
    v.spatial_aggregate(d, 0.25);
}

#[test]
#[should_panic(expected = "requires a gradient, but the distance matrix is detached")]
fn spatial_aggregate_rejects_differentiable_dist() {
    let tape = Tape::new();
    let v = tape.leaf(Tensor::zeros(&[1, 3, 4]));
    let d = tape.leaf(Tensor::zeros(&[1, 4, 4]));
    v.spatial_aggregate(d, 0.25);
}
