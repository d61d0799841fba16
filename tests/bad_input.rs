//! Bad input for every subcommand and file format: the built `tcdepth` binary must exit non-zero
//! with a message naming the file (and line) or the option — never panic (exit 101, "panicked"),
//! never succeed silently. Then property tests: no parser panics on random or mutated bytes.
//!
//! One tiny synthetic drive (64×32, 6 frames) and one tiny Monodepth2 checkpoint (64×64, 1 step)
//! are shared; every case writes its broken copy into a folder of its own.

use crate::scratch;

use std::path::{Path, PathBuf};
use std::sync::OnceLock;

use crate::common;
use common::{ok, refused, s};

use proptest::prelude::*;
use tcdepth::data::npy::{NpyArray, from_npy_bytes, to_npy_bytes, write_npy};

const FRAMES: usize = 6;

struct Fixture {
    root: PathBuf,
    synth: PathBuf,
    gt: PathBuf,
    run: PathBuf,
}

const DATE: &str = "2011_09_26";
const DRIVE: &str = "2011_09_26/2011_09_26_drive_0001_sync";

fn fixture() -> &'static Fixture {
    static F: OnceLock<Fixture> = OnceLock::new();
    F.get_or_init(|| {
        let root = scratch::per_process("bad_input");
        let synth = root.join("synth");
        ok(&[
            "synth",
            "--out",
            s(&synth),
            "--width",
            "64",
            "--height",
            "32",
            "--frames",
            &FRAMES.to_string(),
            "--lidar-azimuths",
            "300",
            "--moving-cars",
            "0",
            "--supersample",
            "1",
        ]);
        let gt = root.join("gt_depths.npz");
        ok(&[
            "export-gt",
            "--data-path",
            s(&synth),
            "--split",
            s(&synth.join("splits/synth/test_files.txt")),
            "--out",
            s(&gt),
        ]);
        let run = root.join("run_md2");
        ok(&[
            "train",
            "--model",
            "monodepth2",
            "--data",
            s(&synth),
            "--out",
            s(&run),
            "--height",
            "64",
            "--width",
            "64",
            "--width-multiplier",
            "0.0625",
            "--batch-size",
            "1",
            "--max-steps",
            "1",
            "--epochs",
            "1",
            "--no-validate",
        ]);
        Fixture {
            root,
            synth,
            gt,
            run,
        }
    })
}

/// A fresh folder for one case.
fn case_dir(name: &str) -> PathBuf {
    let d = fixture().root.join("cases").join(name);
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

/// A data root for export-gt whose calibration and scans can be broken: the date folder's files
/// copied, the drive's images linked, its velodyne folder copied.
fn data_root(name: &str) -> PathBuf {
    let f = fixture();
    let root = case_dir(name);
    let date = root.join(DATE);
    std::fs::create_dir_all(date.join("2011_09_26_drive_0001_sync/velodyne_points/data")).unwrap();
    for c in ["calib_cam_to_cam.txt", "calib_velo_to_cam.txt"] {
        std::fs::copy(f.synth.join(DATE).join(c), date.join(c)).unwrap();
    }
    std::os::unix::fs::symlink(
        f.synth.join(DRIVE).join("image_02"),
        root.join(DRIVE).join("image_02"),
    )
    .unwrap();
    let velo = f.synth.join(DRIVE).join("velodyne_points/data");
    for e in std::fs::read_dir(&velo).unwrap() {
        let p = e.unwrap().path();
        std::fs::copy(
            &p,
            root.join(DRIVE)
                .join("velodyne_points/data")
                .join(p.file_name().unwrap()),
        )
        .unwrap();
    }
    std::fs::write(root.join("split.txt"), format!("{DRIVE} 2 l\n")).unwrap();
    root
}

/// Replaces the line starting with `key:` of a calibration file.
fn set_calib(path: &Path, key: &str, value: &str) {
    let text = std::fs::read_to_string(path).unwrap();
    let out: Vec<String> = text
        .lines()
        .map(|l| {
            if l.starts_with(&format!("{key}:")) {
                format!("{key}: {value}")
            } else {
                l.to_string()
            }
        })
        .collect();
    std::fs::write(path, out.join("\n") + "\n").unwrap();
}

fn export_gt(root: &Path, needles: &[&str]) -> String {
    let out = root.join("gt.npz");
    let e = refused(
        &[
            "export-gt",
            "--data-path",
            s(root),
            "--split",
            s(&root.join("split.txt")),
            "--out",
            s(&out),
        ],
        needles,
    );
    assert!(!out.exists(), "a failed export left {}", out.display());
    e
}

#[test]
fn calibration_is_validated_at_load_with_file_and_line() {
    let cases: [(&str, &str, &str, &str); 9] = [
        (
            "cam",
            "P_rect_02",
            "nan 0 32 0 0 100 16 0 0 0 1 0",
            "non-finite",
        ),
        (
            "cam",
            "P_rect_02",
            "inf 0 32 0 0 100 16 0 0 0 1 0",
            "non-finite",
        ),
        ("cam", "P_rect_02", "0 0 0 0 0 0 0 0 0 0 0 0", "focal"),
        (
            "cam",
            "P_rect_02",
            "-100 0 32 0 0 100 16 0 0 0 1 0",
            "focal",
        ),
        ("cam", "R_rect_00", "2 0 0 0 2 0 0 0 2", "not a rotation"),
        ("velo", "R", "2 0 0 0 2 0 0 0 2", "not a rotation"),
        ("velo", "R", "1 0 0 0 1 0 0 0 -1", "reflection"),
        ("velo", "T", "nan 0 0", "non-finite"),
        ("cam", "S_rect_02", "999999 999999", "larger than accepted"),
    ];
    for (i, (file, key, value, why)) in cases.into_iter().enumerate() {
        let root = data_root(&format!("calib_{i}"));
        let name = if file == "cam" {
            "calib_cam_to_cam.txt"
        } else {
            "calib_velo_to_cam.txt"
        };
        set_calib(&root.join(DATE).join(name), key, value);
        export_gt(&root, &[name, key, why]);
    }
    let root = data_root("calib_size_mismatch");
    set_calib(
        &root.join(DATE).join("calib_cam_to_cam.txt"),
        "S_rect_02",
        "100 40",
    );
    export_gt(
        &root,
        &["calib_cam_to_cam.txt", "S_rect_02", "0000000002.png"],
    );
}

/// `tcm --dataset synth` sizes its LiDAR ground truth by `S_rect_02`: one that disagrees with the
/// drive's images is refused, naming the calibration file and both sizes.
#[test]
fn tcm_synth_refuses_a_calibration_of_another_size() {
    let f = fixture();
    let root = case_dir("tcm_s_rect");
    let date = root.join(DATE);
    std::fs::create_dir_all(&date).unwrap();
    for c in ["calib_cam_to_cam.txt", "calib_velo_to_cam.txt"] {
        std::fs::copy(f.synth.join(DATE).join(c), date.join(c)).unwrap();
    }
    std::os::unix::fs::symlink(f.synth.join(DRIVE), root.join(DRIVE)).unwrap();
    std::os::unix::fs::symlink(f.synth.join("odometry"), root.join("odometry")).unwrap();
    let pred = root.join("pred.npy");
    write_npy(
        &pred,
        &NpyArray::f32(&[FRAMES, 32, 64], vec![5.0; FRAMES * 32 * 64]),
    )
    .unwrap();
    let args = [
        "tcm",
        "--dataset",
        "synth",
        "--data-path",
        s(&root),
        "--pred",
        s(&pred),
        "--k",
        "3",
    ];
    ok(&args);
    set_calib(&date.join("calib_cam_to_cam.txt"), "S_rect_02", "128 64");
    refused(
        &args,
        &["calib_cam_to_cam.txt", "S_rect_02 says 128×64", "64×32"],
    );
}

#[test]
fn empty_and_nan_scans_and_bad_splits() {
    let root = data_root("scan_empty");
    let bin = root.join(DRIVE).join("velodyne_points/data/0000000002.bin");
    std::fs::write(&bin, b"").unwrap();
    export_gt(&root, &["0000000002.bin", "no finite points"]);
    let nan: Vec<u8> = (0..64).flat_map(|_| f32::NAN.to_le_bytes()).collect();
    std::fs::write(&bin, nan).unwrap();
    export_gt(&root, &["0000000002.bin", "no finite points"]);
    std::fs::write(&bin, [0u8; 15]).unwrap();
    export_gt(&root, &["0000000002.bin", "multiple of 16"]);
    // Points all behind the camera: nothing projects.
    let behind: Vec<u8> = [-5.0f32, 0.0, 0.0, 1.0]
        .repeat(50)
        .iter()
        .flat_map(|v| v.to_le_bytes())
        .collect();
    std::fs::write(&bin, behind).unwrap();
    export_gt(&root, &["split.txt:1", "projects into the image"]);

    let root = data_root("split_bom");
    std::fs::write(root.join("split.txt"), format!("\u{feff}{DRIVE} 2 l\n")).unwrap();
    export_gt(&root, &["split.txt:1", "byte-order mark"]);
    std::fs::write(
        root.join("split.txt"),
        format!("{DRIVE} 2 l\n../{DRIVE} 2 l\n"),
    )
    .unwrap();
    export_gt(&root, &["split.txt:2", ".."]);
    std::fs::write(root.join("split.txt"), format!("{DRIVE} 99 l\n")).unwrap();
    export_gt(&root, &["split.txt:1"]);
}

#[test]
fn export_gt_is_atomic() {
    let root = data_root("atomic");
    let out = root.join("gt.npz");
    std::fs::write(&out, b"previous").unwrap();
    set_calib(
        &root.join(DATE).join("calib_velo_to_cam.txt"),
        "R",
        "0 0 0 0 0 0 0 0 0",
    );
    refused(
        &[
            "export-gt",
            "--data-path",
            s(&root),
            "--split",
            s(&root.join("split.txt")),
            "--out",
            s(&out),
        ],
        &["calib_velo_to_cam.txt"],
    );
    assert_eq!(std::fs::read(&out).unwrap(), b"previous");
    assert!(!root.join("gt.npz.tmp").exists());
}

fn npy_header(descr: &str, shape: &str) -> Vec<u8> {
    let mut b = b"\x93NUMPY\x01\x00".to_vec();
    let h = format!("{{'descr': '{descr}', 'fortran_order': False, 'shape': {shape}, }}\n");
    b.extend_from_slice(&(h.len() as u16).to_le_bytes());
    b.extend_from_slice(h.as_bytes());
    b
}

#[test]
fn npy_npz_and_pickle_files_fail_cleanly() {
    let f = fixture();
    let dir = case_dir("npy");
    let gt = s(&f.gt);
    let mut cases: Vec<(String, Vec<u8>)> = vec![
        ("empty.npz".into(), vec![]),
        ("three.npz".into(), b"PK\x03".to_vec()),
        ("garbage.npy".into(), b"hello".to_vec()),
        // 2^32 · 2^32 wraps to 0 without checked arithmetic.
        (
            "overflow.npy".into(),
            npy_header("<f4", "(4294967296, 4294967296, 1)"),
        ),
        (
            "short.npy".into(),
            [npy_header("<f4", "(2, 4, 4)"), vec![0; 7]].concat(),
        ),
    ];
    // A pickled object array whose item claims an overflowing shape.
    let item = NpyArray::f32(&[1, 1], vec![1.0]);
    let obj = to_npy_bytes(&NpyArray::object(vec![item]));
    let mut bad = obj.clone();
    let at = bad
        .windows(4)
        .position(|w| w == [b'(', b'K', 1, b'K'])
        .unwrap();
    let big = [&[0x8a, 8][..], &(1u64 << 62).to_le_bytes()[..]].concat();
    bad.splice(at + 1..at + 5, [big.clone(), big].concat());
    cases.push(("pickle_overflow.npy".into(), bad));
    // A pickle nested 100 000 deep.
    let deep = [
        npy_header("|O", "(1,)"),
        vec![0x80, 3],
        vec![b']'; 100_000],
        vec![b'a'; 99_999],
        vec![b'.'],
    ]
    .concat();
    cases.push(("pickle_deep.npy".into(), deep));
    let full = std::fs::read(&f.gt).unwrap();
    cases.push(("truncated.npz".into(), full[..full.len() / 2].to_vec()));
    for (name, bytes) in &cases {
        let p = dir.join(name);
        std::fs::write(&p, bytes).unwrap();
        refused(&["eval", "--ext-disp", s(&p), "--gt", gt], &[name]);
        refused(&["eval", "--ext-disp", s(&f.gt), "--gt", s(&p)], &[name]);
    }
}

#[test]
fn predictions_must_be_finite_and_not_negative() {
    let f = fixture();
    let dir = case_dir("preds");
    for (name, v) in [
        ("nan", f32::NAN),
        ("inf", f32::INFINITY),
        ("neg", -1.0),
        ("ninf", f32::NEG_INFINITY),
    ] {
        let mut data = vec![5.0f32; FRAMES * 32 * 64];
        data[3 * 64 + 7] = v;
        let p = dir.join(format!("{name}.npy"));
        write_npy(&p, &NpyArray::f32(&[FRAMES, 32, 64], data)).unwrap();
        refused(
            &[
                "tcm",
                "--dataset",
                "synth",
                "--data-path",
                s(&f.synth),
                "--pred",
                s(&p),
                "--k",
                "3",
            ],
            &[&format!("{name}.npy"), "row 3, column 7"],
        );
        refused(
            &["eval", "--ext-disp", s(&p), "--gt", s(&f.gt)],
            &[&format!("{name}.npy")],
        );
    }
}

/// A zero marks a pixel without a prediction: `tcm` accepts one outside the observed target
/// pixels (ground truth used as a prediction has zeros in the sky) and refuses one inside them,
/// which the reference's clamp would silently score as 1e-3 m.
#[test]
fn tcm_refuses_zero_predictions_at_observed_pixels() {
    let f = fixture();
    let dir = case_dir("preds_zero");
    let gt = tcdepth::data::depth_png::read_depth_png(
        &f.synth
            .join(DRIVE)
            .join("proj_depth/groundtruth/image_02/0000000001.png"),
        256.0,
    )
    .unwrap();
    let (px, _) = gt
        .data()
        .iter()
        .enumerate()
        .find(|(i, d)| {
            let (r, c) = (i / 64, i % 64);
            **d > 1.0 && **d < 40.0 && (14..31).contains(&r) && (3..60).contains(&c)
        })
        .expect("an observed GT pixel");
    let mut data = vec![5.0f32; FRAMES * 32 * 64];
    data[32 * 64 + px] = 0.0;
    let stack = dir.join("zero.npy");
    write_npy(&stack, &NpyArray::f32(&[FRAMES, 32, 64], data)).unwrap();
    refused(
        &[
            "tcm",
            "--dataset",
            "synth",
            "--data-path",
            s(&f.synth),
            "--pred",
            s(&stack),
            "--k",
            "3",
            "--target-depth",
            "dense",
        ],
        &[
            "snippet",
            "0 (no prediction) at 1 observed pixel",
            &format!("row {}, column {}", px / 64, px % 64),
        ],
    );
}

#[test]
fn numeric_options_name_the_option() {
    let f = fixture();
    let d = case_dir("options");
    let data = s(&f.synth);
    let out = d.join("o");
    for (args, needle) in [
        (
            vec!["train", "--data", data, "--out", s(&out), "--epochs", "-1"],
            "--epochs",
        ),
        (
            vec![
                "train",
                "--data",
                data,
                "--out",
                s(&out),
                "--epochs",
                "9223372036854775808",
            ],
            "--epochs",
        ),
        (
            vec![
                "train",
                "--data",
                data,
                "--out",
                s(&out),
                "--batch-size",
                "-2",
            ],
            "--batch-size",
        ),
        (
            vec![
                "train",
                "--data",
                data,
                "--out",
                s(&out),
                "--learning-rate",
                "-1",
            ],
            "--learning-rate",
        ),
        (
            vec![
                "train",
                "--data",
                data,
                "--out",
                s(&out),
                "--learning-rate",
                "nan",
            ],
            "--learning-rate",
        ),
        (
            vec!["synth", "--out", s(&out), "--exposure-jitter", "nan"],
            "--exposure-jitter",
        ),
        (
            vec!["synth", "--out", s(&out), "--exposure-jitter", "-0.5"],
            "--exposure-jitter",
        ),
        (
            vec!["synth", "--out", s(&out), "--lidar-azimuths", "0"],
            "--lidar-azimuths",
        ),
        (
            vec!["synth", "--out", s(&out), "--frames", "-3"],
            "--frames",
        ),
        (
            vec!["synth", "--out", s(&out), "--width", "100000"],
            "--width",
        ),
        (
            vec![
                "tcm",
                "--dataset",
                "synth",
                "--data-path",
                data,
                "--pred",
                s(&f.gt),
                "--frames",
                "18446744073709551615",
                "--k",
                "3",
            ],
            "--frames",
        ),
        (
            vec![
                "tcm",
                "--dataset",
                "synth",
                "--data-path",
                data,
                "--pred",
                s(&f.gt),
                "--stride",
                "-1",
            ],
            "--stride",
        ),
        (
            vec![
                "eval",
                "--ext-disp",
                s(&f.gt),
                "--gt",
                s(&f.gt),
                "--min-depth",
                "-1",
            ],
            "depth",
        ),
        (vec!["demo", "--out", s(&out), "--steps", "-1"], "--steps"),
        (
            vec![
                "predict",
                "--checkpoint",
                s(&f.run),
                "--out",
                s(&out),
                "--scale",
                "-1",
            ],
            "--scale",
        ),
        (
            vec![
                "export-gt",
                "--data-path",
                data,
                "--split",
                s(&d.join("none.txt")),
            ],
            "none.txt",
        ),
    ] {
        refused(&args, &[needle]);
    }
    assert!(!out.join(DATE).exists());
}

#[test]
fn synth_refuses_a_non_empty_folder_unless_forced() {
    let d = case_dir("synth_force");
    let args = |force: bool| {
        let mut a = vec![
            "synth",
            "--out",
            s(&d),
            "--width",
            "32",
            "--height",
            "16",
            "--frames",
            "3",
            "--lidar-azimuths",
            "50",
            "--moving-cars",
            "0",
            "--supersample",
            "1",
        ];
        if force {
            a.push("--force");
        }
        a.into_iter().map(String::from).collect::<Vec<_>>()
    };
    std::fs::write(d.join("notes.txt"), "mine").unwrap();
    let a = args(false);
    refused(
        &a.iter().map(String::as_str).collect::<Vec<_>>(),
        &["--out", "--force"],
    );
    let a = args(true);
    ok(&a.iter().map(String::as_str).collect::<Vec<_>>());
    // An earlier, longer drive's frames are gone after a forced rewrite.
    let stale = d.join(DRIVE).join("image_02/data/0000000009.png");
    std::fs::copy(d.join(DRIVE).join("image_02/data/0000000000.png"), &stale).unwrap();
    ok(&a.iter().map(String::as_str).collect::<Vec<_>>());
    assert!(!stale.exists());
    assert!(d.join("notes.txt").exists());
}

/// A copy of the trained run folder.
fn run_copy(name: &str) -> PathBuf {
    let d = case_dir(name);
    for e in std::fs::read_dir(&fixture().run).unwrap() {
        let p = e.unwrap().path();
        if p.is_file() {
            std::fs::copy(&p, d.join(p.file_name().unwrap())).unwrap();
        }
    }
    d
}

/// Rewrites the options recorded in a checkpoint's safetensors metadata.
fn edit_checkpoint_options(file: &Path, edit: impl Fn(&mut serde_json::Value)) {
    let b = std::fs::read(file).unwrap();
    let n = u64::from_le_bytes(b[..8].try_into().unwrap()) as usize;
    let mut header: serde_json::Value = serde_json::from_slice(&b[8..8 + n]).unwrap();
    let meta = header.get_mut("__metadata__").unwrap();
    let mut opts: serde_json::Value =
        serde_json::from_str(meta["options"].as_str().unwrap()).unwrap();
    edit(&mut opts);
    meta["options"] = serde_json::Value::String(opts.to_string());
    let mut h = serde_json::to_vec(&header).unwrap();
    while !h.len().is_multiple_of(8) {
        h.push(b' ');
    }
    let out = [
        (h.len() as u64).to_le_bytes().to_vec(),
        h,
        b[8 + n..].to_vec(),
    ]
    .concat();
    std::fs::write(file, out).unwrap();
}

fn train_args<'a>(f: &'a Fixture, out: &'a Path, extra: &[&'a str]) -> Vec<&'a str> {
    let mut a = vec![
        "train",
        "--model",
        "monodepth2",
        "--data",
        s(&f.synth),
        "--out",
        s(out),
        "--height",
        "64",
        "--width",
        "64",
        "--width-multiplier",
        "0.0625",
        "--batch-size",
        "1",
        "--epochs",
        "1",
        "--no-validate",
    ];
    a.extend_from_slice(extra);
    a
}

#[test]
fn resume_refuses_changed_options_and_keeps_the_log_exact() {
    let f = fixture();
    let run = run_copy("resume");
    let e = refused(
        &train_args(f, &run, &["--resume", "--seed", "5", "--max-steps", "2"]),
        &["--seed 5"],
    );
    assert!(e.contains("--force-resume"), "{e}");
    refused(
        &train_args(
            f,
            &run,
            &["--resume", "--learning-rate", "0.001", "--max-steps", "2"],
        ),
        &["--learning-rate"],
    );
    // The same run as the other model kind: a model mismatch, not a missing tensor.
    let mut a = train_args(f, &run, &["--resume", "--max-steps", "2"]);
    a[2] = "tcdepth";
    a[8] = "32";
    refused(&a, &["Monodepth2", "TcDepth"]);
    a.push("--force-resume");
    refused(
        &a,
        &["checkpoint.safetensors", "trained with --model Monodepth2"],
    );
    // A stale temp file is removed, and log.csv holds each step once after the resume.
    std::fs::write(run.join("checkpoint.safetensors.tmp"), b"half a checkpoint").unwrap();
    let log = run.join("log.csv");
    let text = std::fs::read_to_string(&log).unwrap();
    std::fs::write(&log, format!("{text}7,0,1e-4,1.0,0.5\n")).unwrap();
    ok(&train_args(f, &run, &["--resume", "--max-steps", "2"]));
    assert!(!run.join("checkpoint.safetensors.tmp").exists());
    let steps: Vec<String> = std::fs::read_to_string(&log)
        .unwrap()
        .lines()
        .skip(1)
        .map(|l| l.split(',').next().unwrap().to_string())
        .collect();
    assert_eq!(steps, ["1", "2"], "{steps:?}");
    ok(&train_args(
        f,
        &run,
        &[
            "--resume",
            "--force-resume",
            "--seed",
            "5",
            "--max-steps",
            "3",
        ],
    ));
}

#[test]
fn nan_guard_does_not_claim_a_checkpoint_that_does_not_exist() {
    let f = fixture();
    let out = case_dir("nan_guard");
    refused(
        &train_args(
            f,
            &out,
            &[
                "--max-steps",
                "4",
                "--learning-rate",
                "1e30",
                "--checkpoint-every",
                "100",
            ],
        ),
        &["NaN", "no checkpoint was written yet"],
    );
}

#[test]
fn checkpoints_with_bad_metadata_are_refused() {
    let f = fixture();
    let image = f.synth.join(DRIVE).join("image_02/data/0000000001.png");
    let run = run_copy("huge_input");
    std::fs::remove_file(run.join("options.json")).unwrap();
    edit_checkpoint_options(&run.join("checkpoint.safetensors"), |o| {
        o["height"] = 32768.into();
        o["width"] = 32768.into();
    });
    let out = case_dir("huge_out");
    let started = std::time::Instant::now();
    refused(
        &[
            "predict",
            "--checkpoint",
            s(&run),
            "--image",
            s(&image),
            "--out",
            s(&out),
        ],
        &["checkpoint.safetensors", "32768"],
    );
    assert!(started.elapsed().as_secs() < 20);
    // options.json with another depth range than the checkpoint.
    let run = run_copy("depth_range");
    let j = run.join("options.json");
    let mut o: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&j).unwrap()).unwrap();
    o["max_depth"] = 50.0.into();
    std::fs::write(&j, o.to_string()).unwrap();
    refused(
        &[
            "predict",
            "--checkpoint",
            s(&run),
            "--image",
            s(&image),
            "--out",
            s(&out),
        ],
        &["options.json", "max_depth"],
    );
    let empty = case_dir("not_a_checkpoint");
    std::fs::write(empty.join("checkpoint.safetensors"), [0xffu8; 16]).unwrap();
    refused(
        &[
            "predict",
            "--checkpoint",
            s(&empty),
            "--image",
            s(&image),
            "--out",
            s(&out),
        ],
        &["checkpoint.safetensors"],
    );
}

#[test]
fn predict_inputs_are_checked() {
    let f = fixture();
    let frames = f.synth.join(DRIVE).join("image_02/data");
    let ck = s(&f.run);
    // A folder with a frame of another size.
    let dir = case_dir("mixed_sizes");
    for i in 0..3 {
        std::fs::copy(
            frames.join(format!("{i:010}.png")),
            dir.join(format!("{i:03}.png")),
        )
        .unwrap();
    }
    image::RgbImage::new(40, 20)
        .save(dir.join("003.png"))
        .unwrap();
    let out = case_dir("mixed_out");
    refused(
        &[
            "predict",
            "--checkpoint",
            ck,
            "--folder",
            s(&dir),
            "--out",
            s(&out),
        ],
        &["003.png", "40×20"],
    );
    // --out inside the input folder.
    std::fs::remove_file(dir.join("003.png")).unwrap();
    refused(
        &[
            "predict",
            "--checkpoint",
            ck,
            "--folder",
            s(&dir),
            "--out",
            s(&dir.join("pred")),
        ],
        &["--out", "inside"],
    );
    // Corrupt JPEG data.
    let jpg = dir.join("cut.jpg");
    image::open(frames.join("0000000001.png"))
        .unwrap()
        .to_rgb8()
        .save(&jpg)
        .unwrap();
    let b = std::fs::read(&jpg).unwrap();
    std::fs::write(&jpg, &b[..b.len() * 2 / 3]).unwrap();
    refused(
        &[
            "predict",
            "--checkpoint",
            ck,
            "--image",
            s(&jpg),
            "--out",
            s(&out),
        ],
        &["cut.jpg", "JPEG"],
    );
    let png = dir.join("cut.png");
    let b = std::fs::read(frames.join("0000000001.png")).unwrap();
    std::fs::write(&png, &b[..b.len() / 2]).unwrap();
    refused(
        &[
            "predict",
            "--checkpoint",
            ck,
            "--image",
            s(&png),
            "--out",
            s(&out),
        ],
        &["cut.png"],
    );
    // Intrinsics: --calib, --intrinsics and intrinsics.txt.
    let img = frames.join("0000000001.png");
    let calib = dir.join("calib.txt");
    for (text, needle) in [
        ("P2: nan 0 32 0 0 100 16 0 0 0 1 0\n", "calib.txt:1"),
        ("P2: -100 0 32 0 0 100 16 0 0 0 1 0\n", "calib.txt:1"),
        ("100 nan 32 16\n", "calib.txt:1"),
        ("-100 100 32 16\n", "calib.txt:1"),
    ] {
        std::fs::write(&calib, text).unwrap();
        refused(
            &[
                "predict",
                "--checkpoint",
                ck,
                "--image",
                s(&img),
                "--out",
                s(&out),
                "--calib",
                s(&calib),
            ],
            &[needle],
        );
    }
    refused(
        &[
            "predict",
            "--checkpoint",
            ck,
            "--image",
            s(&img),
            "--out",
            s(&out),
            "--intrinsics",
            "nan,1,2,3",
        ],
        &["--intrinsics"],
    );
    std::fs::write(dir.join("intrinsics.txt"), "-100 100 32 16\n").unwrap();
    refused(
        &[
            "predict",
            "--checkpoint",
            ck,
            "--folder",
            s(&dir),
            "--out",
            s(&out),
        ],
        &["intrinsics.txt:1"],
    );
    std::fs::remove_file(dir.join("intrinsics.txt")).unwrap();
    std::fs::remove_file(&jpg).unwrap();
    std::fs::remove_file(&png).unwrap();
    std::fs::remove_file(&calib).unwrap();
    // Poses for --fuse: a scaled rotation.
    let poses = case_dir("poses").join("poses.txt");
    std::fs::write(
        &poses,
        "1 0 0 0 0 1 0 0 0 0 1 0\n2 0 0 0 0 2 0 0 0 0 2 0\n1 0 0 0 0 1 0 0 0 0 1 0\n",
    )
    .unwrap();
    refused(
        &[
            "predict",
            "--checkpoint",
            ck,
            "--folder",
            s(&dir),
            "--out",
            s(&out),
            "--fuse",
            "3",
            "--poses",
            s(&poses),
        ],
        &["poses.txt:2", "rotation"],
    );
    refused(
        &[
            "predict",
            "--checkpoint",
            ck,
            "--folder",
            s(&dir),
            "--out",
            s(&out),
            "--fuse",
            "-3",
        ],
        &["--fuse"],
    );
}

// ------------------------------------------------------------------ parsers never panic

fn tmp_file(name: &str, bytes: &[u8]) -> PathBuf {
    static DIR: OnceLock<PathBuf> = OnceLock::new();
    let dir = DIR.get_or_init(|| scratch::per_process("bad_input_prop"));
    let p = dir.join(format!("{:?}_{name}", std::thread::current().id()).replace(['(', ')'], ""));
    std::fs::write(&p, bytes).unwrap();
    p
}

/// Valid files of each format, to be mutated.
fn seeds() -> &'static Seeds {
    static S: OnceLock<Seeds> = OnceLock::new();
    S.get_or_init(|| {
        let a = NpyArray::f32(&[2, 3], vec![1.0, 2.0, 3.0, 4.0, 5.0, 6.0]);
        let obj = NpyArray::object(vec![a.clone(), NpyArray::f32(&[1, 2], vec![7.0, 8.0])]);
        let npy = to_npy_bytes(&a);
        let obj_npy = to_npy_bytes(&obj);
        let members = vec![("data.npy".to_string(), obj_npy.clone())];
        let npz = tcdepth::data::zip::write_zip(&members, true);
        let mut png = Vec::new();
        let img =
            image::RgbImage::from_fn(12, 8, |x, y| image::Rgb([x as u8 * 20, y as u8 * 30, 7]));
        img.write_to(&mut std::io::Cursor::new(&mut png), image::ImageFormat::Png)
            .unwrap();
        let mut jpg = Vec::new();
        img.write_to(
            &mut std::io::Cursor::new(&mut jpg),
            image::ImageFormat::Jpeg,
        )
        .unwrap();
        let velo: Vec<u8> = [5.0f32, 1.0, -1.0, 0.5]
            .repeat(8)
            .iter()
            .flat_map(|v| v.to_le_bytes())
            .collect();
        let safetensors = {
            let meta = serde_json::json!({"__metadata__": {"format": "tcdepth-checkpoint-1",
                "options": "{}"}, "t": {"dtype": "F32", "shape": [1], "data_offsets": [0, 4]}});
            let h = serde_json::to_vec(&meta).unwrap();
            [(h.len() as u64).to_le_bytes().to_vec(), h, vec![0; 4]].concat()
        };
        Seeds {
            npy,
            obj_npy,
            npz,
            png,
            jpg,
            velo,
            safetensors,
        }
    })
}

struct Seeds {
    npy: Vec<u8>,
    obj_npy: Vec<u8>,
    npz: Vec<u8>,
    png: Vec<u8>,
    jpg: Vec<u8>,
    velo: Vec<u8>,
    safetensors: Vec<u8>,
}

const CALIB: &str = "calib_time: 09-Jan-2012 13:57:47\nS_rect_02: 1.242e+03 3.75e+02\n\
R_rect_00: 1 0 0 0 1 0 0 0 1\nP_rect_00: 700 0 600 0 0 700 180 0 0 0 1 0\n\
P_rect_01: 700 0 600 -380 0 700 180 0 0 0 1 0\nP_rect_02: 700 0 600 40 0 700 180 0 0 0 1 0.002\n\
P_rect_03: 700 0 600 -330 0 700 180 0 0 0 1 0.003\n";
const VELO: &str = "R: 0 -1 0 0 0 -1 1 0 0\nT: 0.1 -0.05 -0.3\n";
const SPLIT: &str = "2011_09_26/2011_09_26_drive_0002_sync 69 l\n2011_09_26/x 0000000005 r\n";
const POSES: &str = "1 0 0 0 0 1 0 0 0 0 1 0\n1 0 0 0.1 0 1 0 0 0 0 1 0.9\n";
const TUM: &str = "# t x y z qx qy qz qw\n0.0 1 2 3 0 0 0 1\n0.1 1 2 3 0 0.7071 0 0.7071\n";
const INTRINSICS: &str = "700 0 320\n0 700 240\n0 0 1\n";

/// Mutations of a valid file: flip bytes, cut, insert, or splice in random bytes.
fn mutated(seed: &'static [u8]) -> impl Strategy<Value = Vec<u8>> {
    (
        proptest::collection::vec((any::<prop::sample::Index>(), any::<u8>()), 0..6),
        any::<prop::sample::Index>(),
        proptest::collection::vec(any::<u8>(), 0..12),
        0u8..4,
    )
        .prop_map(move |(flips, at, insert, mode)| {
            let mut b = seed.to_vec();
            if b.is_empty() {
                return insert;
            }
            for (i, v) in flips {
                let i = i.index(b.len());
                b[i] = v;
            }
            let at = at.index(b.len());
            match mode {
                0 => b.truncate(at),
                1 => {
                    b.splice(at..at, insert);
                }
                2 => {
                    let end = (at + insert.len()).min(b.len());
                    b.splice(at..end, insert);
                }
                _ => {}
            }
            b
        })
}

fn text_mutated(seed: &'static str) -> impl Strategy<Value = String> {
    prop_oneof![
        mutated(seed.as_bytes()).prop_map(|b| String::from_utf8_lossy(&b).into_owned()),
        "[ -~\n\t]{0,200}",
        "(([-+]?[0-9]{0,12}(\\.[0-9]{0,4})?(e[-+]?[0-9]{1,3})?|nan|inf|x|:|P2|R|T|S_rect_02) ?){0,30}\n?",
    ]
}

fn bytes_or_random(seed: &'static [u8]) -> impl Strategy<Value = Vec<u8>> {
    prop_oneof![3 => mutated(seed), 1 => proptest::collection::vec(any::<u8>(), 0..300)]
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 128, failure_persistence: None, ..ProptestConfig::default() })]

    #[test]
    fn npy_never_panics(b in bytes_or_random(&seeds().npy), o in mutated(&seeds().obj_npy)) {
        let _ = from_npy_bytes(&b, "t");
        let _ = from_npy_bytes(&o, "t");
        let _ = tcdepth::data::pickle::load_ndarray(&o);
        let _ = tcdepth::data::pickle::load_ndarray(&b);
    }

    #[test]
    fn npz_zip_never_panics(b in bytes_or_random(&seeds().npz)) {
        let _ = tcdepth::data::zip::read_zip(&b);
        let p = tmp_file("x.npz", &b);
        let _ = tcdepth::data::npy::read_npz(&p);
        let _ = tcdepth::data::gt::read_gt_depths(&p);
    }

    #[test]
    fn images_never_panic(png in bytes_or_random(&seeds().png), jpg in bytes_or_random(&seeds().jpg)) {
        let _ = tcdepth::tensor::image_io::load_rgb(&tmp_file("x.png", &png));
        let _ = tcdepth::tensor::image_io::load_rgb(&tmp_file("x.jpg", &jpg));
    }

    #[test]
    fn safetensors_header_never_panics(b in bytes_or_random(&seeds().safetensors)) {
        let p = tmp_file("checkpoint.safetensors", &b);
        let _ = tcdepth::train::checkpoint::read_options(&p);
    }

    #[test]
    fn velodyne_never_panics(b in bytes_or_random(&seeds().velo)) {
        let _ = tcdepth::data::velodyne::read_velodyne(&tmp_file("x.bin", &b));
    }

    #[test]
    fn text_formats_never_panic(
        calib in text_mutated(CALIB),
        velo in text_mutated(VELO),
        split in text_mutated(SPLIT),
        poses in text_mutated(POSES),
        tum in text_mutated(TUM),
        k in text_mutated(INTRINSICS),
    ) {
        use tcdepth::data::calib::{CalibFile, KittiRawCalib};
        let p = Path::new("f.txt");
        if let (Ok(c), Ok(v)) = (CalibFile::parse(&calib, p), CalibFile::parse(&velo, p)) {
            let _ = KittiRawCalib::from_files(&c, &v);
            let _ = c.size("S_rect_02");
            let _ = c.mat3x4("P2");
        }
        let _ = tcdepth::data::split::parse_split(&split, p);
        let _ = tcdepth::data::poses::parse_kitti_poses(&poses, p);
        let _ = tcdepth::data::poses::parse_tum_poses(&tum, p);
        let _ = tcdepth::data::poses::read_poses_auto(&tmp_file("poses.txt", tum.as_bytes()));
        let _ = tcdepth::data::folder::parse_intrinsics(&k, p);
        let _ = tcdepth::data::calib::read_calib_intrinsics(&tmp_file("calib.txt", k.as_bytes()));
        let _ = tcdepth::cli::predict::parse_intrinsics_arg(&k);
    }
}
