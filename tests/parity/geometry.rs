//! Parity runners for the geometry / vision kinds: `geometry`, `grid_sample`, `pose_transform`,
//! `ssim`, `disp_to_depth` (MANIFEST.md §3).

use tcdepth::geometry::{self, Padding, PoseRotation};
use tcdepth::parity::{CaseFile, Check};
use tcdepth::{Error, Result, Tape, Var};

use super::Runner;

/// Default tolerances of the parity README: outputs 1e-4, gradients 1e-3 (relative to the
/// tensor's largest magnitude; `compare` raises them to 4·f64_rel_dev where that is larger).
const OUT_TOL: f64 = 1e-4;
const GRAD_TOL: f64 = 1e-3;

pub fn runners() -> Vec<(&'static str, Runner)> {
    vec![
        ("geometry", geometry_case),
        ("grid_sample", grid_sample_case),
        ("pose_transform", pose_transform_case),
        ("ssim", ssim_case),
        ("disp_to_depth", disp_to_depth_case),
    ]
}

/// `L = Σ_t Σ_i wave("objective/<t>", i) · t_i` over the manifest's objective outputs.
fn objective<'t>(c: &CaseFile, tape: &'t Tape, outs: &[(String, Var<'t>)]) -> Result<Var<'t>> {
    let names = c.entry["objective"]["outputs"]
        .as_array()
        .ok_or_else(|| Error::Data(format!("case {}: no objective outputs", c.name())))?;
    let mut total: Option<Var<'t>> = None;
    for n in names {
        let n = n.as_str().unwrap_or_default();
        let (_, v) = outs.iter().find(|(m, _)| m == n).ok_or_else(|| {
            Error::Data(format!(
                "case {}: objective output {n} not computed",
                c.name()
            ))
        })?;
        let w = tape.constant(c.objective_weights(n)?.reshape(&v.shape()));
        let term = (*v * w).sum();
        total = Some(match total {
            Some(t) => t + term,
            None => term,
        });
    }
    total.ok_or_else(|| Error::Data(format!("case {}: empty objective", c.name())))
}

fn compare_outputs(
    c: &CaseFile,
    outs: &[(String, Var<'_>)],
    checks: &mut Vec<Check>,
) -> Result<()> {
    for name in c.output_names() {
        let (_, v) = outs
            .iter()
            .find(|(m, _)| *m == name)
            .ok_or_else(|| Error::Data(format!("case {}: output {name} not computed", c.name())))?;
        checks.push(c.compare("outputs", &name, &v.to_tensor(), OUT_TOL)?);
    }
    Ok(())
}

fn compare_grads(
    c: &CaseFile,
    grads: &tcdepth::Grads,
    leaves: &[(&str, Var<'_>)],
    checks: &mut Vec<Check>,
) -> Result<()> {
    for name in c.grad_names() {
        let (_, v) = leaves.iter().find(|(m, _)| *m == name).ok_or_else(|| {
            Error::Data(format!("case {}: no leaf for gradient {name}", c.name()))
        })?;
        let g = grads
            .get(*v)
            .cloned()
            .ok_or_else(|| Error::Data(format!("case {}: no gradient reached {name}", c.name())))?;
        checks.push(c.compare("grads", &name, &g, GRAD_TOL)?);
    }
    Ok(())
}

fn padding_of(s: &str) -> Result<Padding> {
    match s {
        "zeros" => Ok(Padding::Zeros),
        "border" => Ok(Padding::Border),
        other => Err(Error::Data(format!("unsupported padding_mode {other}"))),
    }
}

fn geometry_case(c: &CaseFile) -> Result<Vec<Check>> {
    let tape = Tape::new();
    let depth = tape.leaf(c.input("depth")?);
    let image = tape.leaf(c.input("image")?);
    let k = tape.constant(c.input("K")?);
    let inv_k = tape.constant(c.input("inv_K")?);
    let t = tape.leaf(c.input("T")?);
    let ds = depth.shape();
    let (h, w) = (ds[2], ds[3]);
    let cam = geometry::backproject(depth, inv_k);
    let grid = geometry::project(cam, k, t, h, w);
    let warped = geometry::depth_warp(depth, inv_k, t);
    let mut outs = vec![
        ("cam_points".to_string(), cam),
        ("grid".to_string(), grid),
        ("depth_warped".to_string(), warped),
    ];
    let specs = c
        .option("grid_sample")
        .as_array()
        .cloned()
        .unwrap_or_default();
    for s in specs {
        let name = s["name"].as_str().unwrap_or_default().to_string();
        let pad = padding_of(s["padding_mode"].as_str().unwrap_or_default())?;
        let ac = s["align_corners"].as_bool().unwrap_or(false);
        outs.push((name, image.grid_sample(grid, pad, ac)));
    }
    let mut checks = Vec::new();
    compare_outputs(c, &outs, &mut checks)?;
    let loss = objective(c, &tape, &outs)?;
    let grads = tape.backward(loss);
    compare_grads(
        c,
        &grads,
        &[("image", image), ("depth", depth), ("T", t)],
        &mut checks,
    )?;
    Ok(checks)
}

fn grid_sample_case(c: &CaseFile) -> Result<Vec<Check>> {
    let tape = Tape::new();
    let image = tape.leaf(c.input("image")?);
    let grid = tape.leaf(c.input("grid")?);
    let pad = padding_of(c.option("padding_mode").as_str().unwrap_or_default())?;
    let ac = c.option("align_corners").as_bool().unwrap_or(false);
    let outs = vec![("out".to_string(), image.grid_sample(grid, pad, ac))];
    let mut checks = Vec::new();
    compare_outputs(c, &outs, &mut checks)?;
    let loss = objective(c, &tape, &outs)?;
    let grads = tape.backward(loss);
    compare_grads(c, &grads, &[("image", image), ("grid", grid)], &mut checks)?;
    Ok(checks)
}

fn pose_transform_case(c: &CaseFile) -> Result<Vec<Check>> {
    let tape = Tape::new();
    let aa = tape.leaf(c.input("axisangle")?);
    let tr = tape.leaf(c.input("translation")?);
    let outs = vec![
        ("R".to_string(), geometry::rot_from_axisangle(aa)),
        (
            "T_fwd".to_string(),
            geometry::transformation_from_parameters(aa, tr, false, PoseRotation::Reference),
        ),
        (
            "T_inv".to_string(),
            geometry::transformation_from_parameters(aa, tr, true, PoseRotation::Reference),
        ),
    ];
    let mut checks = Vec::new();
    compare_outputs(c, &outs, &mut checks)?;
    let loss = objective(c, &tape, &outs)?;
    let grads = tape.backward(loss);
    compare_grads(
        c,
        &grads,
        &[("axisangle", aa), ("translation", tr)],
        &mut checks,
    )?;
    Ok(checks)
}

/// Checks the fused op and the composite against the same reference.
fn ssim_case(c: &CaseFile) -> Result<Vec<Check>> {
    let mut checks = Vec::new();
    for fused in [true, false] {
        let tape = Tape::new();
        let x = tape.leaf(c.input("x")?);
        let y = tape.leaf(c.input("y")?);
        let s = if fused {
            x.ssim(y)
        } else {
            tcdepth::autograd::ops::ssim::ssim_composite(x, y)
        };
        let outs = vec![("ssim".to_string(), s)];
        let mut mine = Vec::new();
        compare_outputs(c, &outs, &mut mine)?;
        let loss = objective(c, &tape, &outs)?;
        let grads = tape.backward(loss);
        compare_grads(c, &grads, &[("x", x), ("y", y)], &mut mine)?;
        let tag = if fused { "fused" } else { "composite" };
        for m in &mut mine {
            m.tensor = format!("{} ({tag})", m.tensor);
        }
        checks.extend(mine);
    }
    Ok(checks)
}

fn disp_to_depth_case(c: &CaseFile) -> Result<Vec<Check>> {
    let tape = Tape::new();
    let disp = tape.leaf(c.input("disp")?);
    let min = c.option("min_depth").as_f64().unwrap_or(0.1);
    let max = c.option("max_depth").as_f64().unwrap_or(100.0);
    let (scaled, depth) = geometry::disp_to_depth(disp, min, max);
    let outs = vec![
        ("scaled_disp".to_string(), scaled),
        ("depth".to_string(), depth),
    ];
    let mut checks = Vec::new();
    compare_outputs(c, &outs, &mut checks)?;
    let loss = objective(c, &tape, &outs)?;
    let grads = tape.backward(loss);
    compare_grads(c, &grads, &[("disp", disp)], &mut checks)?;
    Ok(checks)
}

/// The reference's K is a float32 numpy array scaled in float32 (spec §4.2, §6.4): the K that
/// `camera::Intrinsics` builds equals the stored one bit for bit (fx at 640×192 is 371.19998,
/// one ulp below f32(371.2), which scaling in f64 would give), and K⁻¹ agrees with its `pinv`.
#[test]
fn intrinsics_round_as_the_reference_k() {
    use tcdepth::camera::{Intrinsics, KITTI_NORMALISED};
    let manifest =
        tcdepth::parity::Manifest::open(&tcdepth::parity::default_dir()).expect("parity manifest");
    for (name, w, h) in [
        ("geometry_192x640", 640, 192),
        ("geometry_24x80", 80, 24),
        ("full_loss", 640, 192),
    ] {
        let entry = manifest
            .cases
            .iter()
            .find(|c| c["name"] == name)
            .unwrap_or_else(|| panic!("case {name}"));
        let case = manifest.case(entry).expect("case file");
        let k_ref = case.input("K").expect("K");
        let inv_ref = case.input("inv_K").expect("inv_K");
        let k = Intrinsics::from_normalised(&KITTI_NORMALISED, w, h);
        let ours = k.k_tensor(k_ref.shape()[0]);
        let bits = |t: &tcdepth::Tensor| t.data().iter().map(|v| v.to_bits()).collect::<Vec<_>>();
        assert_eq!(bits(&ours), bits(&k_ref), "{name}: K");
        let inv = k.inv_k_tensor(inv_ref.shape()[0]);
        // The reference's pinv leaves ~1e-10 off the diagonal; the rest is the same rounding.
        for (i, (a, b)) in inv.data().iter().zip(inv_ref.data()).enumerate() {
            assert!(
                (a - b).abs() <= 1e-9 + 2.0 * f32::EPSILON * b.abs(),
                "{name}: inv_K[{i}] {a} vs {b}"
            );
        }
    }
    let f64_rule = (0.58f64 * 640.0) as f32;
    let k_ref = manifest
        .case(
            manifest
                .cases
                .iter()
                .find(|c| c["name"] == "geometry_192x640")
                .expect("case"),
        )
        .and_then(|c| c.input("K"))
        .expect("K");
    assert_ne!(f64_rule.to_bits(), k_ref.data()[0].to_bits());
}
