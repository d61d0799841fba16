//! Metrics tests: Eigen parity cases (`metrics_compute_errors`, `metrics_eigen`) against the reference
//! PyTorch/numpy code, and TCM sanity tests on a synthetic drive and on the real ViSP Castle frames.
//!
//! Parity files are read from `$TCDEPTH_PARITY_DIR` (default: `tests/data/parity/` in this repo).

use std::collections::HashMap;
use std::path::{Path, PathBuf};

use nalgebra::{Matrix3, Matrix4};
use tcdepth::Tensor;
use tcdepth::metrics::{
    Densify, EigenOptions, SnippetDepths, TcmFrame, TcmGroundTruth, TcmOptions, compute_errors,
    eigen_crop, evaluate_eigen, evaluate_image, evaluate_tcm, generate_tcm_gt, resize_bilinear,
    tcm_frame_ids,
};

// ------------------------------------------------------------------------------- parity reader

fn parity_dir() -> PathBuf {
    std::env::var_os("TCDEPTH_PARITY_DIR")
        .map(PathBuf::from)
        .unwrap_or_else(|| Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/data/parity"))
}

/// All float32 tensors of a case file, by name: `(shape, values)`.
fn load_case(case: &str) -> HashMap<String, (Vec<usize>, Vec<f32>)> {
    let path = parity_dir().join(format!("{case}.safetensors"));
    let bytes = std::fs::read(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    let st = safetensors::SafeTensors::deserialize(&bytes)
        .unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    st.tensors()
        .into_iter()
        .map(|(name, view)| {
            assert_eq!(
                view.dtype(),
                safetensors::Dtype::F32,
                "{case}: {name} is not f32"
            );
            let data = view
                .data()
                .chunks_exact(4)
                .map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]]))
                .collect();
            (name, (view.shape().to_vec(), data))
        })
        .collect()
}

fn tensor(case: &HashMap<String, (Vec<usize>, Vec<f32>)>, name: &str) -> Tensor {
    let (s, d) = case
        .get(name)
        .unwrap_or_else(|| panic!("parity tensor {name} missing"));
    Tensor::from_vec(s, d.clone())
}

/// Collects `(what, got, want, tol)` checks with a relative-to-magnitude tolerance; prints the
/// `parity <case>: ok` / `FAIL` line and panics on failure.
struct Checks {
    case: &'static str,
    worst: f64,
    failures: Vec<String>,
}

impl Checks {
    fn new(case: &'static str) -> Self {
        Checks {
            case,
            worst: 0.0,
            failures: vec![],
        }
    }

    /// Compares `got` with `want`: max|got − want| / max(max|want|, 1e-12) must be ≤ `tol`.
    fn close(&mut self, what: &str, got: &[f64], want: &[f32], tol: f64) {
        assert_eq!(got.len(), want.len(), "{}: {what}: length", self.case);
        let scale = want
            .iter()
            .fold(0.0f64, |m, &v| m.max((v as f64).abs()))
            .max(1e-12);
        let err = got
            .iter()
            .zip(want)
            .map(|(&g, &w)| (g - w as f64).abs())
            .fold(0.0f64, f64::max)
            / scale;
        self.worst = self.worst.max(err);
        println!(
            "  {}: {what}: max rel err {err:.3e} (tol {tol:.0e})",
            self.case
        );
        if !(err <= tol) {
            self.failures
                .push(format!("{what}: max rel err {err:.3e} > {tol:.0e}"));
        }
    }

    fn finish(self) {
        if self.failures.is_empty() {
            println!("parity {}: ok (max rel err {:.3e})", self.case, self.worst);
        } else {
            println!(
                "parity {}: FAIL (max rel err {:.3e})",
                self.case, self.worst
            );
            panic!("parity {}: {}", self.case, self.failures.join("; "));
        }
    }
}

// ------------------------------------------------------------------------------- Eigen parity

#[test]
fn parity_metrics_compute_errors() {
    let c = load_case("metrics_compute_errors");
    let gt = tensor(&c, "input.gt");
    let pred = tensor(&c, "input.pred");
    let e = compute_errors(gt.data(), pred.data()).unwrap();
    let mut ch = Checks::new("metrics_compute_errors");
    // numpy sums float32 pairwise; we sum in f64: the float32 rounding of the reference (~1e-6).
    for (name, got) in [
        ("abs_rel", e.abs_rel),
        ("sq_rel", e.sq_rel),
        ("rmse", e.rmse),
        ("rmse_log", e.rmse_log),
    ] {
        ch.close(
            name,
            &[got],
            &tensor(&c, &format!("output.{name}")).data().to_vec(),
            1e-5,
        );
    }
    // δ-fractions are counts / n: must agree to the f32 rounding of the stored f64 value.
    for (name, got) in [("a1", e.a1), ("a2", e.a2), ("a3", e.a3)] {
        ch.close(
            name,
            &[got],
            &tensor(&c, &format!("output.{name}")).data().to_vec(),
            1e-7,
        );
    }
    ch.finish();
}

#[test]
fn parity_metrics_eigen() {
    let c = load_case("metrics_eigen");
    let gt = tensor(&c, "input.gt_depth_0");
    let disp = tensor(&c, "input.pred_disp_0");
    let (h, w) = (gt.shape()[0], gt.shape()[1]);
    let mut ch = Checks::new("metrics_eigen");

    // cv2.resize INTER_LINEAR, sampled with stride 59.
    let resized = resize_bilinear(&disp, h, w).unwrap();
    let sample: Vec<f64> = resized
        .data()
        .iter()
        .step_by(59)
        .map(|&v| v as f64)
        .collect();
    ch.close(
        "pred_disp_resized_0",
        &sample,
        tensor(&c, "sample.pred_disp_resized_0").data(),
        1e-6,
    );

    let crop = eigen_crop(h, w);
    let crop_v = [crop.r0, crop.r1, crop.c0, crop.c1].map(|v| v as f64);
    ch.close("crop_0", &crop_v, tensor(&c, "output.crop_0").data(), 0.0);

    let opts = EigenOptions::default();
    let r = evaluate_image(&gt, &disp, &opts).unwrap();
    ch.close(
        "n_valid_0",
        &[r.n_valid as f64],
        tensor(&c, "output.n_valid_0").data(),
        0.0,
    );
    ch.close(
        "ratio_0",
        &[r.ratio.unwrap()],
        tensor(&c, "output.ratio_0").data(),
        1e-6,
    );
    let want = tensor(&c, "output.errors_0");
    let got = r.errors.to_array();
    // each error relative to its own magnitude (they span 0.16 … 3.05)
    for (i, name) in tcdepth::metrics::DepthErrors::NAMES.iter().enumerate() {
        ch.close(
            &format!("errors_0.{name}"),
            &[got[i]],
            &want.data()[i..=i],
            1e-5,
        );
    }
    let rep = evaluate_eigen(&[gt], &[disp], &opts).unwrap();
    let mean = rep.mean.to_array();
    let want = tensor(&c, "output.mean_errors");
    for (i, name) in tcdepth::metrics::DepthErrors::NAMES.iter().enumerate() {
        ch.close(
            &format!("mean_errors.{name}"),
            &[mean[i]],
            &want.data()[i..=i],
            1e-5,
        );
    }
    println!("{}", rep.table());
    ch.finish();
}

#[test]
fn eigen_post_process_and_no_median_scaling_options() {
    // A tiny synthetic image evaluated through the public pipeline with every switch flipped.
    let (h, w) = (30, 50);
    let gt = Tensor::from_vec(
        &[h, w],
        (0..h * w)
            .map(|i| {
                if i % 3 == 0 {
                    5.0 + (i % 17) as f32
                } else {
                    0.0
                }
            })
            .collect(),
    );
    let disp_true = Tensor::from_vec(
        &[h, w],
        gt.data()
            .iter()
            .enumerate()
            .map(|(i, &g)| 1.0 / if g > 0.0 { g } else { 5.0 + (i % 17) as f32 })
            .collect(),
    );
    let opts = EigenOptions {
        median_scaling: false,
        ..Default::default()
    };
    let r = evaluate_image(&gt, &disp_true, &opts).unwrap();
    assert!(r.errors.abs_rel < 1e-6 && r.ratio.is_none());
    // post-processing two identical predictions changes nothing
    let pp = tcdepth::metrics::post_process_disparity(&disp_true, &disp_true).unwrap();
    let r2 = evaluate_image(&gt, &pp, &opts).unwrap();
    assert_eq!(r.errors, r2.errors);
    // scale factor 2 without median scaling: every prediction is twice the truth (abs_rel = 1)
    let opts2 = EigenOptions {
        median_scaling: false,
        pred_depth_scale_factor: 2.0,
        ..Default::default()
    };
    let r3 = evaluate_image(&gt, &disp_true, &opts2).unwrap();
    assert!((r3.errors.abs_rel - 1.0).abs() < 1e-6, "{:?}", r3.errors);
    // …and median scaling undoes it
    let opts3 = EigenOptions {
        pred_depth_scale_factor: 2.0,
        ..Default::default()
    };
    let r4 = evaluate_image(&gt, &disp_true, &opts3).unwrap();
    assert!(r4.errors.abs_rel < 1e-6 && (r4.ratio.unwrap() - 0.5).abs() < 1e-6);
    // mismatched batch
    let e = evaluate_eigen(&[gt.clone(), gt], &[disp_true], &opts).unwrap_err();
    assert!(e.to_string().contains("2 ground-truth maps but 1"), "{e}");
}

// ------------------------------------------------------------------------------- TCM helpers

/// Deterministic noise in [−1, 1].
fn noise(key: u64, i: usize) -> f32 {
    let mut z = key
        .wrapping_mul(0x9e37_79b9_7f4a_7c15)
        .wrapping_add((i as u64 + 1).wrapping_mul(0xbf58_476d_1ce4_e5b9));
    z ^= z >> 31;
    z = z.wrapping_mul(0x94d0_49bb_1331_11eb);
    z ^= z >> 29;
    ((z >> 11) as f64 / (1u64 << 53) as f64 * 2.0 - 1.0) as f32
}

/// Predictions that equal what the GT holds (target sparse depth, dense source depths), each
/// frame multiplied by `(1 + amp·noise)` and the whole snippet by `scale`.
fn gt_as_prediction(gt: &TcmGroundTruth, amp: f32, scale: f32) -> SnippetDepths {
    let perturb = |t: &Tensor, key: u64| {
        Tensor::from_vec(
            t.shape(),
            t.data()
                .iter()
                .enumerate()
                .map(|(i, &v)| v * scale * (1.0 + amp * noise(key, i)))
                .collect(),
        )
    };
    let mut p = SnippetDepths::new();
    p.insert(0, perturb(&gt.target_depth, 100));
    for s in &gt.sources {
        p.insert(s.offset, perturb(&s.depth, 200 + s.offset as u64));
    }
    p
}

fn check_monotone(name: &str, gts: &[TcmGroundTruth], k: usize, opts: &TcmOptions) {
    let mut last = [-1.0f64; 3];
    for amp in [0.0, 0.01, 0.03, 0.1, 0.3] {
        let preds: Vec<SnippetDepths> = gts.iter().map(|g| gt_as_prediction(g, amp, 1.0)).collect();
        let r = evaluate_tcm(gts, &preds, k, opts).unwrap();
        println!(
            "  {name} k={k} amp={amp}: abs {:.6e} sq {:.6e} rmse {:.6e}",
            r.abs, r.sq, r.rmse
        );
        let now = [r.abs, r.sq, r.rmse];
        for j in 0..3 {
            assert!(
                now[j] > last[j] || (amp == 0.0 && now[j] >= 0.0),
                "{name}: not increasing at amp {amp}: {now:?} after {last:?}"
            );
        }
        last = now;
    }
}

// ------------------------------------------------------------------------------- synthetic drive

/// A synthetic drive: camera 1.5 m above a ground plane, driving forward 1 m per frame towards a
/// wall 30 m ahead (of frame 0), KITTI-like intrinsics at 96×320. Target depth is "LiDAR-sparse"
/// (every third row, every second column); sources are densified by the generator.
fn synthetic_snippet(k: usize) -> TcmGroundTruth {
    let (h, w) = (96usize, 320usize);
    let kmat = Matrix3::new(
        0.58 * w as f64,
        0.0,
        0.5 * w as f64,
        0.0,
        1.92 * h as f64,
        0.5 * h as f64,
        0.0,
        0.0,
        1.0,
    );
    let kinv = kmat.try_inverse().unwrap();
    let frame = |f: i32| {
        let cam_z = f as f64;
        let mut depth = vec![0.0f32; h * w];
        for v in 0..h {
            for u in 0..w {
                let ray = kinv * nalgebra::Vector3::new(u as f64, v as f64, 1.0);
                let wall = 30.0 - cam_z;
                let ground = if ray.y > 0.0 {
                    1.5 / ray.y
                } else {
                    f64::INFINITY
                };
                let z = wall.min(ground);
                if v % 3 == 0 && u % 2 == 0 {
                    depth[v * w + u] = z as f32;
                }
            }
        }
        let mut c2w = Matrix4::identity();
        c2w[(2, 3)] = cam_z;
        TcmFrame {
            depth: Tensor::from_vec(&[h, w], depth),
            cam_to_world: c2w,
        }
    };
    let ids = tcm_frame_ids(k).unwrap();
    let frames: Vec<(i32, TcmFrame)> = ids[1..].iter().map(|&f| (f, frame(f))).collect();
    let refs: Vec<(i32, &TcmFrame)> = frames.iter().map(|(f, fr)| (*f, fr)).collect();
    generate_tcm_gt(&frame(0), &refs, &kmat, Densify::Idw { max_radius: 3 }).unwrap()
}

#[test]
fn tcm_synthetic_drive_sanity() {
    let opts = TcmOptions::default();
    for k in [3, 5, 7] {
        let gt = synthetic_snippet(k);
        // all source depths were filled
        for s in &gt.sources {
            assert!(
                s.depth.data().iter().all(|&d| d > 0.0),
                "hole left in frame {}",
                s.offset
            );
        }
        let gts = [gt];
        // GT as prediction: exactly zero
        let r = evaluate_tcm(&gts, &[gt_as_prediction(&gts[0], 0.0, 1.0)], k, &opts).unwrap();
        println!(
            "  synthetic k={k}: GT as prediction → {:?} {:?} {:?}; pairs {}",
            r.abs,
            r.sq,
            r.rmse,
            r.pairs.len()
        );
        assert_eq!((r.abs, r.sq, r.rmse), (0.0, 0.0, 0.0));
        assert_eq!(r.pairs.len(), k - 1);
        assert!(r.pairs.iter().all(|p| p.n_obs > 1000), "{:?}", r.pairs);
        // scale invariance: one median ratio per snippet absorbs a global scale
        let a = evaluate_tcm(&gts, &[gt_as_prediction(&gts[0], 0.05, 1.0)], k, &opts).unwrap();
        let b = evaluate_tcm(&gts, &[gt_as_prediction(&gts[0], 0.05, 3.7)], k, &opts).unwrap();
        for (x, y) in [(a.abs, b.abs), (a.sq, b.sq), (a.rmse, b.rmse)] {
            assert!(
                (x - y).abs() <= 1e-5 * x.abs(),
                "scale invariance: {x} vs {y}"
            );
        }
        assert!((b.pairs[0].scale - a.pairs[0].scale / 3.7).abs() < 1e-5);
        check_monotone("synthetic", &gts, k, &opts);
        // report formatting round-trips
        let j = a.to_json().unwrap();
        let back = serde_json::from_str::<tcdepth::metrics::TcmReport>(&j).unwrap();
        assert_eq!((back.k, back.pairs.len()), (a.k, a.pairs.len()));
        assert!((back.rmse - a.rmse).abs() <= 1e-12 * a.rmse);
        assert!(a.table().contains("rmse"));
    }
}

// ------------------------------------------------------------------------------- ViSP Castle

fn castle_dir() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/data/visp-castle-simu")
}

/// `Depth/Depth_NNNN.bin`: i32 height, i32 width, H×W u16 little-endian, metres = raw / 32768.
fn castle_depth(i: usize) -> Tensor {
    let path = castle_dir().join(format!("Depth/Depth_{i:04}.bin"));
    let b = std::fs::read(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    let h = i32::from_le_bytes(b[0..4].try_into().unwrap()) as usize;
    let w = i32::from_le_bytes(b[4..8].try_into().unwrap()) as usize;
    assert_eq!(b.len(), 8 + 2 * h * w, "{}", path.display());
    let d = b[8..]
        .chunks_exact(2)
        .map(|c| u16::from_le_bytes([c[0], c[1]]) as f32 * 0.000030518)
        .collect();
    Tensor::from_vec(&[h, w], d)
}

/// `CameraPose/Camera_NNN.txt`: 4×4 cMo (object → colour camera).
fn castle_cmo(i: usize) -> Matrix4<f64> {
    let path = castle_dir().join(format!("CameraPose/Camera_{i:03}.txt"));
    let s = std::fs::read_to_string(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    let v: Vec<f64> = s.split_whitespace().map(|t| t.parse().unwrap()).collect();
    assert_eq!(v.len(), 16, "{}", path.display());
    Matrix4::from_row_slice(&v)
}

/// The castle snippet centred at frame 5: depth camera pose dMc·cMo with dMc = translation(−0.05,
/// 0, 0), camera-to-world = (dMc·cMo)⁻¹; K = 700/700/320/240 (Config/chateau.xml).
fn castle_snippet(k: usize) -> TcmGroundTruth {
    let mut dmc = Matrix4::identity();
    dmc[(0, 3)] = -0.05;
    let frame = |i: usize| TcmFrame {
        depth: castle_depth(i),
        cam_to_world: (dmc * castle_cmo(i)).try_inverse().unwrap(),
    };
    let kmat = Matrix3::new(700.0, 0.0, 320.0, 0.0, 700.0, 240.0, 0.0, 0.0, 1.0);
    let ids = tcm_frame_ids(k).unwrap();
    let frames: Vec<(i32, TcmFrame)> = ids[1..]
        .iter()
        .map(|&f| (f, frame((5 + f) as usize)))
        .collect();
    let refs: Vec<(i32, &TcmFrame)> = frames.iter().map(|(f, fr)| (*f, fr)).collect();
    // The rendered depth is dense on the castle and 0 elsewhere: use it as is.
    generate_tcm_gt(&frame(5), &refs, &kmat, Densify::None).unwrap()
}

#[test]
fn tcm_visp_castle() {
    // 640×480 is not KITTI-shaped: no Garg crop. Depths are ~0.5–0.75 m, the 0.3 m track
    // threshold still removes every track that leaves the castle (those sample 0 depth).
    let opts = TcmOptions {
        garg_crop: false,
        ..Default::default()
    };
    for k in [3, 5] {
        let gt = castle_snippet(k);
        // the GT tracks of static geometry must be ~0: checks poses, flow and TRACK conventions
        let kinv = gt.intrinsics.try_inverse().unwrap();
        let (h, w) = (480, 640);
        for s in &gt.sources {
            let trk = tcdepth::metrics::track(
                gt.target_depth.data(),
                s.depth.data(),
                s.flow.data(),
                &s.pose,
                &kinv,
                h,
                w,
            );
            let mut on: Vec<f64> = (0..h * w)
                .filter(|&i| gt.target_depth.data()[i] > 0.0 && trk[i] < 0.3)
                .map(|i| trk[i])
                .collect();
            on.sort_by(f64::total_cmp);
            let med = on[on.len() / 2];
            let p90 = on[on.len() * 9 / 10];
            println!(
                "  castle k={k} frame {:+}: {} tracked pixels, GT track median {:.2e} m, p90 {:.2e} m",
                s.offset,
                on.len(),
                med,
                p90
            );
            assert!(
                on.len() > 30_000,
                "too few castle pixels tracked: {}",
                on.len()
            );
            assert!(
                med < 2e-4,
                "GT track median {med} m: pose/flow convention broken?"
            );
        }
        let gts = [gt];
        let r = evaluate_tcm(&gts, &[gt_as_prediction(&gts[0], 0.0, 1.0)], k, &opts).unwrap();
        println!(
            "  castle k={k}: GT as prediction → abs {:e} sq {:e} rmse {:e}",
            r.abs, r.sq, r.rmse
        );
        // Zeros of the GT become 1e-3 after the prediction clamp, which only touches tracks that
        // sample across the castle's silhouette; trimming removes them.
        assert!(r.abs < 1e-6 && r.rmse < 1e-6, "{r:?}");
        check_monotone("castle", &gts, k, &opts);
        let a = evaluate_tcm(&gts, &[gt_as_prediction(&gts[0], 0.05, 1.0)], k, &opts).unwrap();
        let b = evaluate_tcm(&gts, &[gt_as_prediction(&gts[0], 0.05, 0.25)], k, &opts).unwrap();
        assert!(
            (a.abs - b.abs).abs() <= 1e-4 * a.abs,
            "{} vs {}",
            a.abs,
            b.abs
        );
        assert!(
            (a.rmse - b.rmse).abs() <= 1e-4 * a.rmse,
            "{} vs {}",
            a.rmse,
            b.rmse
        );
    }
}
