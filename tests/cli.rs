//! Runs the built `tcdepth` binary on tiny inputs: `synth` → `export-gt` → `eval` → `tcm`,
//! `train` → `predict` / `eval --checkpoint` / `tcm --checkpoint`, and the bad-input cases
//! (missing file, corrupt npy or image, size mismatch, bad intrinsics) that must exit non-zero
//! naming the file or value. One synthetic drive (160×48, 14 frames) and two tiny checkpoints
//! (2 steps, width ×0.0625) are shared by all tests.

use crate::scratch;
use scratch::Scratch;

use std::path::{Path, PathBuf};
use std::sync::OnceLock;

use crate::common;
use common::{fails, ok, s};

use tcdepth::Tensor;
use tcdepth::data::depth_png::read_depth_png;
use tcdepth::data::gt::read_gt_depths;
use tcdepth::data::npy::{NpyArray, write_npy};

const FRAMES: usize = 14;

/// The shared drive: `<tmp>/synth` and its `gt_depths.npz`.
fn drive() -> &'static PathBuf {
    static DIR: OnceLock<PathBuf> = OnceLock::new();
    DIR.get_or_init(|| {
        let root = scratch::per_process("cli_test");
        let synth = root.join("synth");
        ok(&[
            "synth",
            "--out",
            s(&synth),
            "--width",
            "160",
            "--height",
            "48",
            "--frames",
            &FRAMES.to_string(),
            "--lidar-azimuths",
            "600",
            "--moving-cars",
            "0",
            "--seed",
            "3",
        ]);
        let out = ok(&[
            "export-gt",
            "--data-path",
            s(&synth),
            "--split",
            s(&synth.join("splits/synth/test_files.txt")),
            "--out",
            s(&root.join("gt_depths.npz")),
        ]);
        assert!(out.contains("wrote"), "{out}");
        root
    })
}

/// Deterministic noise in [−1, 1].
fn noise(i: usize) -> f32 {
    let mut z = (i as u64 + 1).wrapping_mul(0x9e37_79b9_7f4a_7c15);
    z ^= z >> 31;
    z = z.wrapping_mul(0xbf58_476d_1ce4_e5b9);
    z ^= z >> 29;
    ((z >> 11) as f64 / (1u64 << 53) as f64 * 2.0 - 1.0) as f32
}

/// Disparities from the GT maps (1/gt where measured, 1/20 elsewhere), depth perturbed by
/// `(1 + amp·noise)`, stacked `[N, H, W]`.
fn disp_from_gt(gts: &[Tensor], amp: f32) -> NpyArray {
    let (h, w) = (gts[0].shape()[0], gts[0].shape()[1]);
    let mut v = Vec::new();
    for g in gts {
        v.extend(g.data().iter().enumerate().map(|(i, &d)| {
            let d = if d > 0.0 { d } else { 20.0 };
            1.0 / (d * (1.0 + amp * noise(i)))
        }));
    }
    NpyArray::f32(&[gts.len(), h, w], v)
}

fn json_f64(path: &Path, pointer: &str) -> f64 {
    let v: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(path).unwrap()).unwrap();
    v.pointer(pointer)
        .and_then(|x| x.as_f64())
        .unwrap_or_else(|| panic!("{pointer} in {}", path.display()))
}

#[test]
fn eval_gt_as_prediction_and_perturbed() {
    let root = drive();
    let gt = root.join("gt_depths.npz");
    let gts = read_gt_depths(&gt).unwrap();
    assert!(!gts.is_empty());
    let mut last = -1.0;
    for (i, amp) in [0.0f32, 0.1, 0.3].into_iter().enumerate() {
        let pred = root.join(format!("pred_{i}.npy"));
        write_npy(&pred, &disp_from_gt(&gts, amp)).unwrap();
        let json = root.join(format!("eval_{i}.json"));
        let out = ok(&[
            "eval",
            "--ext-disp",
            s(&pred),
            "--gt",
            s(&gt),
            "--json",
            s(&json),
        ]);
        assert!(
            out.contains("abs_rel") && out.contains("Scaling ratios"),
            "{out}"
        );
        let abs_rel = json_f64(&json, "/mean/abs_rel");
        if amp == 0.0 {
            assert!(abs_rel < 1e-5, "GT as prediction: abs_rel {abs_rel}");
        } else {
            assert!(
                abs_rel > last && abs_rel > 0.01,
                "amp {amp}: abs_rel {abs_rel} after {last}"
            );
        }
        last = abs_rel;
    }
    // switches: no median scaling, no crop, other caps; post-processing with identical halves
    let pred = root.join("pred_0.npy");
    let json = root.join("eval_sw.json");
    ok(&[
        "eval",
        "--ext-disp",
        s(&pred),
        "--gt",
        s(&gt),
        "--no-median-scaling",
        "--no-garg-crop",
        "--max-depth",
        "60",
        "--json",
        s(&json),
    ]);
    assert!(json_f64(&json, "/mean/abs_rel") < 1e-5);
    let stacked = disp_from_gt(&gts, 0.0);
    let (n, h, w) = (gts.len(), stacked.shape[1], stacked.shape[2]);
    let mut v = stacked.to_f32().unwrap();
    // mirrored predictions of mirrored images = the same maps flipped
    let flipped: Vec<f32> = v
        .chunks(w)
        .flat_map(|r| r.iter().rev().copied().collect::<Vec<_>>())
        .collect();
    v.extend(flipped);
    let pp = root.join("pred_pp.npy");
    write_npy(&pp, &NpyArray::f32(&[2 * n, h, w], v)).unwrap();
    ok(&[
        "eval",
        "--ext-disp",
        s(&pp),
        "--gt",
        s(&gt),
        "--post-process",
        "--json",
        s(&json),
    ]);
    assert!(json_f64(&json, "/mean/abs_rel") < 1e-5);
}

#[test]
fn eval_bad_inputs_name_the_file() {
    let root = drive();
    let gt = root.join("gt_depths.npz");
    let missing = root.join("nope.npy");
    let e = fails(&["eval", "--ext-disp", s(&missing), "--gt", s(&gt)]);
    assert!(e.contains("nope.npy"), "{e}");
    let corrupt = root.join("corrupt.npy");
    std::fs::write(&corrupt, b"\x93NUMPY garbage").unwrap();
    let e = fails(&["eval", "--ext-disp", s(&corrupt), "--gt", s(&gt)]);
    assert!(e.contains("corrupt.npy"), "{e}");
    let gts = read_gt_depths(&gt).unwrap();
    let mut more = gts.clone();
    more.push(gts[0].clone());
    let wrong = root.join("wrong_count.npy");
    write_npy(&wrong, &disp_from_gt(&more, 0.0)).unwrap();
    let e = fails(&["eval", "--ext-disp", s(&wrong), "--gt", s(&gt)]);
    assert!(
        e.contains("wrong_count.npy") && e.contains(&format!("{} predictions", more.len())),
        "{e}"
    );
    let flat = root.join("flat.npy");
    write_npy(&flat, &NpyArray::f32(&[5], vec![1.0; 5])).unwrap();
    let e = fails(&["eval", "--ext-disp", s(&flat), "--gt", s(&gt)]);
    assert!(e.contains("flat.npy") && e.contains("[5]"), "{e}");
    let zero = root.join("zero.npy");
    let (h, w) = (gts[0].shape()[0], gts[0].shape()[1]);
    write_npy(
        &zero,
        &NpyArray::f32(&[gts.len(), h, w], vec![0.0; gts.len() * h * w]),
    )
    .unwrap();
    let e = fails(&["eval", "--ext-disp", s(&zero), "--gt", s(&gt)]);
    assert!(e.contains("zero.npy") && e.contains("is 0"), "{e}");
    let e = fails(&[
        "eval",
        "--ext-disp",
        s(&zero),
        "--gt",
        s(&root.join("no_gt.npz")),
    ]);
    assert!(e.contains("no_gt.npz"), "{e}");
    let e = fails(&[
        "eval",
        "--ext-disp",
        s(&zero),
        "--gt",
        s(&gt),
        "--max-depth",
        "-1",
    ]);
    assert!(e.contains("--max-depth -1"), "{e}");
    let e = fails(&["eval", "--checkpoint", s(root), "--gt", s(&gt)]);
    assert!(e.contains("--data-path") && e.contains("--split"), "{e}");
    let synth = root.join("synth");
    let e = fails(&[
        "eval",
        "--checkpoint",
        s(root),
        "--data-path",
        s(&synth),
        "--split",
        s(&synth.join("splits/synth/test_files.txt")),
        "--gt",
        s(&gt),
    ]);
    assert!(
        e.contains(s(root)) && e.contains("checkpoint.safetensors"),
        "{e}"
    );
}

/// Per-frame depth predictions from the rendered depth PNGs, perturbed by `(1 + amp·noise)`.
fn write_frame_preds(dir: &Path, amp: f32) {
    let synth = drive().join("synth");
    std::fs::create_dir_all(dir).unwrap();
    for f in 0..FRAMES {
        let d = read_depth_png(
            &synth.join(format!(
                "2011_09_26/2011_09_26_drive_0001_sync/proj_depth/groundtruth/image_02/{f:010}.png"
            )),
            256.0,
        )
        .unwrap();
        let (h, w) = (d.shape()[0], d.shape()[1]);
        let v = d
            .data()
            .iter()
            .enumerate()
            .map(|(i, &x)| x * (1.0 + amp * noise(i + 7919 * f)))
            .collect();
        write_npy(&dir.join(format!("{f:06}.npy")), &NpyArray::f32(&[h, w], v)).unwrap();
    }
}

#[test]
fn tcm_gt_as_prediction_and_perturbed() {
    let root = drive();
    let synth = root.join("synth");
    let mut last = [-1.0f64; 3];
    for (i, amp) in [0.0f32, 0.05, 0.2].into_iter().enumerate() {
        let dir = root.join(format!("tcm_pred_{i}"));
        write_frame_preds(&dir, amp);
        let json = root.join(format!("tcm_{i}.json"));
        let out = ok(&[
            "tcm",
            "--dataset",
            "synth",
            "--data-path",
            s(&synth),
            "--pred",
            s(&dir),
            "--target-depth",
            "dense",
            "--json",
            s(&json),
        ]);
        assert!(out.contains("3-frame") && out.contains("7-frame"), "{out}");
        let now = [0, 1, 2].map(|j| json_f64(&json, &format!("/reports/{j}/abs")));
        if amp == 0.0 {
            assert!(now.iter().all(|&v| v < 1e-4), "GT as prediction: {now:?}");
        } else {
            for j in 0..3 {
                assert!(now[j] > last[j], "amp {amp}: {now:?} after {last:?}");
            }
        }
        last = now;
    }
    // LiDAR target (the reference's GT) runs too, k = 3 only, two snippets. A few scan points
    // project next to a silhouette onto sky pixels, where the rendered depth is 0 (no prediction,
    // which tcm refuses at observed pixels): the prediction there is the far plane.
    let filled = root.join("tcm_pred_filled");
    std::fs::create_dir_all(&filled).unwrap();
    for f in 0..FRAMES {
        let name = format!("{f:06}.npy");
        let a = tcdepth::data::npy::read_npy(&root.join("tcm_pred_0").join(&name)).unwrap();
        let v = a
            .to_f32()
            .unwrap()
            .into_iter()
            .map(|d| if d == 0.0 { 80.0 } else { d })
            .collect();
        write_npy(&filled.join(&name), &NpyArray::f32(&a.shape, v)).unwrap();
    }
    let json = root.join("tcm_lidar.json");
    ok(&[
        "tcm",
        "--dataset",
        "synth",
        "--data-path",
        s(&synth),
        "--pred",
        s(&filled),
        "--k",
        "3",
        "--frames",
        "4,9",
        "--json",
        s(&json),
    ]);
    let a = json_f64(&json, "/reports/0/abs");
    assert!(a.is_finite() && a < 0.5, "{a}");
}

#[test]
fn tcm_bad_inputs_name_the_file() {
    let root = drive();
    let synth = root.join("synth");
    let dir = root.join("tcm_bad");
    write_frame_preds(&dir, 0.0);
    std::fs::remove_file(dir.join("000005.npy")).unwrap();
    let e = fails(&[
        "tcm",
        "--dataset",
        "synth",
        "--data-path",
        s(&synth),
        "--pred",
        s(&dir),
        "--k",
        "3",
    ]);
    assert!(
        e.contains("000005_depth.npy") && e.contains("frame 5") && e.contains("000005.png"),
        "{e}"
    );
    std::fs::write(dir.join("000005.npy"), b"not numpy").unwrap();
    let e = fails(&[
        "tcm",
        "--dataset",
        "synth",
        "--data-path",
        s(&synth),
        "--pred",
        s(&dir),
        "--k",
        "3",
    ]);
    assert!(e.contains("000005.npy"), "{e}");
    let stack = root.join("tcm_stack.npy");
    write_npy(
        &stack,
        &NpyArray::f32(&[3, 48, 160], vec![1.0; 3 * 48 * 160]),
    )
    .unwrap();
    let e = fails(&[
        "tcm",
        "--dataset",
        "synth",
        "--data-path",
        s(&synth),
        "--pred",
        s(&stack),
    ]);
    assert!(
        e.contains("tcm_stack.npy") && e.contains(&format!("{FRAMES} frames")),
        "{e}"
    );
    let e = fails(&[
        "tcm",
        "--dataset",
        "synth",
        "--data-path",
        s(&synth),
        "--pred",
        s(&stack),
        "--k",
        "4",
    ]);
    assert!(e.contains("k = 4"), "{e}");
    let e = fails(&[
        "tcm",
        "--dataset",
        "folder",
        "--data-path",
        s(&root.join("missing_dir")),
        "--pred",
        s(&stack),
    ]);
    assert!(e.contains("missing_dir"), "{e}");
}

#[test]
fn help_has_examples() {
    for cmd in ["eval", "tcm", "predict"] {
        let out = ok(&[cmd, "--help"]);
        assert!(
            out.contains("Examples:") && out.contains(&format!("tcdepth {cmd}")),
            "{out}"
        );
    }
}

#[test]
fn tcm_folder_and_kitti_odometry_layouts() {
    use tcdepth::data::poses::{read_kitti_poses, write_kitti_poses};
    use tcdepth::data::synth::{CAM2_OFFSET_X, camera_c_pose, synth_intrinsics};
    let root = drive();
    let synth = root.join("synth");
    let raw = synth.join("2011_09_26/2011_09_26_drive_0001_sync");
    // a folder data set made from the drive: images, intrinsics, camera-2 poses, dense depth
    let folder = root.join("folder_ds");
    std::fs::create_dir_all(folder.join("images")).unwrap();
    std::fs::create_dir_all(folder.join("depth")).unwrap();
    for f in 0..FRAMES {
        std::fs::copy(
            raw.join(format!("image_02/data/{f:010}.png")),
            folder.join(format!("images/{f:06}.png")),
        )
        .unwrap();
        std::fs::copy(
            raw.join(format!("proj_depth/groundtruth/image_02/{f:010}.png")),
            folder.join(format!("depth/{f:06}.png")),
        )
        .unwrap();
    }
    let k = synth_intrinsics(160, 48);
    std::fs::write(
        folder.join("intrinsics.txt"),
        format!("{} {} {} {}\n", k.fx, k.fy, k.cx, k.cy),
    )
    .unwrap();
    let cam0 = read_kitti_poses(&synth.join("odometry/poses/00.txt")).unwrap();
    let cam2: Vec<_> = cam0
        .iter()
        .map(|p| camera_c_pose(p, CAM2_OFFSET_X))
        .collect();
    write_kitti_poses(&folder.join("poses.txt"), &cam2).unwrap();
    let preds = root.join("tcm_pred_folder");
    write_frame_preds(&preds, 0.0);
    let json = root.join("tcm_folder.json");
    ok(&[
        "tcm",
        "--dataset",
        "folder",
        "--data-path",
        s(&folder),
        "--pred",
        s(&preds),
        "--json",
        s(&json),
    ]);
    for j in 0..3 {
        let a = json_f64(&json, &format!("/reports/{j}/abs"));
        assert!(a < 1e-4, "folder, GT as prediction, report {j}: {a}");
    }
    // KITTI odometry layout: synth's odometry view has the LiDAR scans (hard links of the raw
    // drive's, so they are not copied over here: a copy onto a link of itself empties both).
    let velo = synth.join("odometry/sequences/00/velodyne");
    for f in 0..FRAMES {
        assert!(velo.join(format!("{f:06}.bin")).is_file(), "scan {f}");
    }
    let json = root.join("tcm_odom.json");
    ok(&[
        "tcm",
        "--dataset",
        "kitti-odom",
        "--data-path",
        s(&synth.join("odometry")),
        "--pred",
        s(&preds),
        "--k",
        "3,5",
        "--stride",
        "3",
        "--json",
        s(&json),
    ]);
    let a = json_f64(&json, "/reports/1/abs");
    assert!(a.is_finite() && a < 1.0, "{a}");
    assert_eq!(json_f64(&json, "/densify_radius"), 8.0);
}

/// A tiny trained run folder on the shared drive: `tcdepth` (2 steps at 32×160) or `monodepth2`
/// (64×160, its decoder's minimum), width ×0.0625.
fn trained(model: &str) -> PathBuf {
    static TC: OnceLock<PathBuf> = OnceLock::new();
    static MD2: OnceLock<PathBuf> = OnceLock::new();
    let cell = if model == "tcdepth" { &TC } else { &MD2 };
    cell.get_or_init(|| {
        let root = drive();
        let out = root.join(format!("run_{model}"));
        ok(&[
            "train",
            "--model",
            model,
            "--data",
            s(&root.join("synth")),
            "--out",
            s(&out),
            "--height",
            if model == "tcdepth" { "32" } else { "64" },
            "--width",
            "160",
            "--width-multiplier",
            "0.0625",
            "--batch-size",
            "1",
            "--max-steps",
            "2",
            "--epochs",
            "1",
            "--no-validate",
        ]);
        assert!(out.join("checkpoint.safetensors").is_file());
        assert!(out.join("options.json").is_file());
        out
    })
    .clone()
}

fn frame_png(f: usize) -> PathBuf {
    drive().join(format!(
        "synth/2011_09_26/2011_09_26_drive_0001_sync/image_02/data/{f:010}.png"
    ))
}

/// Number of depth values in `(0, max]` of a `.npy` map, and its shape.
fn npy_valid(path: &Path, max: f32) -> (usize, Vec<usize>) {
    let a = tcdepth::data::npy::read_npy(path).unwrap();
    let v = a.to_f32().unwrap();
    (
        v.iter().filter(|&&d| d > 0.0 && d <= max).count(),
        a.shape.clone(),
    )
}

fn ply_len(path: &Path) -> usize {
    tcdepth::export::read_ply(path)
        .unwrap_or_else(|e| panic!("{}: {e}", path.display()))
        .len()
}

#[test]
fn predict_image_triplet_and_folder() {
    let root = drive();
    let tc = trained("tcdepth");
    // a single image, 16-bit PNG
    let out = root.join("pred_single");
    let stdout = ok(&[
        "predict",
        "--checkpoint",
        s(&tc),
        "--image",
        s(&frame_png(3)),
        "--out",
        s(&out),
        "--png16",
        "--max-depth",
        "50",
    ]);
    assert!(stdout.contains("1 frame"), "{stdout}");
    let stem = "0000000003";
    assert_eq!(
        image::image_dimensions(out.join(format!("{stem}_disp.png"))).unwrap(),
        (160, 48)
    );
    let png16 = image::open(out.join(format!("{stem}_depth16.png"))).unwrap();
    assert_eq!(png16.color(), image::ColorType::L16);
    assert_eq!((png16.width(), png16.height()), (160, 48));
    let (valid, shape) = npy_valid(&out.join(format!("{stem}_depth.npy")), 50.0);
    assert_eq!(shape, vec![48, 160]);
    assert!(valid > 0);
    assert_eq!(ply_len(&out.join(format!("{stem}.ply"))), valid);
    assert!(out.join("predict.json").is_file());

    // an explicit triplet, with pixel intrinsics, without clouds; and the Monodepth2 baseline
    for (model, run) in [
        ("tcdepth", tc.clone()),
        ("monodepth2", trained("monodepth2")),
    ] {
        let out = root.join(format!("pred_triplet_{model}"));
        ok(&[
            "predict",
            "--checkpoint",
            s(&run),
            "--triplet",
            s(&frame_png(4)),
            s(&frame_png(5)),
            s(&frame_png(6)),
            "--out",
            s(&out),
            "--no-ply",
            "--intrinsics",
            "100,100,80,24",
        ]);
        assert!(out.join("0000000005_disp.png").is_file(), "{model}");
        assert_eq!(
            npy_valid(&out.join("0000000005_depth.npy"), 1e9).1,
            vec![48, 160]
        );
        assert!(!out.join("0000000005.ply").exists());
        assert!(!out.join("0000000004_disp.png").exists());
    }

    // a folder of 5 frames, fused over 3 with the pose network, then with given poses
    let vid = root.join("predict_video");
    std::fs::create_dir_all(&vid).unwrap();
    for f in 0..5 {
        std::fs::copy(frame_png(f), vid.join(format!("frame_{f:03}.png"))).unwrap();
    }
    let out = root.join("pred_folder");
    let stdout = ok(&[
        "predict",
        "--checkpoint",
        s(&tc),
        "--folder",
        s(&vid),
        "--out",
        s(&out),
        "--fuse",
        "3",
    ]);
    assert!(stdout.contains("5 frame"), "{stdout}");
    let per_frame: Vec<usize> = (0..5)
        .map(|f| ply_len(&out.join(format!("frame_{f:03}.ply"))))
        .collect();
    for (f, &n) in per_frame.iter().enumerate() {
        let (valid, _) = npy_valid(&out.join(format!("frame_{f:03}_depth.npy")), 80.0);
        assert_eq!(n, valid, "frame {f}");
    }
    assert_eq!(
        ply_len(&out.join("fused_frame_000_frame_002.ply")),
        per_frame[..3].iter().sum::<usize>()
    );
    assert_eq!(
        ply_len(&out.join("fused_frame_003_frame_004.ply")),
        per_frame[3..].iter().sum::<usize>()
    );
    let poses = tcdepth::data::poses::read_kitti_poses(&out.join("poses_pred.txt")).unwrap();
    assert_eq!(poses.len(), 5);
    assert_eq!(poses[0], nalgebra::Matrix4::identity());
    // given poses: frame f moved 1 m forward per frame
    let given: Vec<_> = (0..5)
        .map(|f| {
            let mut m = nalgebra::Matrix4::identity();
            m[(2, 3)] = f as f64;
            m
        })
        .collect();
    let pf = root.join("predict_video_poses.txt");
    tcdepth::data::poses::write_kitti_poses(&pf, &given).unwrap();
    let out2 = root.join("pred_folder_poses");
    ok(&[
        "predict",
        "--checkpoint",
        s(&tc),
        "--folder",
        s(&vid),
        "--out",
        s(&out2),
        "--no-ply",
        "--fuse",
        "5",
        "--poses",
        s(&pf),
    ]);
    let fused = tcdepth::export::read_ply(&out2.join("fused_frame_000_frame_004.ply")).unwrap();
    assert_eq!(fused.len(), per_frame.iter().sum::<usize>());
    assert!(!out2.join("frame_000.ply").exists() && !out2.join("poses_pred.txt").exists());
    // the last frame's points sit 4 m further along z than in its own cloud
    let own = tcdepth::export::read_ply(&out.join("frame_004.ply")).unwrap();
    let last = &fused.points[fused.len() - own.len()..];
    assert!((last[0][2] - own.points[0][2] - 4.0).abs() < 1e-3);
}

#[test]
fn predict_bad_inputs_name_the_file() {
    let root = drive();
    let tc = trained("tcdepth");
    let out = root.join("pred_bad");
    let img = frame_png(2);
    let missing = root.join("no_such_run");
    let e = fails(&[
        "predict",
        "--checkpoint",
        s(&missing),
        "--image",
        s(&img),
        "--out",
        s(&out),
    ]);
    assert!(e.contains("no_such_run"), "{e}");
    let corrupt = root.join("corrupt.png");
    std::fs::write(&corrupt, b"\x89PNG not really").unwrap();
    let e = fails(&[
        "predict",
        "--checkpoint",
        s(&tc),
        "--image",
        s(&corrupt),
        "--out",
        s(&out),
    ]);
    assert!(e.contains("corrupt.png"), "{e}");
    for bad in ["100,100,80", "100,1oo,80,24", "-5,100,80,24"] {
        let e = fails(&[
            "predict",
            "--checkpoint",
            s(&tc),
            "--image",
            s(&img),
            "--out",
            s(&out),
            "--intrinsics",
            bad,
        ]);
        assert!(e.contains(&format!("--intrinsics \"{bad}\"")), "{e}");
    }
    let e = fails(&[
        "predict",
        "--checkpoint",
        s(&tc),
        "--image",
        s(&img),
        "--out",
        s(&out),
        "--fuse",
        "3",
    ]);
    assert!(e.contains("--fuse") && e.contains("--folder"), "{e}");
    let vid = root.join("predict_video_bad");
    std::fs::create_dir_all(&vid).unwrap();
    for f in 0..3 {
        std::fs::copy(frame_png(f), vid.join(format!("{f:02}.png"))).unwrap();
    }
    let pf = root.join("two_poses.txt");
    std::fs::write(&pf, "1 0 0 0 0 1 0 0 0 0 1 0\n1 0 0 0 0 1 0 0 0 0 1 1\n").unwrap();
    let e = fails(&[
        "predict",
        "--checkpoint",
        s(&tc),
        "--folder",
        s(&vid),
        "--out",
        s(&out),
        "--fuse",
        "2",
        "--poses",
        s(&pf),
    ]);
    assert!(
        e.contains("two_poses.txt") && e.contains("2 poses for 3 frames"),
        "{e}"
    );
    // a folder whose options.json disagrees with the checkpoint
    let mixed = root.join("run_mixed");
    std::fs::create_dir_all(&mixed).unwrap();
    std::fs::copy(
        tc.join("checkpoint.safetensors"),
        mixed.join("checkpoint.safetensors"),
    )
    .unwrap();
    let opts = std::fs::read_to_string(tc.join("options.json")).unwrap();
    std::fs::write(
        mixed.join("options.json"),
        opts.replace("\"width\": 160", "\"width\": 320"),
    )
    .unwrap();
    let e = fails(&[
        "predict",
        "--checkpoint",
        s(&mixed),
        "--image",
        s(&img),
        "--out",
        s(&out),
    ]);
    assert!(
        e.contains("options.json") && e.contains("width = 320"),
        "{e}"
    );
    // a checkpoint file that is not one
    let fake = root.join("fake.safetensors");
    std::fs::write(&fake, b"12345678").unwrap();
    let e = fails(&[
        "predict",
        "--checkpoint",
        s(&fake),
        "--image",
        s(&img),
        "--out",
        s(&out),
    ]);
    assert!(e.contains("fake.safetensors"), "{e}");
}

#[test]
fn eval_and_tcm_with_a_checkpoint() {
    let root = drive();
    let synth = root.join("synth");
    let gt = root.join("gt_depths.npz");
    let tc = trained("tcdepth");
    let json = root.join("eval_ckpt.json");
    let out = ok(&[
        "eval",
        "--checkpoint",
        s(&tc),
        "--data-path",
        s(&synth),
        "--split",
        s(&synth.join("splits/synth/test_files.txt")),
        "--gt",
        s(&gt),
        "--json",
        s(&json),
    ]);
    assert!(out.contains("abs_rel"), "{out}");
    let a = json_f64(&json, "/mean/abs_rel");
    assert!(a.is_finite() && a > 0.0, "{a}");
    let e = fails(&[
        "eval",
        "--checkpoint",
        s(&tc),
        "--data-path",
        s(&synth),
        "--split",
        s(&synth.join("splits/synth/train_files.txt")),
        "--gt",
        s(&gt),
    ]);
    assert!(
        e.contains("train_files.txt") && e.contains("gt_depths.npz"),
        "{e}"
    );
    let json = root.join("tcm_ckpt.json");
    ok(&[
        "tcm",
        "--dataset",
        "synth",
        "--data-path",
        s(&synth),
        "--checkpoint",
        s(&tc),
        "--k",
        "3",
        "--frames",
        "4,9",
        "--target-depth",
        "dense",
        "--json",
        s(&json),
    ]);
    let a = json_f64(&json, "/reports/0/abs");
    assert!(a.is_finite() && a >= 0.0, "{a}");
    let e = fails(&[
        "tcm",
        "--dataset",
        "synth",
        "--data-path",
        s(&synth),
        "--checkpoint",
        s(&root.join("no_run")),
        "--k",
        "3",
    ]);
    assert!(e.contains("no_run"), "{e}");
}

/// TCM of a checkpoint under both protocols: the joint pass differs from per-frame prediction for
/// TC-Depth (its attention sees all three views) and is identical for the single-image
/// Monodepth2; the protocol and the scale-free variant are in the JSON.
#[test]
fn tcm_protocols_joint_and_per_frame() {
    let root = drive();
    let synth = root.join("synth");
    let tcm = |model: &str, protocol: &str| {
        let json = root.join(format!("tcm_{model}_{protocol}.json"));
        let out = ok(&[
            "tcm",
            "--dataset",
            "synth",
            "--data-path",
            s(&synth),
            "--checkpoint",
            s(&trained(model)),
            "--k",
            "3,5",
            "--frames",
            "4,9",
            "--target-depth",
            "dense",
            "--protocol",
            protocol,
            "--json",
            s(&json),
        ]);
        assert!(out.contains(&format!("protocol: {protocol}")), "{out}");
        let text = std::fs::read_to_string(&json).unwrap();
        let v: serde_json::Value = serde_json::from_str(&text).unwrap();
        assert!(
            v["protocol"].as_str().unwrap().starts_with(protocol),
            "{}",
            v["protocol"]
        );
        let rel = json_f64(&json, "/reports/0/rel_abs");
        assert!(rel.is_finite() && rel > 0.0, "{rel}");
        [0, 1].map(|k| json_f64(&json, &format!("/reports/{k}/abs")))
    };
    let (tj, tp) = (tcm("tcdepth", "joint"), tcm("tcdepth", "per-frame"));
    for k in 0..2 {
        assert!(tj[k].is_finite() && tp[k].is_finite());
        assert_ne!(
            tj[k], tp[k],
            "k index {k}: TC-Depth joint and per-frame agree"
        );
    }
    let (mj, mp) = (tcm("monodepth2", "joint"), tcm("monodepth2", "per-frame"));
    assert_eq!(mj, mp, "Monodepth2 must not depend on the protocol");
    let e = fails(&[
        "tcm",
        "--dataset",
        "synth",
        "--data-path",
        s(&synth),
        "--checkpoint",
        s(&trained("tcdepth")),
        "--track-threshold",
        "-1",
    ]);
    assert!(e.contains("--track-threshold"), "{e}");
}

/// `tcdepth reproduce` at a toy size: every row over two seeds in results.json with finite
/// numbers and mean ± sd, the report's table and verdict; a second run refuses without
/// `--resume` and with it reuses every finished run.
#[test]
fn reproduce_runs_resumes_and_refuses() {
    use tcdepth::cli::reproduce::{Budget, Plan, ReproduceArgs};
    let scratch = Scratch::new("cli_reproduce");
    let out = scratch.join("out");
    let mut args = ReproduceArgs {
        out: out.clone(),
        budget: Budget::Quarter,
        seeds: 2,
        first_seed: 0,
        data: None,
        test_data: None,
        height: None,
        width: None,
        track_threshold: None,
        min_depth: None,
        resume: false,
        steps: None,
        baseline_steps: None,
        no_control: false,
        ablation: true,
        true_poses: false,
        custom_plan: Some(Plan {
            height: 64,
            width: 192,
            width_multiplier: 0.0625,
            train_drives: 1,
            train_frames: 12,
            test_frames: 10,
            batch_size: 1,
            learning_rate: 2e-4,
            baseline_steps: 3,
            steps: 2,
            baseline_min_depth: 0.01,
            pose_init_scale: 0.0,
            pose_rotation: tcdepth::geometry::PoseRotation::Smooth,
            track_threshold: 0.3,
            min_depth: 0.1,
        }),
    };
    let res = args.run().expect("reproduce");
    assert!(res.complete);
    assert_eq!(res.models.len(), 4 + 6, "four rows and six ablation rows");
    for m in &res.models {
        assert_eq!(m.seeds, vec![0, 1], "{}", m.name);
        for k in [
            "abs_rel",
            "a1",
            "tcm3",
            "tcm5",
            "tcm7",
            "tcm3_rel",
            "tcm3_per_frame",
        ] {
            let v = m.summary[k];
            assert!(
                v.mean.is_finite() && v.sd.is_finite(),
                "{} {k}: {v:?}",
                m.name
            );
        }
        assert_eq!(m.runs[0].tcm3_per_snippet.len(), 10 - 2 * 3, "{}", m.name);
    }
    let md2 = &res.models[1].runs[0];
    assert_eq!(
        md2.tcm["3"], md2.tcm3_per_frame,
        "Monodepth2 scores the same under both protocols on the same targets"
    );
    let constant = &res.models[0];
    assert_eq!(constant.kind, "reference");
    assert_eq!(
        constant.summary["tcm3"].sd, 0.0,
        "the constant row has no seed"
    );
    let json: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("results.json")).unwrap()).unwrap();
    assert_eq!(json["models"][3]["kind"], "tcdepth");
    assert_eq!(json["models"][3]["switches"]["model"], "tcdepth");
    let report = std::fs::read_to_string(out.join("report.md")).unwrap();
    for needle in [
        "| constant depth",
        "| Monodepth2 (3 steps)",
        "| TC-Depth",
        "## Verdict",
    ] {
        assert!(
            report.contains(needle),
            "report lacks `{needle}`:\n{report}"
        );
    }
    // The same abs_rel as `eval --checkpoint` against camera-z LiDAR ground truth.
    let test = out.join("data/test");
    let split = test.join("splits/synth/all_files.txt");
    let gt = out.join("gt_z.npz");
    ok(&[
        "export-gt",
        "--data-path",
        s(&test),
        "--split",
        s(&split),
        "--out",
        s(&gt),
        "--z-depth",
    ]);
    let ev = out.join("eval_tc.json");
    ok(&[
        "eval",
        "--checkpoint",
        s(&out.join("runs/tcdepth_seed0")),
        "--data-path",
        s(&test),
        "--split",
        s(&split),
        "--gt",
        s(&gt),
        "--json",
        s(&ev),
    ]);
    let a = json_f64(&ev, "/mean/abs_rel");
    let r = res.models[3].runs[0].abs_rel;
    assert!((a - r).abs() < 1e-9, "eval {a} vs reproduce {r}");
    let e = args.run().unwrap_err().to_string();
    assert!(e.contains("--resume"), "{e}");
    args.resume = true;
    let t0 = std::time::Instant::now();
    let again = args.run().expect("resume");
    assert_eq!(again.models, res.models);
    assert!(
        t0.elapsed().as_secs() < 30,
        "resume retrained: {:?}",
        t0.elapsed()
    );
}

/// A folder data set (images/, depth/, poses.txt, intrinsics.txt) of frames `frames` of the
/// shared synthetic drive: its left images, dense depth maps (KITTI 16-bit PNGs, scale 256, the
/// folder default), odometry poses and the P2 camera.
fn synth_as_folder(out: &Path, frames: std::ops::Range<usize>) {
    let synth = drive().join("synth");
    let drive_dir = synth.join("2011_09_26/2011_09_26_drive_0001_sync");
    let odom = synth.join("odometry");
    for d in ["images", "depth"] {
        std::fs::create_dir_all(out.join(d)).unwrap();
    }
    let poses = std::fs::read_to_string(odom.join("poses/00.txt")).unwrap();
    let poses: Vec<&str> = poses.lines().collect();
    let mut kept = String::new();
    for i in frames {
        let name = format!("{i:010}.png");
        std::fs::copy(
            drive_dir.join("image_02/data").join(&name),
            out.join("images").join(&name),
        )
        .unwrap();
        std::fs::copy(
            drive_dir
                .join("proj_depth/groundtruth/image_02")
                .join(&name),
            out.join("depth").join(&name),
        )
        .unwrap();
        kept.push_str(poses[i]);
        kept.push('\n');
    }
    std::fs::write(out.join("poses.txt"), kept).unwrap();
    let calib = std::fs::read_to_string(odom.join("sequences/00/calib.txt")).unwrap();
    let p2: Vec<f64> = calib
        .lines()
        .find_map(|l| l.strip_prefix("P2:"))
        .unwrap()
        .split_whitespace()
        .map(|t| t.parse().unwrap())
        .collect();
    std::fs::write(
        out.join("intrinsics.txt"),
        format!("{} {} {} {}\n", p2[0], p2[5], p2[2], p2[6]),
    )
    .unwrap();
}

/// `tcdepth reproduce --data --test-data` on folder data sets (frames 0–7 of the shared drive to
/// train, 5–13 to evaluate): the plan takes the folders' frame counts, every run trains on the
/// folder with its camera, and the TCM agrees with `tcm --checkpoint` on the test folder at the
/// same track threshold and on the same targets (all k); a test folder without poses is refused naming the option.
#[test]
fn reproduce_on_folder_data_sets() {
    let out = Scratch::new("cli_repfolder");
    let (train, test) = (out.join("train"), out.join("test"));
    synth_as_folder(&train, 0..8);
    synth_as_folder(&test, 5..FRAMES);
    let rep = out.join("rep");
    let args = |rep: &Path, test: &Path| {
        vec![
            "reproduce".to_string(),
            "--out".into(),
            rep.display().to_string(),
            "--data".into(),
            train.display().to_string(),
            "--test-data".into(),
            test.display().to_string(),
            "--budget".into(),
            "15m".into(),
            "--seeds".into(),
            "1".into(),
            "--baseline-steps".into(),
            "2".into(),
            "--steps".into(),
            "1".into(),
            "--no-control".into(),
            "--track-threshold".into(),
            "0.5".into(),
        ]
    };
    let a = args(&rep, &test);
    let stdout = ok(&a.iter().map(String::as_str).collect::<Vec<_>>());
    assert!(stdout.contains("TC-Depth"), "{stdout}");
    let res: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(rep.join("results.json")).unwrap()).unwrap();
    let plan = &res["plan"];
    assert_eq!(
        (plan["height"].as_u64(), plan["width"].as_u64()),
        (Some(64), Some(192)),
        "the aspect of 160×48 at the budget's pixel count"
    );
    assert_eq!(
        (plan["train_frames"].as_u64(), plan["test_frames"].as_u64()),
        (Some(8), Some(FRAMES as u64 - 5))
    );
    assert_eq!(plan["track_threshold"].as_f64(), Some(0.5));
    assert!(
        res["evaluation"]
            .as_str()
            .unwrap()
            .contains("0.5 m track threshold")
    );
    assert!(!rep.join("data").exists(), "nothing rendered");
    let tc = &res["models"][2];
    assert_eq!(tc["kind"], "tcdepth");
    assert_eq!(tc["switches"]["dataset"], "folder");
    for m in res["models"].as_array().unwrap() {
        for k in ["abs_rel", "tcm3", "tcm5", "tcm7"] {
            let v = m["summary"][k]["mean"].as_f64().unwrap();
            assert!(v.is_finite() && v > 0.0, "{} {k}: {v}", m["name"]);
        }
    }
    let json = out.join("tcm.json");
    ok(&[
        "tcm",
        "--dataset",
        "folder",
        "--data-path",
        s(&test),
        "--checkpoint",
        s(&rep.join("runs/tcdepth_seed0")),
        "--k",
        "3,5,7",
        "--track-threshold",
        "0.5",
        "--json",
        s(&json),
    ]);
    let direct = json_f64(&json, "/reports/0/abs");
    let r = tc["runs"][0]["tcm"]["3"].as_f64().unwrap();
    assert!(
        (direct - r).abs() <= 1e-12 * direct.abs().max(1e-9),
        "tcm {direct} vs reproduce {r}"
    );
    let report = std::fs::read_to_string(rep.join("report.md")).unwrap();
    assert!(report.contains("evaluated on the folder"), "{report}");
    // A test folder without true poses cannot score the TCM: refused before any training.
    let no_poses = out.join("test_no_poses");
    synth_as_folder(&no_poses, 5..FRAMES);
    std::fs::remove_file(no_poses.join("poses.txt")).unwrap();
    let a = args(&out.join("rep2"), &no_poses);
    let e = fails(&a.iter().map(String::as_str).collect::<Vec<_>>());
    assert!(e.contains("--test-data") && e.contains("poses.txt"), "{e}");
    assert!(!out.join("rep2/runs").exists(), "refused before training");
}

/// `tcdepth demo` end to end at a toy size: every stage runs, the report compares the baseline,
/// its equal-compute continuation and TC-Depth with each other and with constant depth, with
/// finite numbers; pictures and point cloud exist; a second run reuses the finished runs.
#[test]
fn demo_runs_end_to_end_at_a_toy_size() {
    let scratch = Scratch::new("cli_demo");
    let out = scratch.join("out");
    let args = tcdepth::cli::demo::DemoArgs {
        out: out.clone(),
        steps: 2,
        baseline_steps: 3,
        frames: 16,
        test_frames: 9,
        height: 64,
        width: 192,
        width_multiplier: 0.0625,
        learning_rate: 2e-4,
        baseline_min_depth: 0.01,
        pose_init_scale: 0.0,
        pose_rotation: tcdepth::geometry::PoseRotation::Smooth,
        seed: 1,
        true_poses: false,
        min_depth: None,
    };
    let summary = args.run().expect("demo");
    assert_eq!(summary.rows.len(), 4);
    for r in &summary.rows {
        assert!(
            r.abs_rel.is_finite() && r.a1.is_finite() && r.tcm3.is_finite(),
            "{r:?}"
        );
    }
    assert_eq!(summary.results.models[3].runs[0].seed, 1);
    let report = std::fs::read_to_string(&summary.report).unwrap();
    for needle in [
        "# tcdepth demo",
        "## Results",
        "| constant depth (reference)",
        "| Monodepth2 (3 steps)",
        "| Monodepth2 (5 steps, equal compute)",
        "| TC-Depth",
        "## Verdict",
        "## Pictures",
    ] {
        assert!(
            report.contains(needle),
            "report lacks `{needle}`:\n{report}"
        );
    }
    for f in [
        "frame.png",
        "disp_tcdepth.png",
        "disp_monodepth2.png",
        "tcdepth.ply",
        "loss_monodepth2.png",
        "loss_tcdepth.png",
        "results.json",
        "depth_grid.png",
        "flicker.png",
        "drive.gif",
    ] {
        assert!(out.join(f).is_file(), "missing {f}");
    }
    let gif = std::fs::read(out.join("drive.gif")).unwrap();
    assert!(gif.starts_with(b"GIF89a") && gif.ends_with(&[0x3B]));
    assert!(report.contains("![the drive, frame by frame](drive.gif)"));
    let t0 = std::time::Instant::now();
    let again = args.run().expect("demo again");
    assert_eq!(again.results.models, summary.results.models);
    assert!(
        t0.elapsed().as_secs() < 30,
        "rerun retrained: {:?}",
        t0.elapsed()
    );
}

#[test]
fn eval_pose_of_a_checkpoint_and_of_its_written_poses_agree() {
    let root = drive();
    let run = trained("tcdepth");
    let synth = root.join("synth");
    let (json, png, poses) = (
        root.join("pose.json"),
        root.join("pose.png"),
        root.join("pose_pred.txt"),
    );
    let out = ok(&[
        "eval-pose",
        "--dataset",
        "synth",
        "--data-path",
        s(&synth),
        "--checkpoint",
        s(&run),
        "--json",
        s(&json),
        "--plot",
        s(&png),
        "--write-poses",
        s(&poses),
    ]);
    assert!(out.contains("ATE over 10 snippets of 5 frames"), "{out}");
    let a = json_f64(&json, "/report/ate_mean");
    assert!(a.is_finite() && a > 0.0, "{a}");
    assert!(image::open(&png).is_ok());
    // the written camera-to-world poses, evaluated as external poses, give the same ATE
    let json2 = root.join("pose2.json");
    ok(&[
        "eval-pose",
        "--dataset",
        "synth",
        "--data-path",
        s(&synth),
        "--poses",
        s(&poses),
        "--json",
        s(&json2),
    ]);
    let b = json_f64(&json2, "/report/ate_mean");
    assert!((a - b).abs() < 1e-6 * a.max(1e-3), "{a} vs {b}");
    // --checkpoint needs frames
    let e = fails(&[
        "eval-pose",
        "--gt-poses",
        s(&poses),
        "--checkpoint",
        s(&run),
    ]);
    assert!(e.contains("--checkpoint"), "{e}");
}

#[test]
fn refine_leaves_the_checkpoint_alone_and_feeds_eval_and_tcm() {
    let root = drive();
    let synth = root.join("synth");
    let gt = root.join("gt_depths.npz");
    let split = synth.join("splits/synth/test_files.txt");
    let tc = trained("tcdepth");
    let ck = tc.join("checkpoint.safetensors");
    let before = std::fs::read(&ck).unwrap();
    let refine = |steps: &str, out: &Path| {
        ok(&[
            "refine",
            "--checkpoint",
            s(&tc),
            "--dataset",
            "kitti-raw",
            "--data-path",
            s(&synth),
            "--split",
            s(&split),
            "--steps",
            steps,
            "--out",
            s(out),
        ])
    };
    // 0 steps = the checkpoint's own predictions: the same abs_rel as `eval --checkpoint`
    let plain = root.join("refine0");
    refine("0", &plain);
    let (j0, jc) = (root.join("refine0.json"), root.join("refine_ck.json"));
    let ext = plain.join("disp.npy");
    ok(&[
        "eval",
        "--ext-disp",
        s(&ext),
        "--gt",
        s(&gt),
        "--json",
        s(&j0),
    ]);
    ok(&[
        "eval",
        "--checkpoint",
        s(&tc),
        "--data-path",
        s(&synth),
        "--split",
        s(&split),
        "--gt",
        s(&gt),
        "--json",
        s(&jc),
    ]);
    let (a0, ac) = (
        json_f64(&j0, "/mean/abs_rel"),
        json_f64(&jc, "/mean/abs_rel"),
    );
    assert!((a0 - ac).abs() < 1e-6, "{a0} vs {ac}");
    // refined twice with the same seed: the same bytes, different from the plain predictions
    let (r1, r2) = (root.join("refine3a"), root.join("refine3b"));
    let out = refine("3", &r1);
    assert!(out.contains("× 3 steps"), "{out}");
    refine("3", &r2);
    let d1 = std::fs::read(r1.join("disp.npy")).unwrap();
    assert_eq!(d1, std::fs::read(r2.join("disp.npy")).unwrap());
    assert_ne!(d1, std::fs::read(plain.join("disp.npy")).unwrap());
    let rec = root.join("refine3a/refine.json");
    assert!(json_f64(&rec, "/samples/0/loss_first").is_finite());
    assert!(json_f64(&rec, "/seconds_per_sample") > 0.0);
    // every frame of the odometry copy, read back by tcm as map i = frame i
    let seq = root.join("refine_seq");
    ok(&[
        "refine",
        "--checkpoint",
        s(&tc),
        "--dataset",
        "kitti-odom",
        "--data-path",
        s(&synth.join("odometry")),
        "--steps",
        "1",
        "--out",
        s(&seq),
    ]);
    let tj = root.join("refine_tcm.json");
    ok(&[
        "tcm",
        "--dataset",
        "synth",
        "--data-path",
        s(&synth),
        "--pred",
        s(&seq.join("disp.npy")),
        "--pred-kind",
        "scaled-disp",
        "--k",
        "3",
        "--json",
        s(&tj),
    ]);
    assert!(json_f64(&tj, "/reports/0/abs").is_finite());
    assert_eq!(
        std::fs::read(&ck).unwrap(),
        before,
        "refine modified the checkpoint"
    );
    let e = fails(&[
        "refine",
        "--checkpoint",
        s(&tc),
        "--dataset",
        "kitti-raw",
        "--data-path",
        s(&synth),
        "--split",
        s(&split),
        "--lr",
        "-1",
        "--out",
        s(&root.join("refine_bad")),
    ]);
    assert!(e.contains("--lr -1"), "{e}");
}
