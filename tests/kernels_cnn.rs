//! The fast CNN kernels (SIMD / GEMM / parallel paths) against the naive references at awkward
//! channel counts and widths (1, 7, 8, 9, 15, 16, 17, 127, 128, 129), and thread-count
//! independence (1 vs 2 threads give bit-identical results).

use tcdepth::Tensor;
use tcdepth::autograd::ops::{pool as pool_ops, resize as resize_ops};
use tcdepth::tensor::kernels::conv::{self, Algo, Geom};
use tcdepth::tensor::kernels::simd::{Isa, isa, with_isa};
use tcdepth::tensor::kernels::{norm, pool, resize};

fn with_threads<T: Send>(n: usize, f: impl FnOnce() -> T + Send) -> T {
    rayon::ThreadPoolBuilder::new()
        .num_threads(n)
        .build()
        .unwrap()
        .install(f)
}

fn rand(n: usize, seed: u64) -> Vec<f32> {
    Tensor::rand_uniform(&[n], -1.0, 1.0, seed).into_vec()
}

/// Max |a − b| relative to max |b|.
fn rel_err(a: &[f32], b: &[f64]) -> f64 {
    assert_eq!(a.len(), b.len());
    let scale = b.iter().fold(1e-6f64, |m, v| m.max(v.abs()));
    a.iter()
        .zip(b)
        .fold(0.0f64, |m, (&x, &y)| m.max((x as f64 - y).abs()))
        / scale
}

fn to64(v: &[f32]) -> Vec<f64> {
    v.iter().map(|&x| x as f64).collect()
}

/// Naive backward of the convolution in f64: (dx, dw).
fn conv_backward_reference(g: &Geom, x: &[f64], w: &[f64], gy: &[f64]) -> (Vec<f64>, Vec<f64>) {
    let mut dx = vec![0.0; x.len()];
    let mut dw = vec![0.0; w.len()];
    for b in 0..g.n {
        for o in 0..g.o {
            for oy in 0..g.oh {
                for ox in 0..g.ow {
                    let gv = gy[((b * g.o + o) * g.oh + oy) * g.ow + ox];
                    for c in 0..g.c {
                        for ky in 0..g.kh {
                            for kx in 0..g.kw {
                                let iy =
                                    (oy * g.stride.0 + ky * g.dil.0) as isize - g.pad.0 as isize;
                                let ix =
                                    (ox * g.stride.1 + kx * g.dil.1) as isize - g.pad.1 as isize;
                                if iy < 0 || ix < 0 || iy >= g.h as isize || ix >= g.w as isize {
                                    continue;
                                }
                                let xi = ((b * g.c + c) * g.h + iy as usize) * g.w + ix as usize;
                                let wi = ((o * g.c + c) * g.kh + ky) * g.kw + kx;
                                dx[xi] += w[wi] * gv;
                                dw[wi] += x[xi] * gv;
                            }
                        }
                    }
                }
            }
        }
    }
    (dx, dw)
}

/// Forward output, input gradient and weight gradient of one algorithm.
type Outputs = (Vec<f32>, Vec<f32>, Vec<f32>);

fn check_conv(x: [usize; 4], w: [usize; 4], s: usize, p: usize, d: usize) {
    let g = Geom::new(x, w, (s, s), (p, p), (d, d)).unwrap();
    let xv = rand(x.iter().product(), 1);
    let wv = rand(w.iter().product(), 2);
    let bv = rand(w[0], 3);
    let gy = rand(g.n * g.o * g.oh * g.ow, 4);
    let want = conv::reference(&g, &to64(&xv), &to64(&wv), Some(&to64(&bv)));
    let (wdx, wdw) = conv_backward_reference(&g, &to64(&xv), &to64(&wv), &to64(&gy));
    // The results of the algorithms run at each SIMD level, to compare the levels with each
    // other.
    let mut per_level: Vec<(Algo, Isa, Outputs)> = Vec::new();
    let levels = [Isa::Scalar, Isa::Avx2, Isa::Avx512];
    let runs = [(Algo::Im2col, isa()), (Algo::Shifted, isa())]
        .into_iter()
        .chain(
            [Algo::Direct, Algo::Winograd, Algo::Winograd4]
                .into_iter()
                .flat_map(|a| levels.map(|l| (a, l))),
        );
    for (algo, level) in runs {
        if !Isa::available().contains(&level) {
            // A lower level would run in its place and be checked twice; say so instead.
            skip_once(level);
            continue;
        }
        let ctx = format!("{algo:?} at {level:?} x {x:?} w {w:?} s{s} p{p} d{d}");
        // The override inside the pool's `install`, whose closure runs on one of its workers.
        let run = || {
            with_isa(level, || {
                let y = conv::forward_with(algo, &g, &xv, &wv, Some(&bv));
                let mut dx = vec![0.5f32; xv.len()];
                let mut dw = vec![0.25f32; wv.len()];
                conv::backward_input_with(algo, &g, &gy, &wv, &mut dx);
                conv::backward_weight_with(algo, &g, &gy, &xv, &mut dw);
                (y, dx, dw)
            })
        };
        let (y1, dx1, dw1) = with_threads(1, run);
        let (y2, dx2, dw2) = with_threads(2, run);
        assert!(
            y1 == y2 && dx1 == dx2 && dw1 == dw2,
            "{ctx}: 1 vs 2 threads differ"
        );
        let tol = if algo == Algo::Winograd4 {
            WINO4_TOL
        } else {
            1e-5
        };
        assert!(
            rel_err(&y1, &want) < tol,
            "{ctx}: forward {}",
            rel_err(&y1, &want)
        );
        let wdx1: Vec<f64> = wdx.iter().map(|v| v + 0.5).collect();
        let wdw1: Vec<f64> = wdw.iter().map(|v| v + 0.25).collect();
        assert!(
            rel_err(&dx1, &wdx1) < tol,
            "{ctx}: dx {}",
            rel_err(&dx1, &wdx1)
        );
        assert!(
            rel_err(&dw1, &wdw1) < tol,
            "{ctx}: dw {}",
            rel_err(&dw1, &wdw1)
        );
        if matches!(algo, Algo::Direct | Algo::Winograd | Algo::Winograd4) {
            per_level.push((algo, level, (y1, dx1, dw1)));
        }
    }
    // Every level runs the same operations in the same order per element (the direct kernels'
    // fused multiply–adds, the Winograd transforms' unfused adds and products, faer's GEMMs; only
    // the register tiling differs), so each algorithm agrees bit for bit across levels.
    for (algo, isa, r) in &per_level {
        let (_, first, r0) = per_level.iter().find(|(a, _, _)| a == algo).unwrap();
        assert!(
            r == r0,
            "{isa:?} and {first:?} {algo:?} kernels differ: x {x:?} w {w:?} s{s} p{p} d{d}"
        );
    }
}

/// Bound on F(4×4, 3×3)'s relative error (max |error| over max |reference|), inputs, weights
/// and cotangents uniform in [−1, 1]. Measured (`examples/wino_accuracy.rs`): at most 2.9e-5 at
/// the network's 512-channel shapes (forward, d1), 1.3e-5 at this file's small ones, against
/// 3e-6 for the direct kernels; the bound leaves a factor 3.4 over the worst of those, and a
/// transform that is wrong anywhere is off by O(1).
const WINO4_TOL: f64 = 1e-4;

/// Prints once per level that its direct-kernel checks are skipped on this CPU.
fn skip_once(isa: Isa) {
    static SKIPPED: std::sync::Mutex<Vec<Isa>> = std::sync::Mutex::new(Vec::new());
    let mut s = SKIPPED.lock().unwrap();
    if !s.contains(&isa) {
        s.push(isa);
        eprintln!("skipping the {isa:?} direct-kernel checks: this CPU does not support {isa:?}");
    }
}

#[test]
fn conv_paths_match_reference_at_awkward_channels() {
    for &c in &[1usize, 7, 8, 9, 15, 16, 17] {
        let o = [17, 16, 9, 8, 7, 1, 15][c % 7];
        check_conv([2, c, 9, 11], [o, c, 3, 3], 1, 1, 1);
    }
    check_conv([1, 17, 12, 13], [9, 17, 3, 3], 1, 2, 2);
    check_conv([1, 16, 13, 15], [8, 16, 3, 3], 1, 4, 4);
    check_conv([2, 9, 11, 17], [7, 9, 3, 3], 2, 1, 1);
    check_conv([1, 3, 17, 19], [5, 3, 7, 7], 2, 3, 1);
    check_conv([2, 17, 5, 9], [16, 17, 1, 1], 1, 0, 1);
    check_conv([1, 16, 7, 9], [8, 16, 1, 1], 2, 0, 1);
    check_conv([1, 16, 9, 9], [9, 16, 3, 3], 1, 0, 1);
    // Output-channel-vector kernels: blocks of 2+2 (49 outputs), 3+2 (80), 3 (33, dilated),
    // 3 at stride 2 (40); input gradients with 49 / 80 input channels; reductions of more than
    // one 16-channel block; row lengths that are no multiple of the tile widths 8, 12, 24.
    check_conv([1, 5, 6, 29], [49, 5, 3, 3], 1, 1, 1);
    check_conv([1, 20, 5, 13], [80, 20, 3, 3], 1, 1, 1);
    check_conv([1, 49, 7, 11], [20, 49, 3, 3], 1, 1, 1);
    check_conv([2, 80, 4, 25], [17, 80, 3, 3], 1, 1, 1);
    check_conv([1, 18, 9, 14], [33, 18, 3, 3], 1, 2, 2);
    check_conv([1, 7, 11, 23], [40, 7, 3, 3], 2, 1, 1);
    check_conv([1, 3, 13, 21], [17, 3, 7, 7], 2, 3, 1);
    // Pointwise convolutions read in place by the direct tiles (planes of 96 and 192 positions);
    // a forward whose reduction has three 128-channel blocks (the last partial) on a plane that
    // ends in a masked vector.
    check_conv([1, 17, 8, 12], [18, 17, 1, 1], 1, 0, 1);
    check_conv([2, 20, 12, 16], [33, 20, 1, 1], 1, 0, 1);
    check_conv([2, 300, 5, 11], [20, 300, 1, 1], 1, 0, 1);
    // Position-vector row tiles (8 ≤ outputs < 32): 24 outputs dilated; 600 input channels,
    // so each band of the layout is one output row plus its halo.
    check_conv([1, 10, 9, 37], [24, 10, 3, 3], 1, 2, 2);
    check_conv([1, 600, 6, 30], [16, 600, 3, 3], 1, 1, 1);
}

#[test]
fn conv_paths_match_reference_at_awkward_widths() {
    for &w in &[1usize, 7, 8, 9, 15, 16, 17, 127, 128, 129] {
        check_conv([1, 16, 3, w], [3, 16, 3, 3], 1, 1, 1);
        check_conv([1, 2, 2, w], [2, 2, 1, 1], 1, 0, 1);
    }
    check_conv([1, 129, 4, 5], [128, 129, 3, 3], 1, 1, 1);
    check_conv([1, 127, 4, 5], [129, 127, 3, 3], 1, 2, 2);
    // Winograd: dilation 2 and 3 (phase grids with different tile counts, odd sizes, padding
    // below the dilation), no padding, a wide image.
    check_conv([1, 130, 9, 11], [128, 130, 3, 3], 1, 2, 2);
    check_conv([2, 128, 7, 10], [130, 128, 3, 3], 1, 1, 3);
    check_conv([1, 128, 6, 5], [128, 128, 3, 3], 1, 0, 1);
    check_conv([1, 128, 5, 41], [129, 128, 3, 3], 1, 4, 4);
    // Winograd F(4×4) with the network's reduction length (512 channels · 9 taps), ragged tiles
    // (10 rows: two full tiles and one of 2; dilated phase planes of 5 and 3 rows).
    check_conv([1, 512, 10, 21], [16, 512, 3, 3], 1, 1, 1);
    check_conv([1, 512, 10, 21], [17, 512, 3, 3], 1, 2, 2);
    check_conv([1, 16, 12, 22], [512, 16, 3, 3], 1, 4, 4);
    // Empty batch (every path must return an empty output and leave the gradients alone).
    check_conv([0, 20, 5, 7], [18, 20, 3, 3], 1, 1, 1);
    // Wide enough that the direct forward gives each task a single grid tile (L2 budget).
    check_conv([2, 1000, 12, 14], [6, 1000, 3, 3], 1, 1, 1);
}

#[test]
fn norm_kernels_are_identical_across_isas() {
    for &n in &[1usize, 7, 8, 9, 15, 16, 17, 127, 128, 129, 20000] {
        let x = rand(n, 5);
        let gv = rand(n, 6);
        let isas = Isa::available();
        let base = with_isa(Isa::Scalar, || {
            (norm::sq_dev(&x, 0.1), norm::dot_dev(&gv, &x, 0.1))
        });
        let want: f64 = x.iter().map(|&v| ((v - 0.1) as f64).powi(2)).sum();
        assert!((base.0 - want).abs() < 1e-4 * want.max(1.0), "sq_dev n={n}");
        for &isa in &isas {
            assert_eq!(
                with_isa(isa, || norm::sq_dev(&x, 0.1)),
                base.0,
                "{isa:?} n={n}"
            );
            assert_eq!(
                with_isa(isa, || norm::dot_dev(&gv, &x, 0.1)),
                base.1,
                "{isa:?} n={n}"
            );
            let mut y1 = vec![0.0; n];
            let mut y0 = vec![0.0; n];
            with_isa(Isa::Scalar, || norm::norm(&x, &mut y0, 0.2, 1.5, -0.5));
            with_isa(isa, || norm::norm(&x, &mut y1, 0.2, 1.5, -0.5));
            assert_eq!(y0, y1, "norm {isa:?} n={n}");
            let mut d0 = gv.clone();
            let mut d1 = gv.clone();
            let c = [0.2, 1.5, 0.1, 0.3];
            with_isa(Isa::Scalar, || norm::norm_back(&mut d0, &gv, &x, c));
            with_isa(isa, || norm::norm_back(&mut d1, &gv, &x, c));
            assert_eq!(d0, d1, "norm_back {isa:?} n={n}");
        }
    }
}

#[test]
fn pool_and_resize_match_reference_and_thread_counts() {
    for &w in &[1usize, 7, 8, 9, 15, 16, 17, 127, 128, 129] {
        let (planes, h) = (3usize, 5usize);
        let x = rand(planes * h * w, 7);
        let shape = [1, planes, h, w];
        if w >= 2 {
            let g = pool::PoolGeom::new(h, w, 3, 2, 1).unwrap();
            let (y, _) = with_threads(1, || pool::max_pool(&g, &x, planes));
            let (y2, _) = with_threads(2, || pool::max_pool(&g, &x, planes));
            assert_eq!(y, y2);
            let want = pool_ops::max_pool_reference(&x, &shape, 3, 2, 1);
            assert_eq!(y, want, "max_pool w={w}");
        }
        let avg = pool::global_avg(&x, h * w);
        let want = pool_ops::global_avg_pool_reference(&to64(&x), h * w);
        assert!(rel_err(&avg, &want) < 1e-6);
        for ac in [false, true] {
            for (oh, ow) in [(2 * h, 2 * w), (3, (w / 2).max(1)), (7, w + 3)] {
                let y = with_threads(1, || resize::bilinear(&x, planes, (h, w), (oh, ow), ac));
                let y2 = with_threads(2, || resize::bilinear(&x, planes, (h, w), (oh, ow), ac));
                assert_eq!(y, y2);
                let want =
                    resize_ops::resize_bilinear_reference(&to64(&x), planes, (h, w), (oh, ow), ac);
                let e = rel_err(&y, &want);
                // f32 source coordinates (as PyTorch) vs the f64 reference: λ differs by ~1e-7·size,
                // times neighbour differences up to 2.
                assert!(e < 1e-4, "bilinear w={w} → {oh}×{ow} ac={ac}: {e}");
            }
        }
        let y = resize::nearest2x(&x, planes, (h, w));
        assert_eq!(
            y,
            resize_ops::upsample_nearest2x_reference(&x, planes, (h, w))
        );
    }
}

#[test]
fn bilinear_matches_pytorch_formula_on_known_values() {
    // F.interpolate(torch.arange(4.).view(1,1,1,4), size=(1,8), mode='bilinear', align_corners=False)
    // = [0, 0.25, 0.75, 1.25, 1.75, 2.25, 2.75, 3]
    let x = [0.0f32, 1.0, 2.0, 3.0];
    let y = resize::bilinear(&x, 1, (1, 4), (1, 8), false);
    assert_eq!(y, vec![0.0, 0.25, 0.75, 1.25, 1.75, 2.25, 2.75, 3.0]);
    // align_corners=True, size 7: step 0.5.
    let y = resize::bilinear(&x, 1, (1, 4), (1, 7), true);
    assert_eq!(y, vec![0.0, 0.5, 1.0, 1.5, 2.0, 2.5, 3.0]);
    // Downscale 4 → 2, align_corners=False: src = (d+0.5)·2 − 0.5 = 0.5, 2.5.
    let y = resize::bilinear(&x, 1, (1, 4), (1, 2), false);
    assert_eq!(y, vec![0.5, 2.5]);
}

#[test]
#[should_panic(
    expected = "conv2d: input [2, 16, 32, 64] has 16 channels but weight [32, 8, 3, 3] expects 8"
)]
fn conv2d_names_shapes_on_misuse() {
    use tcdepth::Tape;
    use tcdepth::autograd::ops::conv::Conv2dParams;
    let tape = Tape::new();
    let x = tape.leaf(Tensor::zeros(&[2, 16, 32, 64]));
    let w = tape.leaf(Tensor::zeros(&[32, 8, 3, 3]));
    x.conv2d(w, None, Conv2dParams::new(1, 1, 1));
}

#[test]
fn batch_norm_train_returns_stats_and_updates_running_stats() {
    use tcdepth::Tape;
    use tcdepth::autograd::ops::norm::{BnMode, update_running_stats};
    let tape = Tape::new();
    // Two images, two channels, 1×2 planes: channel 0 holds 1,2,3,4 and channel 1 holds 0,0,0,8.
    let x = tape.leaf(Tensor::from_vec(
        &[2, 2, 1, 2],
        vec![1.0, 2.0, 0.0, 0.0, 3.0, 4.0, 0.0, 8.0],
    ));
    let gamma = tape.leaf(Tensor::ones(&[2]));
    let beta = tape.leaf(Tensor::zeros(&[2]));
    let (mut rm, mut rv) = (Tensor::zeros(&[2]), Tensor::ones(&[2]));
    let (y, stats) = x.batch_norm(gamma, beta, &rm, &rv, BnMode::Train, 1e-5);
    let stats = stats.expect("train mode returns batch statistics");
    assert_eq!(stats.mean, vec![2.5, 2.0]);
    // Unbiased: Σ(x−μ)²/(M−1) = 5/3 and 48/3.
    assert!((stats.var_unbiased[0] - 5.0 / 3.0).abs() < 1e-6);
    assert!((stats.var_unbiased[1] - 16.0).abs() < 1e-5);
    // Normalised with the biased variance 1.25: (1 − 2.5)/√1.25.
    let y0 = y.value().data()[0];
    assert!((y0 - (-1.5 / (1.25f32 + 1e-5).sqrt())).abs() < 1e-6);
    update_running_stats(&mut rm, &mut rv, &stats, 0.1);
    assert!((rm.data()[0] - 0.25).abs() < 1e-7);
    assert!((rv.data()[1] - (0.9 + 1.6)).abs() < 1e-5);
    let (_, none) = x.batch_norm(gamma, beta, &rm, &rv, BnMode::Eval, 1e-5);
    assert!(none.is_none());
}
