//! Parity runners for the network kinds (§2): drn_encoder, resnet_encoder, ref_depth_decoder,
//! spa_temp, depth_decoder, teacher_depth_decoder, pose_decoder, full_forward.
//!
//! Weights come from the README formula (`tcdepth::parity::init_store`). Gradient cases build
//! `L = Σ_t Σ_i objective_weights(t)_i · t_i` on the tape and compare the named `grad.*`.

use tcdepth::autograd::{Grads, Tape, Var};
use tcdepth::geometry::{PoseRotation, transformation_from_parameters};
use tcdepth::model::attention::latent_intrinsics;
use tcdepth::model::decoders::{DepthDecoder, RefDepthDecoder, TeacherDepthDecoder};
use tcdepth::model::{
    DrnArch, DrnEncoder, ModelConfig, PoseDecoder, ResnetEncoder, SpaTempModule, TcDepth,
    pairwise_distance,
};
use tcdepth::nn::{BnMode, Builder, Ctx, ParamStore};
use tcdepth::parity::kinks::{KinkReplay, KinkStats};
use tcdepth::parity::{CaseFile, Check, init_store};
use tcdepth::{Error, Result, Tensor};

use super::Runner;

/// Outputs compare to 1e-4 of their magnitude, gradients to 1e-3 (README), or 4× the f64 floor.
const OUT_TOL: f64 = 1e-4;
const GRAD_TOL: f64 = 1e-3;

pub fn runners() -> Vec<(&'static str, Runner)> {
    vec![
        ("drn_encoder", drn_encoder),
        ("resnet_encoder", resnet_encoder),
        ("ref_depth_decoder", ref_depth_decoder),
        ("spa_temp", spa_temp),
        ("depth_decoder", depth_decoder),
        ("teacher_depth_decoder", teacher_depth_decoder),
        ("pose_decoder", pose_decoder),
        ("full_forward", full_forward),
    ]
}

fn bn_mode(case: &CaseFile) -> BnMode {
    match case.entry["bn_mode"].as_str() {
        Some("train") => BnMode::Train,
        _ => BnMode::Eval,
    }
}

fn has_grads(case: &CaseFile) -> bool {
    !case.grad_names().is_empty()
}

fn tape_for(case: &CaseFile) -> Tape {
    if has_grads(case) {
        Tape::new()
    } else {
        Tape::no_grad()
    }
}

/// Fills every component of the case from the README formula, then applies the case's buffer
/// overrides (for example running statistics that make eval mode really normalise).
fn init(store: &mut ParamStore, case: &CaseFile) -> Result<()> {
    let comps: Vec<String> = case.entry["components"]
        .as_array()
        .map(|a| {
            a.iter()
                .filter_map(|c| c.as_str().map(str::to_string))
                .collect()
        })
        .unwrap_or_default();
    for c in comps {
        init_store(store, &c, &format!("{c}/"));
    }
    let n = case.apply_buffers(store)?;
    if n > 0 {
        println!("  {}: {n} buffer(s) from the case file", case.name());
    }
    Ok(())
}

/// Compares the named outputs.
fn outputs(case: &CaseFile, outs: &[(&str, Tensor)]) -> Result<Vec<Check>> {
    let checks: Vec<Check> = outs
        .iter()
        .map(|(n, t)| case.compare("outputs", n, t, OUT_TOL))
        .collect::<Result<_>>()?;
    if std::env::var_os("TCDEPTH_PARITY_DEBUG").is_some() {
        for c in &checks {
            println!("  {}: rel {:.3e} (tol {:.1e})", c.tensor, c.rel_err, c.tol);
        }
    }
    Ok(checks)
}

/// `L = Σ_t <w_t, t>` over the objective's outputs.
fn objective<'t>(case: &CaseFile, tape: &'t Tape, outs: &[(&str, Var<'t>)]) -> Result<Var<'t>> {
    let names: Vec<String> = case.entry["objective"]["outputs"]
        .as_array()
        .map(|a| {
            a.iter()
                .filter_map(|c| c.as_str().map(str::to_string))
                .collect()
        })
        .unwrap_or_default();
    let mut total: Option<Var<'t>> = None;
    for n in &names {
        let (_, v) = outs
            .iter()
            .find(|(m, _)| m == n)
            .ok_or_else(|| Error::Data(format!("objective output `{n}` not produced")))?;
        let w = case.objective_weights(n)?.reshape(&v.shape());
        let term = (*v * tape.constant(w)).sum();
        total = Some(match total {
            Some(t) => t + term,
            None => term,
        });
    }
    total.ok_or_else(|| Error::Data("empty objective".into()))
}

/// Compares every gradient of the manifest: `<component>/<param>` from the store, inputs from
/// `leaves`. A parameter that received no gradient compares as zeros.
fn gradients(
    case: &CaseFile,
    store: &ParamStore,
    grads: &Grads,
    leaves: &[(&str, Var<'_>)],
) -> Result<Vec<Check>> {
    let mut checks = Vec::new();
    for name in case.grad_names() {
        let g = if let Some(id) = store.find(&name) {
            grads
                .param(id)
                .cloned()
                .unwrap_or_else(|| Tensor::zeros(store.get(id).shape()))
        } else if let Some((_, v)) = leaves.iter().find(|(n, _)| *n == name) {
            grads
                .get(*v)
                .cloned()
                .unwrap_or_else(|| Tensor::zeros(&v.shape()))
        } else {
            return Err(Error::Data(format!(
                "gradient `{name}`: no such parameter or input"
            )));
        };
        if std::env::var_os("TCDEPTH_PARITY_DEBUG").is_some() {
            let e = &case.entry["grads"][&name];
            let r = case.raw(e["tensor"].as_str().unwrap_or_default())?;
            let stride = e["stride"].as_u64().unwrap_or(1) as usize;
            let ours: Vec<f32> = (0..r.numel().min(6))
                .map(|j| g.data()[j * stride])
                .collect();
            println!(
                "  {name}: ours {ours:?}\n  {name}: ref  {:?}",
                &r.data()[..r.numel().min(6)]
            );
        }
        let c = case.compare("grads", &name, &g, GRAD_TOL)?;
        if std::env::var_os("TCDEPTH_PARITY_DEBUG").is_some() {
            println!("  {}: rel {:.3e} (tol {:.1e})", c.tensor, c.rel_err, c.tol);
        }
        checks.push(c);
    }
    Ok(checks)
}

fn leaf<'t>(tape: &'t Tape, case: &CaseFile, name: &str) -> Result<Var<'t>> {
    Ok(tape.leaf(case.input(name)?))
}

fn drn_encoder(case: &CaseFile) -> Result<Vec<Check>> {
    let mut store = ParamStore::new();
    let enc = DrnEncoder::new(
        &mut Builder::new(&mut store, 0),
        "encoder/encoder",
        DrnArch::C26,
        1.0,
    );
    init(&mut store, case)?;
    let tape = tape_for(case);
    let image = leaf(&tape, case, "image")?;
    let s = image.shape();
    let ctx = Ctx::new(&tape, &store, bn_mode(case));
    let f = enc.forward(&ctx, image.reshape(&[s[0] * s[1], s[2], s[3], s[4]]));
    let outs = [("S1", f.s1), ("S2", f.s2), ("S3", f.s3), ("X", f.x)];
    let mut checks = outputs(case, &outs.map(|(n, v)| (n, v.to_tensor())))?;
    if has_grads(case) {
        let l = objective(case, &tape, &outs)?;
        let g = tape.backward(l);
        checks.extend(gradients(case, &store, &g, &[("image", image)])?);
    }
    Ok(checks)
}

fn resnet_encoder(case: &CaseFile) -> Result<Vec<Check>> {
    let n_img = case.option("num_input_images").as_u64().unwrap_or(1) as usize;
    let comp = case.entry["components"][0]
        .as_str()
        .unwrap_or("teacher_encoder")
        .to_string();
    let mut store = ParamStore::new();
    let enc = ResnetEncoder::new(
        &mut Builder::new(&mut store, 0),
        &format!("{comp}/encoder"),
        n_img,
        1.0,
    );
    init(&mut store, case)?;
    let tape = tape_for(case);
    let in_name = if n_img == 1 { "image" } else { "image_pair" };
    let x = leaf(&tape, case, in_name)?;
    let kinks = replay_kinks(case, &tape)?;
    let ctx = Ctx::new(&tape, &store, bn_mode(case));
    let f = enc.forward(&ctx, x).f;
    if let Some(k) = kinks {
        k.finish(case)?;
    }
    let outs = [
        ("f0", f[0]),
        ("f1", f[1]),
        ("f2", f[2]),
        ("f3", f[3]),
        ("f4", f[4]),
    ];
    let mut checks = outputs(case, &outs.map(|(n, v)| (n, v.to_tensor())))?;
    if has_grads(case) {
        let l = objective(case, &tape, &outs)?;
        let g = tape.backward(l);
        checks.extend(gradients(case, &store, &g, &[(in_name, x)])?);
    }
    Ok(checks)
}

/// A case's kink replay (its `kinks` file, see `tcdepth::parity::kinks`), installed on `tape`.
struct Kinks {
    calls: (usize, usize),
    seen: std::rc::Rc<std::cell::RefCell<(KinkStats, Vec<String>)>>,
}

fn replay_kinks(case: &CaseFile, tape: &Tape) -> Result<Option<Kinks>> {
    let Some(file) = case.entry["kinks"].as_str() else {
        return Ok(None);
    };
    let path = case.path.with_file_name(file);
    let replay = KinkReplay::open(&path)?;
    let calls = (replay.relu.len(), replay.pool.len());
    Ok(Some(Kinks {
        calls,
        seen: replay.install(tape),
    }))
}

impl Kinks {
    /// Fails on a replay error or a call count that differs from the file's, and prints what
    /// was replayed.
    fn finish(self, case: &CaseFile) -> Result<()> {
        let (stats, errors) = &*self.seen.borrow();
        if let Some(e) = errors.first() {
            return Err(Error::Data(format!("{}: kink replay: {e}", case.name())));
        }
        if (stats.relu_calls, stats.pool_calls) != self.calls {
            return Err(Error::Data(format!(
                "{}: the kinks file lists {} ReLU and {} max-pool calls, the model made {} and {}",
                case.name(),
                self.calls.0,
                self.calls.1,
                stats.relu_calls,
                stats.pool_calls
            )));
        }
        println!("parity {}: {}", case.name(), stats.summary());
        Ok(())
    }
}

/// (B, 3, C, h, w) → (3B, C, h, w).
fn flat_views(v: Var<'_>) -> Var<'_> {
    let s = v.shape();
    v.reshape(&[s[0] * s[1], s[2], s[3], s[4]])
}

fn ref_depth_decoder(case: &CaseFile) -> Result<Vec<Check>> {
    let mut store = ParamStore::new();
    let dec = RefDepthDecoder::new(&mut Builder::new(&mut store, 0), "ref_depth/", 512, 1.0);
    init(&mut store, case)?;
    let tape = tape_for(case);
    let x = leaf(&tape, case, "X")?;
    let ctx = Ctx::new(&tape, &store, BnMode::Eval);
    let r = dec.forward(&ctx, flat_views(x));
    let bins = store
        .get(store.find("ref_depth/ref_disp").expect("bins"))
        .clone();
    let mut checks = outputs(case, &[("ref_disp", r.to_tensor()), ("bins", bins)])?;
    if has_grads(case) {
        let l = objective(case, &tape, &[("ref_disp", r)])?;
        let g = tape.backward(l);
        checks.extend(gradients(case, &store, &g, &[("X", x)])?);
    }
    Ok(checks)
}

fn inv_k_tensor(h: usize, w: usize) -> Tensor {
    let (_, ik) = latent_intrinsics(h, w);
    Tensor::from_vec(&[1, 4, 4], ik.iter().flatten().copied().collect())
}

fn spa_temp(case: &CaseFile) -> Result<Vec<Check>> {
    let mut store = ParamStore::new();
    let m = SpaTempModule::new(&mut Builder::new(&mut store, 0), "spa_temp/module", 512);
    init(&mut store, case)?;
    let tape = tape_for(case);
    let x = leaf(&tape, case, "X")?;
    let rd = case.input("ref_disp")?;
    let s = rd.shape().to_vec();
    let dist = pairwise_distance(&rd.reshape(&[s[0] * s[1], 1, s[3], s[4]]));
    let ctx = Ctx::new(&tape, &store, bn_mode(case));
    let o = m.forward(&ctx, flat_views(x), Some(&dist));
    let mut checks = outputs(
        case,
        &[
            ("inv_K_latent", inv_k_tensor(s[3], s[4])),
            ("distance", dist.clone()),
            ("fused", o.fused.to_tensor()),
            (
                "spatial_attn",
                o.spatial_attn.clone().expect("spatial layers"),
            ),
            ("temp_attn", o.temporal_attn().expect("temporal layers")),
        ],
    )?;
    if std::env::var_os("TCDEPTH_PARITY_DEBUG").is_some() {
        let e = &case.entry["outputs"]["fused"];
        let stride = e["stride"].as_u64().unwrap_or(1) as usize;
        let r = case.raw("sample.fused")?;
        let (xv, fv) = (x.to_tensor(), o.fused.to_tensor());
        let (mut emax, mut rmax) = (0.0f64, 0.0f64);
        for (j, &rv) in r.data().iter().enumerate() {
            let i = j * stride;
            let dr = (rv - xv.data()[i]) as f64;
            let d_ours = (fv.data()[i] - xv.data()[i]) as f64;
            rmax = rmax.max(dr.abs());
            emax = emax.max((d_ours - dr).abs());
        }
        println!(
            "  fused - X: max |ref| {rmax:.3e}, max err {emax:.3e} (rel {:.3e})",
            emax / rmax
        );
    }
    if has_grads(case) {
        let l = objective(case, &tape, &[("fused", o.fused)])?;
        let g = tape.backward(l);
        // Our γ gradient disagrees with the reference's, so check it against a central
        // difference of the (matching) forward at the full case size: this is what shows
        // the disagreement is the reference's, not a wrong backward here (README, parity).
        let gid = store
            .find("spa_temp/module.0.spatial_attn.gamma")
            .ok_or_else(|| Error::Data("spa_temp: no module.0 gamma".into()))?;
        let analytic = g.param(gid).map_or(0.0, |t| t.data()[0] as f64);
        let w = case.objective_weights("fused")?;
        let xin = x.to_tensor();
        let eval = |st: &ParamStore| -> f64 {
            let t2 = Tape::no_grad();
            let c2 = Ctx::new(&t2, st, bn_mode(case));
            let f = m.forward(&c2, flat_views(t2.constant(xin.clone())), Some(&dist));
            let f = f.fused.to_tensor();
            f.data()
                .iter()
                .zip(w.data())
                .map(|(&a, &b)| a as f64 * b as f64)
                .sum()
        };
        let eps = 3e-3f32;
        let (mut sp, mut sm) = (store.clone(), store.clone());
        sp.get_mut(gid).data_mut()[0] += eps;
        sm.get_mut(gid).data_mut()[0] -= eps;
        let fd = (eval(&sp) - eval(&sm)) / (2.0 * eps as f64);
        let rel = (fd - analytic).abs() / fd.abs().max(1e-30);
        if std::env::var_os("TCDEPTH_PARITY_DEBUG").is_some() {
            println!(
                "  d/dγ₀: central difference {fd:.6e}, backward {analytic:.6e} (rel {rel:.1e})"
            );
        }
        if rel > 2e-3 {
            return Err(Error::Data(format!(
                "spa_temp: backward dL/dγ₀ {analytic:.6e} ≠ central difference {fd:.6e}"
            )));
        }
        checks.extend(gradients(case, &store, &g, &[("X", x)])?);
    }
    Ok(checks)
}

const FRAMES: [&str; 3] = ["0", "m1", "p1"];

fn depth_decoder(case: &CaseFile) -> Result<Vec<Check>> {
    let mut store = ParamStore::new();
    let dec = DepthDecoder::new(
        &mut Builder::new(&mut store, 0),
        "depth/decoder",
        [32, 64, 128],
        512,
        1.0,
    );
    init(&mut store, case)?;
    let tape = tape_for(case);
    let [s1, s2, s3, f] = ["S1", "S2", "S3", "F"].map(|n| leaf(&tape, case, n));
    let (s1, s2, s3, f) = (s1?, s2?, s3?, f?);
    let ctx = Ctx::new(&tape, &store, BnMode::Eval);
    let b = s1.shape()[0];
    // Shared weights, no BatchNorm: decoding the 3·B images at once equals decoding view by view.
    let d = dec.forward(
        &ctx,
        flat_views(s1),
        flat_views(s2),
        flat_views(s3),
        flat_views(f),
    );
    let mut named: Vec<(String, Var)> = Vec::new();
    for (v, fr) in FRAMES.iter().enumerate() {
        for (k, dk) in d.iter().enumerate() {
            let ds = dk.shape();
            let one = dk
                .reshape(&[b, 3, 1, ds[2], ds[3]])
                .slice(1, v, v + 1)
                .reshape(&[b, 1, ds[2], ds[3]]);
            named.push((format!("disp_{fr}_s{k}"), one));
        }
    }
    let outs: Vec<(&str, Var)> = named.iter().map(|(n, v)| (n.as_str(), *v)).collect();
    let mut checks = outputs(
        case,
        &outs
            .iter()
            .map(|(n, v)| (*n, v.to_tensor()))
            .collect::<Vec<_>>(),
    )?;
    if has_grads(case) {
        let l = objective(case, &tape, &outs)?;
        let g = tape.backward(l);
        checks.extend(gradients(
            case,
            &store,
            &g,
            &[("S1", s1), ("S2", s2), ("S3", s3), ("F", f)],
        )?);
    }
    Ok(checks)
}

fn teacher_depth_decoder(case: &CaseFile) -> Result<Vec<Check>> {
    let mut store = ParamStore::new();
    let dec = TeacherDepthDecoder::new(
        &mut Builder::new(&mut store, 0),
        "teacher_depth/decoder",
        [64, 64, 128, 256, 512],
        1.0,
    );
    init(&mut store, case)?;
    let tape = tape_for(case);
    let mut t = Vec::new();
    for k in 0..5 {
        t.push(leaf(&tape, case, &format!("T{k}"))?);
    }
    let f: [Var; 5] = [t[0], t[1], t[2], t[3], t[4]];
    let ctx = Ctx::new(&tape, &store, BnMode::Eval);
    let d = dec.forward(&ctx, &f);
    let outs = [
        ("disp_s0", d[0]),
        ("disp_s1", d[1]),
        ("disp_s2", d[2]),
        ("disp_s3", d[3]),
    ];
    let mut checks = outputs(case, &outs.map(|(n, v)| (n, v.to_tensor())))?;
    if has_grads(case) {
        let l = objective(case, &tape, &outs)?;
        let g = tape.backward(l);
        let names = ["T0", "T1", "T2", "T3", "T4"];
        let leaves: Vec<(&str, Var)> = names.iter().copied().zip(f).collect();
        checks.extend(gradients(case, &store, &g, &leaves)?);
    }
    Ok(checks)
}

fn pose_decoder(case: &CaseFile) -> Result<Vec<Check>> {
    let mut store = ParamStore::new();
    let dec = PoseDecoder::new(&mut Builder::new(&mut store, 0), "pose/net", 512, 1.0);
    init(&mut store, case)?;
    let tape = tape_for(case);
    let p4 = leaf(&tape, case, "P4")?;
    let ctx = Ctx::new(&tape, &store, BnMode::Eval);
    let o = dec.forward(&ctx, p4);
    let b = p4.shape()[0];
    // The first of the two predicted transforms (§2.10), (B, 1, 3) each.
    let aa = o.axisangle.slice(1, 0, 1).reshape(&[b, 1, 3]);
    let tr = o.translation.slice(1, 0, 1).reshape(&[b, 1, 3]);
    let t_fwd = transformation_from_parameters(aa, tr, false, PoseRotation::Reference);
    let t_inv = transformation_from_parameters(aa, tr, true, PoseRotation::Reference);
    let outs = [
        ("axisangle", o.axisangle),
        ("translation", o.translation),
        ("T_fwd", t_fwd),
        ("T_inv", t_inv),
    ];
    let mut checks = outputs(case, &outs.map(|(n, v)| (n, v.to_tensor())))?;
    if has_grads(case) {
        let l = objective(case, &tape, &outs)?;
        let g = tape.backward(l);
        checks.extend(gradients(case, &store, &g, &[("P4", p4)])?);
    }
    Ok(checks)
}

fn full_forward(case: &CaseFile) -> Result<Vec<Check>> {
    let mut store = ParamStore::new();
    let model = TcDepth::new(&mut store, &ModelConfig::default());
    init(&mut store, case)?;
    // full_forward_eval stores all-zero gradients (the reference ran its eval path without
    // gradients): only its outputs are compared.
    let grads_meaningful = case.grad_names().iter().any(|n| {
        case.entry["grads"][n]["stats"]["absmax"]
            .as_f64()
            .unwrap_or(0.0)
            > 0.0
    });
    let tape = if grads_meaningful {
        Tape::new()
    } else {
        Tape::no_grad()
    };
    let image = leaf(&tape, case, "image")?;
    let ctx = Ctx::new(&tape, &store, bn_mode(case));
    let o = model.forward(&ctx, image)?;
    let b = image.shape()[0];
    let v5 = |v: Var| {
        let s = v.shape();
        v.to_tensor().reshape(&[b, 3, s[1], s[2], s[3]])
    };
    let mut named: Vec<(String, Var)> = Vec::new();
    for (v, fr) in FRAMES.iter().enumerate() {
        for k in 0..4 {
            named.push((format!("disp_{fr}_s{k}"), o.depth.disp[v][k]));
        }
    }
    let mut outs: Vec<(&str, Tensor)> = vec![
        ("S1", v5(o.features.s1)),
        ("S2", v5(o.features.s2)),
        ("S3", v5(o.features.s3)),
        ("X", v5(o.features.x)),
        ("ref_disp", v5(o.ref_disp.expect("reference decoder"))),
        ("distance", o.distance.clone().expect("distance")),
        ("fused", v5(o.spa_temp.fused)),
        (
            "spatial_attn",
            o.spa_temp.spatial_attn.clone().expect("spatial layers"),
        ),
        (
            "temp_attn",
            o.spa_temp.temporal_attn().expect("temporal layers"),
        ),
    ];
    outs.extend(named.iter().map(|(n, v)| (n.as_str(), v.to_tensor())));
    let mut checks = outputs(case, &outs)?;
    if grads_meaningful {
        let objs: Vec<(&str, Var)> = named.iter().map(|(n, v)| (n.as_str(), *v)).collect();
        let l = objective(case, &tape, &objs)?;
        let g = tape.backward(l);
        checks.extend(gradients(case, &store, &g, &[("image", image)])?);
    }
    Ok(checks)
}
