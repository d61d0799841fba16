//! Module-level gradient checks: every network end to end through the tape, at tiny widths
//! (a few channels, 16×32 inputs), including the attention module.
//!
//! Why not `tcdepth::autograd::gradcheck::check`: it needs an f64 reference of the function, and
//! a second, f64 implementation of whole networks would be a large untested copy. Instead each
//! module is checked against **its own f32 forward**, which is built only from ops that
//! `tests/gradcheck.rs` already checks against f64 references:
//!
//! * VJP: `Σ ⟨∂L/∂θ, u_θ⟩` (inputs *and* every trainable parameter perturbed along random `u`) vs
//!   the central difference `(⟨f(θ+εu), v⟩ − ⟨f(θ−εu), v⟩) / 2ε` of the f32 forward, with the dot
//!   products accumulated in f64. ε = 5e-4, relative tolerance 2e-2 (f32 rounding divided by 2ε,
//!   ReLU kinks crossed inside ±ε; a wrong backward — a missing term, a transposed index — is off
//!   by O(1)). Measured: ε = 1e-4 is already f32-noise limited on the decoders (2–3 %), ε = 2e-3
//!   curvature-limited on the pose decoder (5 %).
//! * **The deep encoders** (DRN-C-26, DRN-D-54, ResNet18) at 1–8 channels are piecewise linear
//!   with kinks so dense that perturbing every tensor at once never gives a converging central
//!   difference. They use [`check_module_per_tensor`] instead: one tensor at a time at ε = 1e-5,
//!   with a statistical criterion (≥ 80 % of the tensors within 5 %, median below 2 %). DRN-C-26
//!   and DRN-D-54 pass it with one difference quotient per tensor; ResNet18, where f32 rounding
//!   rather than kinks limits that quotient, uses a least-squares slope over four step sizes
//!   ([`Fd`]). Its train-mode gradients also match PyTorch in `tests/parity.rs`
//!   (teacher/pose_encoder_train).
//! * The end-to-end TC-Depth check uses eval-mode BatchNorm and a fixed distance matrix.
//! * `f(x) + f(x)` on one tape gives twice the gradient (shared leaves accumulate, nothing is
//!   overwritten), to 1e-5.
//! * the no-grad tape gives bit-identical outputs.

use tcdepth::Tensor;
use tcdepth::autograd::{Tape, Var};
use tcdepth::model::attention::{
    SpatialAttention, TemporalAttention, pairwise_distance, spatial_kernel,
};
use tcdepth::model::decoders::{DepthDecoder, RefDepthDecoder, TeacherDepthDecoder};
use tcdepth::model::{
    Attention, DrnArch, DrnEncoder, ModelConfig, PoseDecoder, ResnetEncoder, SpaTempModule,
    TcDepth, TcDepthVariant,
};
use tcdepth::nn::{BnMode, Builder, Ctx, ParamStore};
use tcdepth::tensor::Rng;

type Forward = dyn for<'t> Fn(&Ctx<'t, '_>, &[Var<'t>]) -> Var<'t>;

fn randn(shape: &[usize], rng: &mut Rng) -> Tensor {
    let n = shape.iter().product();
    Tensor::from_vec(shape, (0..n).map(|_| rng.normal() as f32).collect())
}

fn dot64(a: &Tensor, b: &Tensor) -> f64 {
    a.data()
        .iter()
        .zip(b.data())
        .map(|(&x, &y)| x as f64 * y as f64)
        .sum()
}

fn axpy(x: &Tensor, u: &Tensor, e: f32) -> Tensor {
    Tensor::from_vec(
        x.shape(),
        x.data()
            .iter()
            .zip(u.data())
            .map(|(&a, &b)| a + e * b)
            .collect(),
    )
}

fn check_module(name: &str, store: &ParamStore, inputs: &[Tensor], mode: BnMode, f: &Forward) {
    let mut rng = Rng::new(0x5eed ^ name.len() as u64);
    // Gradients.
    let tape = Tape::new();
    let ctx = Ctx::new(&tape, store, mode);
    let xs: Vec<Var> = inputs.iter().map(|t| tape.leaf(t.clone())).collect();
    let y = f(&ctx, &xs);
    let y_val = y.to_tensor();
    assert!(y_val.all_finite(), "{name}: non-finite output");
    let v = randn(y_val.shape(), &mut rng);
    let grads = tape.backward_with(y, v.clone());

    let u_in: Vec<Tensor> = inputs.iter().map(|t| randn(t.shape(), &mut rng)).collect();
    let trainable: Vec<_> = store.ids().filter(|&id| store.is_trainable(id)).collect();
    let u_p: Vec<Tensor> = trainable
        .iter()
        .map(|&id| randn(store.get(id).shape(), &mut rng))
        .collect();
    let mut analytic = 0.0;
    for ((x, u), t) in xs.iter().zip(&u_in).zip(inputs) {
        let g = grads
            .get(*x)
            .cloned()
            .unwrap_or_else(|| Tensor::zeros(t.shape()));
        analytic += dot64(&g, u);
    }
    let mut reached = 0;
    for (&id, u) in trainable.iter().zip(&u_p) {
        if let Some(g) = grads.param(id) {
            analytic += dot64(g, u);
            reached += 1;
        }
    }
    assert!(
        reached > 0 || trainable.is_empty(),
        "{name}: no parameter received a gradient"
    );

    // Central difference of the f32 forward.
    let eps: f32 = 5e-4;
    let eval = |e: f32| -> f64 {
        let mut s = store.clone();
        for (&id, u) in trainable.iter().zip(&u_p) {
            let t = axpy(s.get(id), u, e);
            *s.get_mut(id) = t;
        }
        let tape = Tape::no_grad();
        let ctx = Ctx::new(&tape, &s, mode);
        let xs: Vec<Var> = inputs
            .iter()
            .zip(&u_in)
            .map(|(x, u)| tape.constant(axpy(x, u, e)))
            .collect();
        dot64(&f(&ctx, &xs).to_tensor(), &v)
    };
    let numeric = (eval(eps) - eval(-eps)) / (2.0 * eps as f64);
    let err = (analytic - numeric).abs() / analytic.abs().max(numeric.abs()).max(1e-3);
    assert!(
        err < 2e-2,
        "{name}: VJP {analytic:.6e} vs central difference {numeric:.6e} (rel {err:.2e})"
    );

    // No-grad identity.
    let tape_ng = Tape::no_grad();
    let ctx_ng = Ctx::new(&tape_ng, store, mode);
    let xs_ng: Vec<Var> = inputs.iter().map(|t| tape_ng.constant(t.clone())).collect();
    assert_eq!(
        f(&ctx_ng, &xs_ng).to_tensor(),
        y_val,
        "{name}: no-grad output differs"
    );

    // f(x) + f(x) doubles every gradient.
    let tape2 = Tape::new();
    let ctx2 = Ctx::new(&tape2, store, mode);
    let xs2: Vec<Var> = inputs.iter().map(|t| tape2.leaf(t.clone())).collect();
    let y2 = f(&ctx2, &xs2) + f(&ctx2, &xs2);
    let g2 = tape2.backward_with(y2, v.clone());
    let scale = trainable
        .iter()
        .filter_map(|&id| grads.param(id).map(|g| g.abs_max()))
        .fold(1e-12f32, f32::max);
    for (&id, _) in trainable.iter().zip(&u_p) {
        let (Some(a), Some(b)) = (grads.param(id), g2.param(id)) else {
            continue;
        };
        for (&p, &q) in a.data().iter().zip(b.data()) {
            assert!(
                ((2.0 * p - q) / scale).abs() < 1e-5,
                "{name}: f(x)+f(x) gradient of {} is not doubled: {} vs {}",
                store.name(id),
                2.0 * p,
                q
            );
        }
    }
}

/// How [`check_module_per_tensor`] estimates a directional derivative.
#[derive(Clone, Copy)]
enum Fd {
    /// One symmetric difference at ±ε: for kink-dense stacks (DRN-D-54 fails [`Fd::Fit`] at
    /// 70 %: its wider points cross kinks).
    Single,
    /// Least-squares slope of the symmetric differences at ±ε·{1, 2, 3, 4}, which cuts the f32
    /// rounding noise ~5×: for stacks where that noise, not kinks, limits a single quotient
    /// (ResNet18 with two stacked images: 77 % within 5 % with [`Fd::Single`], errors of 15–30 %
    /// spread over its BatchNorm tensors).
    Fit,
}

/// The VJP check of [`check_module`] one tensor at a time, for the deep ReLU/BatchNorm encoders:
/// for each input and each trainable tensor θ_k alone, `⟨∂L/∂θ_k, u_k⟩` against the central
/// difference perturbing only θ_k, at ε = 1e-5. At a few channels these stacks are piecewise
/// linear with kinks so dense that the difference quotient only settles below ε ≈ 1e-4 (measured
/// on DRN-D-54: a BN bias gives 12.8 / −34.1 / −53.2 / −50.6 at ε = 1e-2 … 1e-5 against a VJP of
/// −50.3), and at 1e-5 f32 rounding and the remaining kinks still spoil a few tensors. So the
/// criterion is statistical: at least 80 % of the tensors within 5 % and a median error below
/// 2 %. A wrong backward (a missing term, a transposed index, a wrong stride) is off by O(1) on
/// most tensors of the layers it touches.
fn check_module_per_tensor(
    name: &str,
    store: &ParamStore,
    inputs: &[Tensor],
    mode: BnMode,
    fd: Fd,
    f: &Forward,
) {
    let mut rng = Rng::new(0x7e45 ^ name.len() as u64);
    let tape = Tape::new();
    let ctx = Ctx::new(&tape, store, mode);
    let xs: Vec<Var> = inputs.iter().map(|t| tape.leaf(t.clone())).collect();
    let y = f(&ctx, &xs);
    let v = randn(y.to_tensor().shape(), &mut rng);
    let grads = tape.backward_with(y, v.clone());
    let eps: f32 = 1e-5;
    let steps = match fd {
        Fd::Single => 1,
        Fd::Fit => 4,
    };
    let slope = |at: &dyn Fn(f32) -> f64| -> f64 {
        let (mut num, mut den) = (0.0f64, 0.0f64);
        for k in 1..=steps {
            let e = eps * k as f32;
            num += e as f64 * (at(e) - at(-e));
            den += 2.0 * (e as f64) * (e as f64);
        }
        num / den
    };
    let eval = |s: &ParamStore, ins: &[Tensor]| -> f64 {
        let tape = Tape::no_grad();
        let ctx = Ctx::new(&tape, s, mode);
        let xs: Vec<Var> = ins.iter().map(|x| tape.constant(x.clone())).collect();
        dot64(&f(&ctx, &xs).to_tensor(), &v)
    };
    // (tensor, VJP, central difference)
    let mut rows: Vec<(String, f64, f64)> = Vec::new();
    for (i, x) in inputs.iter().enumerate() {
        let u = randn(x.shape(), &mut rng);
        let g = grads
            .get(xs[i])
            .cloned()
            .unwrap_or_else(|| Tensor::zeros(x.shape()));
        let num = slope(&|e| {
            let mut ins = inputs.to_vec();
            ins[i] = axpy(x, &u, e);
            eval(store, &ins)
        });
        rows.push((format!("input {i}"), dot64(&g, &u), num));
    }
    for id in store.ids().filter(|&id| store.is_trainable(id)) {
        let Some(g) = grads.param(id) else { continue };
        let u = randn(g.shape(), &mut rng);
        let num = slope(&|e| {
            let mut sp = store.clone();
            *sp.get_mut(id) = axpy(store.get(id), &u, e);
            eval(&sp, inputs)
        });
        rows.push((store.name(id).to_string(), dot64(g, &u), num));
    }
    let floor = 1e-3
        * rows
            .iter()
            .map(|r| r.1.abs().max(r.2.abs()))
            .fold(1e-12, f64::max);
    let mut errs: Vec<(f64, &str, f64, f64)> = rows
        .iter()
        .map(|(w, a, n)| {
            (
                (a - n).abs() / a.abs().max(n.abs()).max(floor),
                w.as_str(),
                *a,
                *n,
            )
        })
        .collect();
    errs.sort_by(|a, b| a.0.total_cmp(&b.0));
    let within = errs.iter().filter(|e| e.0 < 5e-2).count() as f64 / errs.len() as f64;
    let median = errs[errs.len() / 2].0;
    let worst: Vec<String> = errs
        .iter()
        .rev()
        .take(5)
        .map(|(e, w, a, n)| format!("{w}: VJP {a:.5e} vs {n:.5e} (rel {e:.2e})"))
        .collect();
    // The input gradient runs through every layer's data-gradient backward, so a bug confined
    // to a few tensors (which the fraction above tolerates) still shows here: a max-pool
    // backward planted to route to the neighbouring pixel put ResNet18's input rows 87–91 %
    // off, while the correct ones are within 7 % (f32 noise of the quotient).
    for e in errs.iter().filter(|e| e.1.starts_with("input")) {
        assert!(
            e.0 < 0.2,
            "{name}: {}: VJP {:.5e} vs {:.5e} (rel {:.2e})",
            e.1,
            e.2,
            e.3,
            e.0
        );
    }
    assert!(
        within >= 0.8 && median < 2e-2,
        "{name}: {:.0} % of {} tensors within 5 %, median error {median:.2e}; worst:\n{}",
        100.0 * within,
        errs.len(),
        worst.join("\n")
    );
}

/// Sets the running statistics to (nearly) the batch statistics of `input`, so that eval-mode
/// BatchNorm normalises like a trained network (default 0/1 statistics shrink the activations
/// layer by layer until everything sits at ReLU kinks).
fn calibrate(store: &mut ParamStore, input: &Tensor, f: &Forward) {
    for _ in 0..40 {
        let upd = {
            let tape = Tape::no_grad();
            let ctx = Ctx::new(&tape, store, BnMode::Train);
            let _ = f(&ctx, &[tape.constant(input.clone())]);
            ctx.into_updates()
        };
        upd.apply(store);
    }
}

const W: f64 = 1.0 / 64.0; // 512 → 8 channels

fn image(shape: &[usize], seed: u64) -> Tensor {
    Tensor::rand_uniform(shape, 0.05, 0.95, seed)
}

#[test]
fn drn_c26() {
    {
        let mode = BnMode::Eval;
        let mut store = ParamStore::new();
        let enc = DrnEncoder::new(
            &mut Builder::new(&mut store, 1),
            "encoder/encoder",
            DrnArch::C26,
            W,
        );
        let input = image(&[2, 3, 16, 32], 1);
        let e2 = enc.clone();
        calibrate(&mut store, &input, &move |c, x| e2.forward(c, x[0]).x);
        check_module_per_tensor(
            &format!("drn_c26 {mode:?}"),
            &store,
            &[input],
            mode,
            Fd::Single,
            &move |c, x| {
                let f = enc.forward(c, x[0]);
                Var::concat(
                    &[
                        f.x.reshape(&[2, 1, 8 * 2 * 4]),
                        f.s3.reshape(&[2, 1, 2 * 2 * 4]),
                    ],
                    2,
                ) + f.s1.mean()
                    + f.s2.mean()
            },
        );
    }
}

#[test]
fn drn_d54() {
    let mut store = ParamStore::new();
    let enc = DrnEncoder::new(
        &mut Builder::new(&mut store, 2),
        "encoder/encoder",
        DrnArch::D54,
        W,
    );
    let input = image(&[2, 3, 16, 32], 2);
    let e2 = enc.clone();
    calibrate(&mut store, &input, &move |c, x| e2.forward(c, x[0]).x);
    check_module_per_tensor(
        "drn_d54",
        &store,
        &[input],
        BnMode::Eval,
        Fd::Single,
        &move |c, x| enc.forward(c, x[0]).x,
    );
}

#[test]
fn resnet18_one_and_two_images() {
    for n in [1, 2] {
        let mut store = ParamStore::new();
        let enc = ResnetEncoder::new(&mut Builder::new(&mut store, 3), "e/encoder", n, 1.0 / 16.0);
        let input = image(&[2, 3 * n, 64, 64], 3);
        let e2 = enc.clone();
        calibrate(&mut store, &input, &move |c, x| e2.forward(c, x[0]).f[4]);
        check_module_per_tensor(
            &format!("resnet18 x{n}"),
            &store,
            &[input],
            BnMode::Eval,
            Fd::Fit,
            &move |c, x| {
                let f = enc.forward(c, x[0]).f;
                f[4].mean_axes(&[2, 3], false) + f[2].mean() + f[0].mean()
            },
        );
    }
}

#[test]
fn reference_decoder() {
    let mut store = ParamStore::new();
    let dec = RefDepthDecoder::new(&mut Builder::new(&mut store, 4), "ref_depth/", 8, W);
    check_module(
        "ref_depth",
        &store,
        &[image(&[3, 8, 2, 4], 4)],
        BnMode::Eval,
        &move |c, x| dec.forward(c, x[0]),
    );
}

fn latent_dist(m: usize, h: usize, w: usize) -> Tensor {
    pairwise_distance(&Tensor::rand_uniform(&[m, 1, h, w], 0.1, 0.5, 9))
}

#[test]
fn spatial_and_temporal_attention() {
    let dist = latent_dist(3, 2, 4);
    let (kernel, colsum) = spatial_kernel(&dist, 0.25);
    let mut store = ParamStore::new();
    let sa = SpatialAttention::new(&mut Builder::new(&mut store, 5), "s", 8);
    check_module(
        "spatial_attn",
        &store,
        &[image(&[3, 8, 2, 4], 5)],
        BnMode::Train,
        &move |c, x| sa.forward(c, x[0], &kernel, &colsum),
    );
    let mut store = ParamStore::new();
    let ta = TemporalAttention::new(&mut Builder::new(&mut store, 6), "t", 16);
    check_module(
        "temporal_attn",
        &store,
        &[image(&[6, 16, 2, 4], 6)],
        BnMode::Train,
        &move |c, x| {
            // The attention maps are derived outside the tape (no gradient); the output carries
            // the whole attention path.
            let (out, _) = ta.forward(c, x[0]);
            out.mean_axes(&[1], false).reshape(&[6 * 8])
        },
    );
}

#[test]
fn spatial_temporal_module() {
    let dist = latent_dist(3, 2, 4);
    // The published module and the two single-layer ablations (spec §8.3); `none` has no blocks.
    for attention in [
        Attention::SpatialTemporal,
        Attention::Spatial,
        Attention::Temporal,
    ] {
        let mut store = ParamStore::new();
        let m = SpaTempModule::with_attention(
            &mut Builder::new(&mut store, 7),
            "spa_temp/module",
            8,
            attention,
        );
        let names: Vec<&str> = store.ids().map(|id| store.name(id)).collect();
        assert_eq!(
            names.iter().any(|n| n.contains("spatial_attn")),
            attention.spatial()
        );
        assert_eq!(
            names.iter().any(|n| n.contains("temp_attn")),
            attention.temporal()
        );
        let modes: &[BnMode] = if attention == Attention::SpatialTemporal {
            &[BnMode::Train, BnMode::Eval]
        } else {
            &[BnMode::Train]
        };
        for &mode in modes {
            let d = dist.clone();
            let m = m.clone();
            check_module(
                &format!("spa_temp {attention:?} {mode:?}"),
                &store,
                &[image(&[3, 8, 2, 4], 7)],
                mode,
                &move |c, x| m.forward(c, x[0], attention.spatial().then_some(&d)).fused,
            );
        }
    }
}

#[test]
fn depth_teacher_and_pose_decoders() {
    let mut store = ParamStore::new();
    let dec = DepthDecoder::new(
        &mut Builder::new(&mut store, 8),
        "depth/decoder",
        [2, 4, 8],
        8,
        1.0 / 16.0,
    );
    let ins = [
        image(&[3, 2, 8, 16], 1),
        image(&[3, 4, 4, 8], 2),
        image(&[3, 8, 2, 4], 3),
        image(&[3, 8, 2, 4], 4),
    ];
    check_module("depth_decoder", &store, &ins, BnMode::Eval, &move |c, x| {
        let d = dec.forward(c, x[0], x[1], x[2], x[3]);
        d[0].mean_axes(&[1], false) + d[1].mean() + d[2].mean() + d[3].mean()
    });

    let mut store = ParamStore::new();
    let ch = [4, 4, 8, 16, 32];
    let dec = TeacherDepthDecoder::new(
        &mut Builder::new(&mut store, 9),
        "teacher_depth/decoder",
        ch,
        1.0 / 16.0,
    );
    // f4 must be at least 2 pixels high for the reflection padding (64×128 input → f4 2×4).
    let ins: Vec<Tensor> = (0..5)
        .map(|k| image(&[1, ch[k], 32 >> k, 64 >> k], k as u64))
        .collect();
    check_module(
        "teacher_decoder",
        &store,
        &ins,
        BnMode::Eval,
        &move |c, x| {
            let d = dec.forward(c, &[x[0], x[1], x[2], x[3], x[4]]);
            d[0].mean_axes(&[1], false) + d[1].mean() + d[2].mean() + d[3].mean()
        },
    );

    let mut store = ParamStore::new();
    let dec = PoseDecoder::new(
        &mut Builder::new(&mut store, 10),
        "pose/net",
        32,
        1.0 / 16.0,
    );
    check_module(
        "pose_decoder",
        &store,
        &[image(&[2, 32, 2, 4], 5)],
        BnMode::Eval,
        &move |c, x| {
            let o = dec.forward(c, x[0]);
            Var::concat(&[o.axisangle, o.translation], 3).scale(100.0)
        },
    );
}

#[test]
fn tcdepth_end_to_end() {
    let mut store = ParamStore::new();
    let m = TcDepth::new(&mut store, &ModelConfig { width: W, seed: 11 });
    // The distance matrix and the reference decoder's input are detached by design (§2.4,
    // §2.5.1); hold the distance fixed and leave r out of the objective, so the finite
    // difference sees only differentiable paths.
    let dist = latent_dist(3, 2, 4);
    check_module(
        "tcdepth",
        &store,
        &[image(&[1, 3, 3, 16, 32], 11)],
        BnMode::Eval,
        &move |c, x| {
            let o = m
                .forward_with_distance(c, x[0], Some(dist.clone()))
                .expect("legal size");
            let d = &o.depth.disp;
            d[0][0].mean_axes(&[1], false) + d[1][1].mean() + d[2][3].mean()
        },
    );
}

/// Every attention ablation (spec §8.3) changes the graph between the encoder and the depth
/// decoder. The encoder is checked on its own (`drn_c26`, per tensor: its kinks are too dense
/// for an all-at-once difference), so here it is frozen and its input fixed, and every tensor
/// after it — attention layers, reference decoder, depth decoder — is perturbed at once.
#[test]
fn tcdepth_attention_variants() {
    for attention in [
        Attention::SpatialTemporal,
        Attention::Spatial,
        Attention::Temporal,
        Attention::None,
    ] {
        let mut store = ParamStore::new();
        let variant = TcDepthVariant {
            encoder: DrnArch::C26,
            attention,
        };
        let m = TcDepth::with_variant(&mut store, &ModelConfig { width: W, seed: 11 }, variant);
        assert_eq!(m.ref_depth.is_some(), attention.spatial());
        let names: Vec<String> = store.ids().map(|id| store.name(id).to_string()).collect();
        assert_eq!(
            names.iter().any(|n| n.starts_with("ref_depth/")),
            attention.spatial(),
            "{attention:?}"
        );
        assert_eq!(
            names.iter().any(|n| n.starts_with("spa_temp/")),
            attention != Attention::None,
            "{attention:?}"
        );
        let ids: Vec<_> = store.ids().collect();
        for id in ids {
            if store.name(id).starts_with("encoder/") && store.kind(id) == tcdepth::nn::Kind::Param
            {
                store.set_trainable(id, false);
            }
        }
        let dist = attention.spatial().then(|| latent_dist(3, 2, 4));
        let img = image(&[1, 3, 3, 16, 32], 11);
        check_module(
            &format!("tcdepth {attention:?}"),
            &store,
            &[],
            BnMode::Eval,
            &move |c, _| {
                let o = m
                    .forward_with_distance(c, c.tape.constant(img.clone()), dist.clone())
                    .expect("legal size");
                assert_eq!(o.ref_disp.is_some(), attention.spatial());
                let d = &o.depth.disp;
                d[0][0].mean_axes(&[1], false) + d[1][1].mean() + d[2][3].mean()
            },
        );
    }
}

#[test]
fn single_layers() {
    use tcdepth::nn::{BatchNorm2d, Conv2d, Conv2dParams, ConvBlock};
    let mut store = ParamStore::new();
    let conv = Conv2d::new(
        &mut Builder::new(&mut store, 1),
        "c",
        3,
        4,
        3,
        Conv2dParams::new(2, 2, 2),
        true,
    );
    check_module(
        "conv",
        &store,
        &[image(&[2, 3, 9, 11], 1)],
        BnMode::Eval,
        &move |c, x| conv.forward(c, x[0]),
    );
    for mode in [BnMode::Train, BnMode::Eval] {
        let mut store = ParamStore::new();
        let bn = BatchNorm2d::new(&mut Builder::new(&mut store, 1), "b", 4);
        let t = store.find("b.weight").unwrap();
        *store.get_mut(t) = Tensor::rand_uniform(&[4], 0.5, 1.5, 3);
        check_module(
            &format!("bn {mode:?}"),
            &store,
            &[image(&[2, 4, 3, 5], 2)],
            mode,
            &move |c, x| bn.forward(c, x[0]),
        );
    }
    let mut store = ParamStore::new();
    let cb = ConvBlock::new(&mut Builder::new(&mut store, 1), "cb", 3, 4);
    check_module(
        "convblock",
        &store,
        &[image(&[2, 3, 5, 7], 1)],
        BnMode::Eval,
        &move |c, x| {
            use tcdepth::model::decoders::upsample2x;
            upsample2x(cb.forward(c, x[0]))
        },
    );
}
