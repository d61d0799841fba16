//! Parity runners for the Eigen metrics (spec §7.1): kinds `metrics_compute_errors` and
//! `metrics_eigen`. They call the library (`tcdepth::metrics`) and compare with the reference numpy /
//! OpenCV values through [`CaseFile::compare`]; every error is additionally checked relative to its
//! own magnitude (the seven errors span 0.16 … 3.05, a tensor-wide scale would hide a wrong abs_rel).

use tcdepth::Tensor;
use tcdepth::metrics::{
    DepthErrors, EigenOptions, compute_errors, eigen_crop, evaluate_eigen, evaluate_image,
    resize_bilinear,
};
use tcdepth::parity::{CaseFile, Check};

use super::Runner;

/// Kinds handled here.
pub fn runners() -> Vec<(&'static str, Runner)> {
    vec![
        ("metrics_compute_errors", run_compute_errors as Runner),
        ("metrics_eigen", run_eigen as Runner),
    ]
}

/// numpy sums float32 pairwise and we sum in f64: agreement to the reference's f32 rounding.
const ERR_TOL: f64 = 1e-5;

fn scalar(v: f64) -> Tensor {
    Tensor::from_vec(&[1], vec![v as f32])
}

/// `|ours − reference| / |reference|` for element `i` of output `name`.
fn elementwise(case: &CaseFile, name: &str, ours: &[f64], tol: f64) -> tcdepth::Result<Vec<Check>> {
    let t = case.entry["outputs"][name]["tensor"]
        .as_str()
        .unwrap_or_default()
        .to_string();
    let reference = case.raw(&t)?;
    Ok(ours
        .iter()
        .zip(reference.data())
        .enumerate()
        .map(|(i, (&o, &r))| Check {
            tensor: format!("{t}[{i}]"),
            rel_err: (o - r as f64).abs() / (r as f64).abs().max(1e-30),
            tol,
        })
        .collect())
}

fn errors_tensor(e: &DepthErrors) -> Tensor {
    Tensor::from_vec(&[7], e.to_array().iter().map(|&v| v as f32).collect())
}

fn run_compute_errors(case: &CaseFile) -> tcdepth::Result<Vec<Check>> {
    let gt = case.input("gt")?;
    let pred = case.input("pred")?;
    let e = compute_errors(gt.data(), pred.data())?;
    let mut checks = Vec::new();
    for (name, v) in DepthErrors::NAMES.iter().zip(e.to_array()) {
        // δ-fractions are counts / n: exact up to the f32 storage of the reference value.
        let tol = if name.starts_with('a') { 1e-7 } else { ERR_TOL };
        checks.push(case.compare("outputs", name, &scalar(v), tol)?);
    }
    Ok(checks)
}

fn run_eigen(case: &CaseFile) -> tcdepth::Result<Vec<Check>> {
    let n = case.option("n_images").as_u64().unwrap_or(1) as usize;
    let opts = EigenOptions {
        min_depth: case.option("min_depth").as_f64().unwrap_or(1e-3),
        max_depth: case.option("max_depth").as_f64().unwrap_or(80.0),
        garg_crop: case.option("eval_split").as_str() == Some("eigen"),
        median_scaling: case.option("median_scaling").as_bool().unwrap_or(true),
        pred_depth_scale_factor: case
            .option("pred_depth_scale_factor")
            .as_f64()
            .unwrap_or(1.0),
    };
    let mut checks = Vec::new();
    let (mut gts, mut disps) = (Vec::new(), Vec::new());
    for i in 0..n {
        let gt = case.input(&format!("gt_depth_{i}"))?;
        let disp = case.input(&format!("pred_disp_{i}"))?;
        let (h, w) = (gt.shape()[0], gt.shape()[1]);
        let resized = resize_bilinear(&disp, h, w)?;
        // OpenCV's float INTER_LINEAR rounds its interpolation weights to f32 (we keep them in
        // f64): a few tens of f32 ulps on values up to ~1, ≈4e-6 relative on this case.
        checks.push(case.compare("outputs", &format!("pred_disp_resized_{i}"), &resized, 1e-5)?);
        let c = eigen_crop(h, w);
        let crop = Tensor::from_vec(&[4], [c.r0, c.r1, c.c0, c.c1].map(|v| v as f32).to_vec());
        checks.push(case.compare("outputs", &format!("crop_{i}"), &crop, 0.0)?);
        let r = evaluate_image(&gt, &disp, &opts)?;
        checks.push(case.compare(
            "outputs",
            &format!("n_valid_{i}"),
            &scalar(r.n_valid as f64),
            0.0,
        )?);
        if let Some(ratio) = r.ratio {
            checks.push(case.compare("outputs", &format!("ratio_{i}"), &scalar(ratio), 1e-6)?);
        }
        checks.push(case.compare(
            "outputs",
            &format!("errors_{i}"),
            &errors_tensor(&r.errors),
            ERR_TOL,
        )?);
        checks.extend(elementwise(
            case,
            &format!("errors_{i}"),
            &r.errors.to_array(),
            ERR_TOL,
        )?);
        gts.push(gt);
        disps.push(disp);
    }
    let rep = evaluate_eigen(&gts, &disps, &opts)?;
    checks.push(case.compare("outputs", "mean_errors", &errors_tensor(&rep.mean), ERR_TOL)?);
    checks.extend(elementwise(
        case,
        "mean_errors",
        &rep.mean.to_array(),
        ERR_TOL,
    )?);
    Ok(checks)
}
