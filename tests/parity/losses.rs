//! Parity runners for the loss kinds (MANIFEST.md §3: ssim, reprojection_loss, smooth_loss,
//! geometric_loss, cycle_mask, motion_mask, auto_mask, reference_loss, full_loss).

use tcdepth::geometry::{PoseRotation, transformation_from_parameters};
use tcdepth::loss::{self, LossInputs, LossOptions, SourcePose, TieNoise};
use tcdepth::parity::{CaseFile, Check};
use tcdepth::{Tape, Tensor, Var};

use super::Runner;

/// Output/gradient tolerance of the standalone loss cases (MANIFEST §4: well conditioned).
const TOL: f64 = 1e-4;
const GRAD_TOL: f64 = 1e-3;

pub fn runners() -> Vec<(&'static str, Runner)> {
    vec![
        ("smooth_loss", smooth_loss),
        ("geometric_loss", geometric_loss),
        ("cycle_mask", cycle_mask),
        ("motion_mask", motion_mask),
        ("auto_mask", auto_mask),
        ("reference_loss", reference_loss),
        ("reprojection_loss", reprojection_loss),
        ("full_loss", full_loss),
    ]
}

/// `L = Σ_t ⟨wave("objective/<t>"), t⟩` over the case's objective outputs, on the tape.
fn objective<'t>(case: &CaseFile, outs: &[(&str, Var<'t>)]) -> tcdepth::Result<Var<'t>> {
    let mut total: Option<Var<'t>> = None;
    for (name, v) in outs {
        let w = case.objective_weights(name)?.reshape(&v.shape());
        let term = v.mask_mul(&w).sum();
        total = Some(match total {
            None => term,
            Some(t) => t + term,
        });
    }
    Ok(total.expect("objective over at least one output"))
}

/// Counts elements that differ from the stored 0/1 (or soft) mask, full or sampled; allowed:
/// `max_flips` (MANIFEST §4: a decision within rounding of its threshold may flip).
fn compare_mask(
    case: &CaseFile,
    name: &str,
    ours: &Tensor,
    max_flips: usize,
) -> tcdepth::Result<Check> {
    let e = &case.entry["outputs"][name];
    let tname = e["tensor"].as_str().unwrap_or_default().to_string();
    let stride = if e["stored"] == "sample" {
        e["stride"].as_u64().unwrap_or(1) as usize
    } else {
        1
    };
    let reference = case.raw(&tname)?;
    let flips = reference
        .data()
        .iter()
        .enumerate()
        .filter(|&(j, r)| ours.data()[j * stride] != *r)
        .count();
    if flips > 0 {
        println!(
            "  {}: {name}: {flips} of {} stored mask elements differ",
            case.name(),
            reference.numel()
        );
    }
    Ok(Check {
        tensor: tname,
        rel_err: flips as f64,
        tol: max_flips as f64,
    })
}

fn smooth_loss(case: &CaseFile) -> tcdepth::Result<Vec<Check>> {
    let tape = Tape::new();
    let disp = tape.leaf(case.input("disp")?);
    let img = tape.leaf(case.input("img")?);
    let smooth = loss::smooth_loss(disp, img);
    let smooth_norm = loss::edge_aware_smoothness(disp, img);
    let obj = objective(case, &[("smooth", smooth), ("smooth_norm", smooth_norm)])?;
    let g = tape.backward(obj);
    Ok(vec![
        case.compare("outputs", "smooth", &smooth.to_tensor(), TOL)?,
        case.compare("outputs", "smooth_norm", &smooth_norm.to_tensor(), TOL)?,
        case.compare("grads", "disp", g.get(disp).unwrap(), GRAD_TOL)?,
        case.compare("grads", "img", g.get(img).unwrap(), GRAD_TOL)?,
    ])
}

fn geometric_loss(case: &CaseFile) -> tcdepth::Result<Vec<Check>> {
    let tape = Tape::new();
    let dw = tape.leaf(case.input("depth_warped")?);
    let di = tape.leaf(case.input("depth_interp")?);
    let e = loss::geometric_error(dw, di);
    let g = tape.backward(objective(case, &[("geometric_loss", e)])?);
    Ok(vec![
        case.compare("outputs", "geometric_loss", &e.to_tensor(), TOL)?,
        case.compare("grads", "depth_warped", g.get(dw).unwrap(), GRAD_TOL)?,
        case.compare("grads", "depth_interp", g.get(di).unwrap(), GRAD_TOL)?,
    ])
}

fn cycle_mask(case: &CaseFile) -> tcdepth::Result<Vec<Check>> {
    let cw = case.input("cycle_weight")?;
    let ratio = case.option("ratio").as_f64().unwrap_or(0.3) as f32;
    let c = loss::cycle_mask(&cw, ratio);
    let n_eq = case.option("n_equal_to_threshold").as_u64().unwrap_or(0) as usize;
    let mut checks = vec![
        case.compare("outputs", "threshold", &Tensor::scalar(c.threshold), 0.0)?,
        compare_mask(case, "mask", &c.mask, 0)?,
    ];
    checks.push(Check {
        tensor: "options.n_equal_to_threshold".into(),
        rel_err: c.n_at_threshold.abs_diff(n_eq) as f64,
        tol: 0.0,
    });
    Ok(checks)
}

fn motion_mask(case: &CaseFile) -> tcdepth::Result<Vec<Check>> {
    let tape = Tape::new();
    let s = tape.leaf(case.input("student_depth")?);
    let t = case.input("teacher_depth")?;
    let m = loss::motion_mask(&s.to_tensor(), &t);
    let l = loss::motion_consistency_loss(s, &t, &m);
    let g = tape.backward(objective(case, &[("consistency_loss", l)])?);
    Ok(vec![
        compare_mask(case, "mask", &m, 0)?,
        case.compare("outputs", "consistency_loss", &l.to_tensor(), TOL)?,
        case.compare("grads", "student_depth", g.get(s).unwrap(), GRAD_TOL)?,
    ])
}

fn auto_mask(case: &CaseFile) -> tcdepth::Result<Vec<Check>> {
    let r = case.input("reprojection_loss")?;
    let i = case.input("identity_reprojection_loss")?;
    let m = loss::auto_mask(&r, &i);
    let n_ties = r
        .data()
        .iter()
        .zip(i.data())
        .filter(|(a, b)| a == b)
        .count();
    let expect = case.option("n_ties").as_u64().unwrap_or(0) as usize;
    Ok(vec![
        compare_mask(case, "mask", &m, 0)?,
        Check {
            tensor: "options.n_ties".into(),
            rel_err: n_ties.abs_diff(expect) as f64,
            tol: 0.0,
        },
    ])
}

fn reference_loss(case: &CaseFile) -> tcdepth::Result<Vec<Check>> {
    let tape = Tape::new();
    let r = tape.leaf(case.input("reference_disp")?);
    let m = tape.leaf(case.input("main_disp")?);
    let min_depth = case.option("min_depth").as_f64().unwrap_or(0.1);
    let max_depth = case.option("max_depth").as_f64().unwrap_or(100.0);
    let l = loss::reference_loss(r, m, min_depth, max_depth);
    let (h, w) = (m.shape()[2], m.shape()[3]);
    let up = r.resize_bilinear(h, w, false).to_tensor();
    let g = tape.backward(objective(case, &[("reference_loss", l)])?);
    Ok(vec![
        case.compare("outputs", "reference_loss", &l.to_tensor(), TOL)?,
        case.compare("outputs", "upsampled_reference_disp", &up, TOL)?,
        case.compare("grads", "reference_disp", g.get(r).unwrap(), GRAD_TOL)?,
        case.compare("grads", "main_disp", g.get(m).unwrap(), GRAD_TOL)?,
    ])
}

fn reprojection_loss(case: &CaseFile) -> tcdepth::Result<Vec<Check>> {
    let tape = Tape::new();
    let pred = tape.leaf(case.input("pred")?);
    let target = tape.leaf(case.input("target")?);
    let e = loss::photometric_error(pred, target);
    let g = tape.backward(objective(case, &[("reprojection_loss", e)])?);
    Ok(vec![
        case.compare("outputs", "reprojection_loss", &e.to_tensor(), TOL)?,
        case.compare("grads", "pred", g.get(pred).unwrap(), GRAD_TOL)?,
        case.compare("grads", "target", g.get(target).unwrap(), GRAD_TOL)?,
    ])
}

/// Mask elements allowed to differ in full_loss (MANIFEST §4 counts up to 4 flips per mask between
/// the float32 and float64 reference runs at full resolution; the stored masks are samples).
const FULL_LOSS_MASK_FLIPS: usize = 4;

fn full_loss(case: &CaseFile) -> tcdepth::Result<Vec<Check>> {
    const FRAMES: [&str; 3] = ["0", "m1", "p1"];
    let tape = Tape::new();
    let colors: Vec<Tensor> = FRAMES
        .iter()
        .map(|f| case.input(&format!("color_{f}_s0")))
        .collect::<tcdepth::Result<_>>()?;
    let pyramid: Vec<Tensor> = (0..4)
        .map(|s| case.input(&format!("color_0_s{s}")))
        .collect::<tcdepth::Result<_>>()?;
    let k = case.input("K")?;
    let inv_k = case.input("inv_K")?;
    let teacher = case.input("teacher_disp_s0")?;
    let disp: [[Var<'_>; 4]; 3] = std::array::from_fn(|f| {
        std::array::from_fn(|s| {
            tape.leaf(
                case.input(&format!("disp_{}_s{s}", FRAMES[f]))
                    .expect("disparity input"),
            )
        })
    });
    let ref_disp: [Var<'_>; 3] = std::array::from_fn(|f| {
        tape.leaf(
            case.input(&format!("ref_disp_{}", FRAMES[f]))
                .expect("ref_disp input"),
        )
    });
    let mut pose_leaves = Vec::new();
    let mut poses = Vec::new();
    for (i, f) in ["m1", "p1"].iter().enumerate() {
        let aa = tape.leaf(case.input(&format!("axisangle_{f}"))?);
        let t = tape.leaf(case.input(&format!("translation_{f}"))?);
        // predict_poses: cam_T_cam(0, f) inverts for f < 0, cam_T_cam(f, 0) for f > 0.
        let negative = i == 0;
        poses.push(SourcePose {
            target_to_source: transformation_from_parameters(
                aa,
                t,
                negative,
                PoseRotation::Reference,
            ),
            source_to_target: transformation_from_parameters(
                aa,
                t,
                !negative,
                PoseRotation::Reference,
            ),
        });
        pose_leaves.push((format!("axisangle_{f}"), aa));
        pose_leaves.push((format!("translation_{f}"), t));
    }
    let inputs = LossInputs {
        color: [&colors[0], &colors[1], &colors[2]],
        target_pyramid: [&pyramid[0], &pyramid[1], &pyramid[2], &pyramid[3]],
        k: &k,
        inv_k: &inv_k,
        disp,
        teacher_disp: Some(&teacher),
        ref_disp: Some(ref_disp),
        poses: [poses[0], poses[1]],
    };
    let epoch = case.option("epoch").as_u64().unwrap_or(0);
    let opt = LossOptions {
        motion_masking: epoch <= 19,
        ..LossOptions::default()
    };
    let out = loss::full_loss(&inputs, &opt, TieNoise::Off);
    out.check_finite()?;
    let g = tape.backward(out.total);

    let mut checks = Vec::new();
    let mut cmp = |name: &str, v: &Tensor| -> tcdepth::Result<()> {
        checks.push(case.compare("outputs", name, v, TOL)?);
        Ok(())
    };
    cmp("loss", &out.total.to_tensor())?;
    cmp(
        "reference",
        &out.reference.expect("reference term").to_tensor(),
    )?;
    for (f, p) in ["m1", "p1"].iter().zip(&poses) {
        cmp(&format!("T_0_{f}"), &p.target_to_source.to_tensor())?;
        cmp(&format!("T_{f}_0"), &p.source_to_target.to_tensor())?;
    }
    for (s, sc) in out.scales.iter().enumerate() {
        cmp(&format!("loss_s{s}"), &sc.total.to_tensor())?;
        cmp(&format!("photometric_s{s}"), &sc.photometric.to_tensor())?;
        cmp(
            &format!("geometric_s{s}"),
            &sc.geometric.expect("geometric term").to_tensor(),
        )?;
        cmp(&format!("smooth_s{s}"), &sc.smoothness.to_tensor())?;
        if let Some(c) = sc.consistency {
            cmp(&format!("consistency_s{s}"), &c.to_tensor())?;
        }
        cmp(&format!("depth_0_s{s}"), &sc.depth.to_tensor())?;
        for (so, f) in sc.sources.iter().zip(["m1", "p1"]) {
            cmp(&format!("color_pred_{f}_s{s}"), &so.color_pred.to_tensor())?;
            cmp(
                &format!("depth_warped_{f}_s{s}"),
                &so.depth_warped.to_tensor(),
            )?;
            cmp(
                &format!("depth_interp_{f}_s{s}"),
                &so.depth_interp.to_tensor(),
            )?;
            cmp(&format!("color_back_{f}_s{s}"), &so.color_back.to_tensor())?;
            cmp(&format!("cycle_weighting_{f}_s{s}"), &so.cycle_weighting)?;
            cmp(
                &format!("cycle_threshold_{f}_s{s}"),
                &Tensor::scalar(so.cycle_mask.threshold),
            )?;
        }
    }
    for (s, sc) in out.scales.iter().enumerate() {
        for (so, f) in sc.sources.iter().zip(["m1", "p1"]) {
            checks.push(compare_mask(
                case,
                &format!("cycle_mask_{f}_s{s}"),
                &so.cycle_mask.mask,
                FULL_LOSS_MASK_FLIPS,
            )?);
        }
        checks.push(compare_mask(
            case,
            &format!("auto_mask_s{s}"),
            &sc.auto_mask,
            FULL_LOSS_MASK_FLIPS,
        )?);
        if let Some(mm) = &sc.motion_mask {
            checks.push(compare_mask(
                case,
                &format!("motion_mask_s{s}"),
                mm,
                FULL_LOSS_MASK_FLIPS,
            )?);
        }
    }
    if std::env::var_os("TCDEPTH_PARITY_DEBUG").is_some() {
        full_loss_margins(&out, &colors[0]);
    }
    // Bilinear sampling has a kink where a sample coordinate crosses an integer; a target pixel
    // whose colour sample lies within float32 rounding of one may take the other cell in the
    // reference (MANIFEST §4 (c), the same situation as a flipped mask pixel). Such a pixel changes
    // the gradient of the target disparity in its upsampling footprint and, slightly, the pose
    // gradient; those elements are left out / compared with a looser tolerance, and said so.
    let kinks = sampling_kinks(&out, h_w(&colors[0]));
    for f in 0..3 {
        for s in 0..4 {
            let name = format!("disp_{}_s{s}", FRAMES[f]);
            let ours = g.get(disp[f][s]).unwrap();
            if std::env::var_os("TCDEPTH_PARITY_DEBUG").is_some() {
                worst_elements(case, &name, ours)?;
            }
            let skip = if f == 0 {
                footprint(
                    &kinks[s],
                    h_w(&colors[0]),
                    (ours.shape()[2], ours.shape()[3]),
                )
            } else {
                Vec::new()
            };
            checks.push(compare_excluding(case, &name, ours, GRAD_TOL, &skip)?);
        }
        let name = format!("ref_disp_{}", FRAMES[f]);
        checks.push(case.compare("grads", &name, g.get(ref_disp[f]).unwrap(), GRAD_TOL)?);
    }
    let n_kinks: usize = kinks.iter().map(Vec::len).sum();
    for (name, v) in &pose_leaves {
        let mut c = case.compare("grads", name, g.get(*v).unwrap(), GRAD_TOL)?;
        if n_kinks > 0 {
            c.tol = c.tol.max(POSE_TOL_WITH_KINKS);
        }
        checks.push(c);
    }
    Ok(checks)
}

/// Debug aid (`TCDEPTH_PARITY_DEBUG=1`): how many mask decisions of full_loss lie within float32
/// rounding of their threshold (candidates for flips against the reference).
fn full_loss_margins(out: &loss::LossOutput<'_>, target: &Tensor) {
    if let Ok(spec) = std::env::var("TCDEPTH_PARITY_PIXEL") {
        // "s,y,x": every decision quantity at one full-resolution pixel of scale s.
        let v: Vec<usize> = spec.split(',').filter_map(|t| t.parse().ok()).collect();
        let (s, y, x) = (v[0], v[1], v[2]);
        let sc = &out.scales[s];
        let w = target.shape()[3];
        let i = y * w + x;
        let at = |t: &Tensor, c: usize| t.data()[c * target.shape()[2] * w + i];
        println!(
            "  pixel s{s} ({y},{x}): E_rep {:.7e} E_id {:.7e} auto {} motion {:?} depth {:.6}",
            sc.reprojection.to_tensor().data()[i],
            sc.identity.data()[i],
            sc.auto_mask.data()[i],
            sc.motion_mask.as_ref().map(|m| m.data()[i]),
            sc.depth.to_tensor().data()[i]
        );
        for (so, f) in sc.sources.iter().zip(["m1", "p1"]) {
            let cp = so.color_pred.to_tensor();
            let g = so.grid.to_tensor();
            let (gx, gy) = (g.data()[2 * i], g.data()[2 * i + 1]);
            let h = target.shape()[2];
            println!(
                "    {f}: sample at x {:.7} y {:.7} (pixels)",
                (gx + 1.0) / 2.0 * (w - 1) as f32,
                (gy + 1.0) / 2.0 * (h - 1) as f32
            );
            println!(
                "    {f}: pred {:?} target {:?} warped {:.6} interp {:.6} cyc {:.6e} mask {}",
                (0..3).map(|c| at(&cp, c)).collect::<Vec<_>>(),
                (0..3).map(|c| at(target, c)).collect::<Vec<_>>(),
                so.depth_warped.to_tensor().data()[i],
                so.depth_interp.to_tensor().data()[i],
                so.cycle_weighting.data()[i],
                so.cycle_mask.mask.data()[i]
            );
        }
    }
    for (s, sc) in out.scales.iter().enumerate() {
        let t = sc.depth.tape().constant(target.clone());
        let r: Vec<Tensor> = sc
            .sources
            .iter()
            .map(|so| loss::photometric_error(so.color_pred, t).to_tensor())
            .collect();
        let mut m: Vec<(f32, usize)> = (0..r[0].numel())
            .filter(|&i| sc.auto_mask.data()[i] == 1.0)
            .map(|i| ((r[0].data()[i] - r[1].data()[i]).abs(), i))
            .collect();
        m.sort_by(|a, b| a.0.total_cmp(&b.0));
        for (d, i) in m.iter().take(3) {
            let w = r[0].shape()[3];
            println!(
                "    s{s}: masked pixel with the closest sources: |E_m1 − E_p1| {d:.3e} at (y {}, x {})",
                i / w,
                i % w
            );
        }
        let rep = sc.reprojection.to_tensor();
        let close = rep
            .data()
            .iter()
            .zip(sc.identity.data())
            .filter(|(r, i)| (*r - *i).abs() <= 4.0 * f32::EPSILON * r.abs().max(i.abs()))
            .count();
        let mut margins: Vec<(f32, usize)> = rep
            .data()
            .iter()
            .zip(sc.identity.data())
            .enumerate()
            .map(|(i, (r, id))| ((r - id).abs(), i))
            .collect();
        margins.sort_by(|a, b| a.0.total_cmp(&b.0));
        for (m, i) in margins.iter().take(3) {
            let w = rep.shape()[3];
            println!(
                "    smallest |E_rep − E_id| {m:.3e} at (y {}, x {}), E_rep {:.6e}, mask {}",
                i / w,
                i % w,
                rep.data()[*i],
                sc.auto_mask.data()[*i]
            );
        }
        let depth = sc.depth.to_tensor();
        println!(
            "  full_loss s{s}: auto-mask decisions within rounding: {close}; mean auto mask {:.4}; depth range {:.3}..{:.3}",
            sc.auto_mask.data().iter().sum::<f32>() / sc.auto_mask.numel() as f32,
            depth.data().iter().copied().fold(f32::INFINITY, f32::min),
            depth.abs_max()
        );
        for (so, f) in sc.sources.iter().zip(["m1", "p1"]) {
            let q = so.cycle_mask.threshold;
            let near = so
                .cycle_weighting
                .data()
                .iter()
                .filter(|&&e| ((1.0 - e) - q).abs() <= 4.0 * f32::EPSILON)
                .count();
            println!("    {f}: cycle decisions within rounding of q = {q}: {near}");
        }
    }
}

/// Debug aid: the five elements of a gradient that differ most from the reference.
fn worst_elements(case: &CaseFile, name: &str, ours: &Tensor) -> tcdepth::Result<()> {
    let e = &case.entry["grads"][name];
    let tname = e["tensor"].as_str().unwrap_or_default();
    let stride = if e["stored"] == "sample" {
        e["stride"].as_u64().unwrap_or(1) as usize
    } else {
        1
    };
    let r = case.raw(tname)?;
    let mut d: Vec<(f32, usize, f32, f32)> = r
        .data()
        .iter()
        .enumerate()
        .map(|(j, &v)| {
            let o = ours.data()[j * stride];
            ((o - v).abs(), j * stride, o, v)
        })
        .collect();
    d.sort_by(|a, b| b.0.total_cmp(&a.0));
    let shape = ours.shape();
    for (diff, i, o, v) in d.iter().take(5) {
        let (y, x) = (i / shape[3] % shape[2], i % shape[3]);
        println!(
            "    {name}: (y {y}, x {x}) ours {o:.6e} ref {v:.6e} diff {diff:.3e} (max |ref| {:.3e})",
            r.abs_max()
        );
    }
    Ok(())
}

/// Pose-gradient tolerance when sampling kinks were found (they enter the pose gradient's sum).
const POSE_TOL_WITH_KINKS: f64 = 1e-2;
/// A colour sample closer than this (pixels) to an integer coordinate counts as a kink: the grid is
/// normalised to [−1, 1] in float32, whose rounding alone is (W − 1)/2 · 2⁻²³ ≈ 4e-5 px at W = 640.
const KINK_PX: f32 = 1e-4;

fn h_w(t: &Tensor) -> (usize, usize) {
    (t.shape()[2], t.shape()[3])
}

/// Per scale: full-resolution pixels (flat b·H·W index) whose colour sample of either source is
/// within [`KINK_PX`] of an integer and that reach the photometric loss (they or a 3×3 SSIM
/// neighbour are in the auto-mask).
fn sampling_kinks(out: &loss::LossOutput<'_>, (h, w): (usize, usize)) -> Vec<Vec<usize>> {
    out.scales
        .iter()
        .enumerate()
        .map(|(s, sc)| {
            let am = sc.auto_mask.data();
            let mut found = Vec::new();
            for (so, f) in sc.sources.iter().zip(["m1", "p1"]) {
                let g = so.grid.to_tensor();
                for (i, xy) in g.data().chunks(2).enumerate() {
                    let px = (xy[0] + 1.0) / 2.0 * (w - 1) as f32;
                    let py = (xy[1] + 1.0) / 2.0 * (h - 1) as f32;
                    let near = |v: f32| (v - v.round()).abs() < KINK_PX;
                    if !(near(px) || near(py)) {
                        continue;
                    }
                    let (b, y, x) = (i / (h * w), i / w % h, i % w);
                    let masked = (y.saturating_sub(1)..(y + 2).min(h)).any(|yy| {
                        (x.saturating_sub(1)..(x + 2).min(w)).any(|xx| am[(b * h + yy) * w + xx] == 1.0)
                    });
                    if masked {
                        println!(
                            "  full_loss s{s}: {f} colour sample of pixel (y {y}, x {x}) at ({px:.6}, {py:.6}) px sits on a bilinear kink"
                        );
                        found.push(i);
                    }
                }
            }
            found
        })
        .collect()
}

/// Elements of a (B,1,h,w) disparity that a bilinear (align_corners = False) upsampling to H×W
/// mixes into the given full-resolution pixels.
fn footprint(pixels: &[usize], (hh, ww): (usize, usize), (h, w): (usize, usize)) -> Vec<usize> {
    let src = |d: usize, n_in: usize, n_out: usize| {
        let s = ((d as f64 + 0.5) * n_in as f64 / n_out as f64 - 0.5).max(0.0);
        let i0 = (s.floor() as usize).min(n_in - 1);
        [i0, (i0 + 1).min(n_in - 1)]
    };
    let mut out = Vec::new();
    for &i in pixels {
        let (b, y, x) = (i / (hh * ww), i / ww % hh, i % ww);
        for r in src(y, h, hh) {
            for c in src(x, w, ww) {
                out.push((b * h + r) * w + c);
            }
        }
    }
    out.sort_unstable();
    out.dedup();
    out
}

/// [`CaseFile::compare`] of a gradient leaving out the flat indices in `skip`.
fn compare_excluding(
    case: &CaseFile,
    name: &str,
    ours: &Tensor,
    tol: f64,
    skip: &[usize],
) -> tcdepth::Result<Check> {
    if skip.is_empty() {
        return case.compare("grads", name, ours, tol);
    }
    let e = &case.entry["grads"][name];
    let tname = e["tensor"].as_str().unwrap_or_default().to_string();
    let stride = if e["stored"] == "sample" {
        e["stride"].as_u64().unwrap_or(1) as usize
    } else {
        1
    };
    let r = case.raw(&tname)?;
    let (mut max_ref, mut max_err, mut left_out) = (0.0f64, 0.0f64, 0);
    for (j, &v) in r.data().iter().enumerate() {
        max_ref = max_ref.max((v as f64).abs());
        if skip.binary_search(&(j * stride)).is_ok() {
            left_out += 1;
            continue;
        }
        let d = (ours.data()[j * stride] as f64 - v as f64).abs();
        max_err = if d.is_nan() {
            f64::INFINITY
        } else {
            max_err.max(d)
        };
    }
    println!(
        "  {}: {tname}: {left_out} element(s) next to sampling kinks left out",
        case.name()
    );
    let dev = e["f64_rel_dev"].as_f64().unwrap_or(0.0);
    Ok(Check {
        tensor: tname,
        rel_err: max_err / max_ref.max(1e-30),
        tol: tol.max(4.0 * dev),
    })
}
