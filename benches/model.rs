//! Network benchmarks (BENCHMARKS.md "Networks"):
//!
//! * `tcdepth_infer/192x640`, `tcdepth_infer/96x320`: TC-Depth inference (§1 steps 2–6, eval
//!   BatchNorm, no-grad tape) on one image triplet (B = 1).
//! * `tcdepth_infer_per_frame/192x640`: what one more frame of a sequence costs when the frames'
//!   codes are kept (`infer::FrameWindow`): the encoder on the new image, then the triplet's
//!   attention and decoders from three codes (`TcDepth::encode`, `TcDepth::forward_encoded`).
//! * `networks_fwd_bwd/96x320`: one training-style forward + backward of every network without
//!   losses (B = 1): TC-Depth (train BatchNorm), the pose net on both pairs, the frozen teacher
//!   (no-grad, train BatchNorm); the backward seeds the sum of all disparity means and poses.
//!
//! Run: `cargo bench --bench model` (criterion; 10 samples each).

use criterion::{Criterion, criterion_group, criterion_main};
use tcdepth::Tensor;
use tcdepth::autograd::{Tape, Var};
use tcdepth::model::{DrnFeatures, ModelConfig, PoseNet, TcDepth, TcDepthCode, Teacher, Training};
use tcdepth::nn::{BnMode, Ctx, ParamStore};

fn infer(c: &mut Criterion) {
    tcdepth::tensor::alloc::tune_allocator();
    let mut store = ParamStore::new();
    let model = TcDepth::new(&mut store, &ModelConfig::default());
    let mut g = c.benchmark_group("tcdepth_infer");
    g.sample_size(10);
    for (h, w) in [(192, 640), (96, 320)] {
        let images = Tensor::rand_uniform(&[1, 3, 3, h, w], 0.0, 1.0, 1);
        g.bench_function(format!("{h}x{w}"), |b| {
            b.iter(|| {
                let tape = Tape::no_grad();
                let ctx = Ctx::new(&tape, &store, BnMode::Eval);
                let o = model.forward(&ctx, tape.constant(images.clone())).unwrap();
                o.depth.disp[0][0].to_tensor()
            })
        });
    }
    g.finish();
    let mut g = c.benchmark_group("tcdepth_infer_per_frame");
    g.sample_size(10);
    let (h, w) = (192, 640);
    let frames = Tensor::rand_uniform(&[3, 3, h, w], 0.0, 1.0, 1);
    let codes = {
        let tape = Tape::no_grad();
        let ctx = Ctx::new(&tape, &store, BnMode::Eval);
        let code = model.encode(&ctx, tape.constant(frames.clone())).unwrap();
        let f = code.features;
        let r = code.ref_disp.map(|r| r.to_tensor());
        ([f.s1, f.s2, f.s3, f.x].map(|v| v.to_tensor()), r)
    };
    let newest = frames.slice(0, 2, 3);
    g.bench_function(format!("{h}x{w}"), |b| {
        b.iter(|| {
            let tape = Tape::no_grad();
            let ctx = Ctx::new(&tape, &store, BnMode::Eval);
            // The new frame's code is computed (and, in a sequence, kept); the triplet's other
            // two come from the window.
            let fresh = model.encode(&ctx, tape.constant(newest.clone())).unwrap();
            std::hint::black_box(fresh.features.x.to_tensor());
            let c = |t: &Tensor| tape.constant(t.clone());
            let code = TcDepthCode {
                features: DrnFeatures {
                    s1: c(&codes.0[0]),
                    s2: c(&codes.0[1]),
                    s3: c(&codes.0[2]),
                    x: c(&codes.0[3]),
                },
                ref_disp: codes.1.as_ref().map(c),
            };
            let o = model.forward_encoded(&ctx, code, None).unwrap();
            o.depth.disp[0][0].to_tensor()
        })
    });
    g.finish();
}

fn fwd_bwd(c: &mut Criterion) {
    tcdepth::tensor::alloc::tune_allocator();
    let mut store = ParamStore::new();
    let cfg = ModelConfig::default();
    let model = TcDepth::new(&mut store, &cfg);
    let pose = PoseNet::new(&mut store, &cfg);
    let teacher = Teacher::new(&mut store, &cfg, Training::Frozen);
    let (h, w) = (96, 320);
    let images = Tensor::rand_uniform(&[1, 3, 3, h, w], 0.0, 1.0, 2);
    let mut g = c.benchmark_group("networks_fwd_bwd");
    g.sample_size(10);
    g.bench_function(format!("{h}x{w}"), |b| {
        b.iter(|| {
            let tape = Tape::new();
            let ctx = Ctx::new(&tape, &store, BnMode::Train);
            let x = tape.constant(images.clone());
            let o = model.forward(&ctx, x).unwrap();
            let view = |v: usize| x.slice(1, v, v + 1).reshape(&[1, 3, h, w]);
            let (f0, fm1, fp1) = (view(0), view(1), view(2));
            let p_m1 = pose.forward(&ctx, Var::concat(&[fm1, f0], 1));
            let p_p1 = pose.forward(&ctx, Var::concat(&[f0, fp1], 1));
            let t_tape = Tape::no_grad();
            let t_ctx = Ctx::new(&t_tape, &store, BnMode::Train);
            let _t = teacher
                .forward(&t_ctx, t_tape.constant(f0.to_tensor()))
                .unwrap();
            let mut loss = o.ref_disp.expect("reference decoder").mean();
            for v in 0..3 {
                for s in 0..4 {
                    loss = loss + o.depth.disp[v][s].mean();
                }
            }
            for p in [p_m1, p_p1] {
                loss = loss + p.axisangle.sum() + p.translation.sum();
            }
            tape.backward(loss)
        })
    });
    g.finish();
}

criterion_group!(benches, infer, fwd_bwd);
criterion_main!(benches);
