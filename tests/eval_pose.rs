//! `tcdepth eval-pose` on trajectory files in the repository (KITTI odometry sequence 00's
//! ground truth, `tests/data/kitti-odometry-poses/`): the ground truth scores 0 in KITTI and TUM
//! rows, perturbed poses score worse the larger the perturbation, bad rows fail naming the file
//! and line. The checkpoint path is tested in `tests/cli.rs` with its shared tiny checkpoint.

use crate::scratch;
use scratch::Scratch;

use std::path::Path;

use crate::common;
use common::{run, s};

use nalgebra::Matrix4;
use tcdepth::data::poses::{StampedPose, read_kitti_poses, write_kitti_poses, write_tum_poses};

/// Frames of sequence 00 used (the first 120 of 4541: ~120 m of driving, 116 snippets).
const FRAMES: usize = 120;

fn tmp(name: &str) -> Scratch {
    Scratch::new(&format!("eval_pose_{name}"))
}

fn gt() -> Vec<Matrix4<f64>> {
    let p = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("tests/data/kitti-odometry-poses/KITTI_00_gt.txt");
    let mut v = read_kitti_poses(&p).unwrap();
    v.truncate(FRAMES);
    v
}

/// Evaluates `pred` against `gt_file` and returns (ate mean, ate std) from the JSON.
fn ate(gt_file: &Path, pred: &Path, dir: &Path) -> (f64, f64) {
    let json = dir.join("ate.json");
    let out = run(&[
        "eval-pose",
        "--gt-poses",
        s(gt_file),
        "--poses",
        s(pred),
        "--json",
        s(&json),
    ]);
    assert!(out.status.success());
    let v: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
    let r = &v["report"];
    assert_eq!(r["snippet_len"], 5);
    assert_eq!(r["snippets"].as_array().unwrap().len(), FRAMES - 4);
    (
        r["ate_mean"].as_f64().unwrap(),
        r["ate_std"].as_f64().unwrap(),
    )
}

/// Deterministic noise in [−1, 1].
fn noise(i: usize) -> f64 {
    let mut z = (i as u64 + 1).wrapping_mul(0x9e37_79b9_7f4a_7c15);
    z ^= z >> 31;
    z = z.wrapping_mul(0xbf58_476d_1ce4_e5b9);
    z ^= z >> 29;
    (z >> 11) as f64 / (1u64 << 53) as f64 * 2.0 - 1.0
}

#[test]
fn ground_truth_scores_zero_and_perturbations_score_worse() {
    let dir = tmp("monotone");
    let poses = gt();
    let gt_file = dir.join("gt.txt");
    write_kitti_poses(&gt_file, &poses).unwrap();
    let (m, sd) = ate(&gt_file, &gt_file, &dir);
    assert!(m < 1e-6 && sd < 1e-6, "GT against itself: {m} ± {sd}");

    // the same poses as TUM rows, scaled ×0.3 (a monocular trajectory has no scale): still 0
    let tum = dir.join("gt_tum.txt");
    let stamped: Vec<StampedPose> = poses
        .iter()
        .enumerate()
        .map(|(i, p)| {
            let mut p = *p;
            for r in 0..3 {
                p[(r, 3)] *= 0.3;
            }
            StampedPose {
                time: i as f64 * 0.1,
                pose: p,
            }
        })
        .collect();
    write_tum_poses(&tum, &stamped).unwrap();
    let (m, _) = ate(&gt_file, &tum, &dir);
    assert!(m < 1e-6, "scaled TUM GT: {m}");

    // position noise of growing amplitude
    let mut last = 0.0;
    for amp in [0.02, 0.1, 0.5] {
        let noisy: Vec<Matrix4<f64>> = poses
            .iter()
            .enumerate()
            .map(|(i, p)| {
                let mut p = *p;
                for r in 0..3 {
                    p[(r, 3)] += amp * noise(3 * i + r);
                }
                p
            })
            .collect();
        let f = dir.join(format!("noisy_{amp}.txt"));
        write_kitti_poses(&f, &noisy).unwrap();
        let (m, _) = ate(&gt_file, &f, &dir);
        assert!(
            m > last && m > 1e-4,
            "amplitude {amp}: ATE {m} after {last}"
        );
        last = m;
    }
}

#[test]
fn writes_a_trajectory_plot() {
    let dir = tmp("plot");
    let gt_file = dir.join("gt.txt");
    write_kitti_poses(&gt_file, &gt()).unwrap();
    let png = dir.join("traj.png");
    let out = run(&[
        "eval-pose",
        "--gt-poses",
        s(&gt_file),
        "--poses",
        s(&gt_file),
        "--plot",
        s(&png),
        "--chain",
        "trajectory",
    ]);
    assert!(out.status.success());
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(stdout.contains("ATE over 116 snippets"), "{stdout}");
    let img = image::open(&png).unwrap();
    assert!(img.width() > 300 && img.height() > 200);
}

#[test]
fn bad_rows_name_file_and_line() {
    let dir = tmp("bad");
    let gt_file = dir.join("gt.txt");
    write_kitti_poses(&gt_file, &gt()).unwrap();
    let text = std::fs::read_to_string(&gt_file).unwrap();
    let mut lines: Vec<String> = text.lines().map(str::to_string).collect();
    // line 7: 11 numbers
    let mut l7: Vec<&str> = lines[6].split_whitespace().collect();
    l7.pop();
    lines[6] = l7.join(" ");
    let bad = dir.join("bad.txt");
    std::fs::write(&bad, lines.join("\n")).unwrap();
    let out = run(&["eval-pose", "--gt-poses", s(&gt_file), "--poses", s(&bad)]);
    assert!(!out.status.success());
    let e = String::from_utf8_lossy(&out.stderr);
    assert!(e.contains("bad.txt:7") && e.contains("12 numbers"), "{e}");

    // a TUM row with a non-unit quaternion, line 3
    let tum = dir.join("bad_tum.txt");
    std::fs::write(
        &tum,
        "0 0 0 0 0 0 0 1\n1 0 0 1 0 0 0 1\n2 0 0 2 0 0 0.5 1\n",
    )
    .unwrap();
    let out = run(&["eval-pose", "--gt-poses", s(&tum), "--poses", s(&tum)]);
    assert!(!out.status.success());
    let e = String::from_utf8_lossy(&out.stderr);
    assert!(
        e.contains("bad_tum.txt:3") && e.contains("quaternion"),
        "{e}"
    );

    // a prediction with fewer rows than the ground truth
    let short = dir.join("short.txt");
    write_kitti_poses(&short, &gt()[..50]).unwrap();
    let out = run(&["eval-pose", "--gt-poses", s(&gt_file), "--poses", s(&short)]);
    assert!(!out.status.success());
    let e = String::from_utf8_lossy(&out.stderr);
    assert!(
        e.contains("short.txt") && e.contains("50 poses") && e.contains("120 frames"),
        "{e}"
    );

    // too few frames for a snippet
    let out = run(&[
        "eval-pose",
        "--gt-poses",
        s(&short),
        "--poses",
        s(&short),
        "--snippet-len",
        "60",
    ]);
    assert!(!out.status.success());
    let e = String::from_utf8_lossy(&out.stderr);
    assert!(e.contains("fewer than one snippet of 60"), "{e}");
}
