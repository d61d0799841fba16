//! Parity runners for the loss kinds (MANIFEST.md §3: ssim, reprojection_loss, smooth_loss,
//! geometric_loss, cycle_mask, motion_mask, auto_mask, reference_loss, full_loss).

use tcdepth::loss;
use tcdepth::parity::{CaseFile, Check};
use tcdepth::{Tape, Tensor, Var};

use crate::Runner;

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

/// Counts elements that differ from the stored 0/1 (or soft) mask; allowed: `max_flips`.
fn compare_mask(
    case: &CaseFile,
    name: &str,
    ours: &Tensor,
    max_flips: usize,
) -> tcdepth::Result<Check> {
    let tname = case.entry["outputs"][name]["tensor"]
        .as_str()
        .unwrap_or_default()
        .to_string();
    let reference = case.raw(&tname)?;
    assert_eq!(reference.numel(), ours.numel(), "{name}: element count");
    let flips = reference
        .data()
        .iter()
        .zip(ours.data())
        .filter(|(a, b)| a != b)
        .count();
    if flips > 0 {
        println!("  {}: {name}: {flips} mask element(s) differ", case.name());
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
    let n_ties = r.data().iter().zip(i.data()).filter(|(a, b)| a == b).count();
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
