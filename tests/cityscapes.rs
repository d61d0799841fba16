//! `--dataset cityscapes` on the fixture `tests/data/cityscapes/` (Cityscapes' exact layout and
//! file naming, frames rendered by `tcdepth synth`, see tests/data/PROVENANCE.md): snippets,
//! triplets, camera-JSON intrinsics of the cropped frame, the hood crop in the loader, the 30-frame
//! blocks, clear errors, and one training step through the binary.

use crate::scratch;
use scratch::Scratch;

use std::path::{Path, PathBuf};
use std::process::Command;

use tcdepth::data::cityscapes::{Cityscapes, HOOD_CROP, SNIPPET_FRAMES, read_camera_json};
use tcdepth::data::pipeline::{LoaderOptions, crop_top_rows, load_sample};
use tcdepth::data::resize::resize_lanczos;
use tcdepth::data::{Dataset, DatasetKind, open_dataset};
use tcdepth::tensor::Rng;
use tcdepth::tensor::image_io::load_rgb;

fn fixture() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/data/cityscapes")
}

fn tmp(name: &str) -> Scratch {
    Scratch::new(&format!("cityscapes_{name}"))
}

const FX: f64 = 2262.52 / 2048.0 * 96.0;

#[test]
fn fixture_snippets_triplets_and_intrinsics() {
    let ds = Cityscapes::open(&fixture(), None).unwrap();
    // train/synthcity: sequence 000000 has 5 frames, 000001 has 4 → 3 + 2 triplets
    assert_eq!(ds.snippets.iter().map(Vec::len).collect::<Vec<_>>(), [5, 4]);
    assert_eq!(ds.len(), 5);
    let it = ds.item(0).unwrap();
    let name = |p: &Path| p.file_name().unwrap().to_str().unwrap().to_string();
    assert_eq!(
        it.frames.each_ref().map(|p| name(p)),
        [
            "synthcity_000000_000016_leftImg8bit.png",
            "synthcity_000000_000015_leftImg8bit.png",
            "synthcity_000000_000017_leftImg8bit.png",
        ]
    );
    // the last triplet of sequence 0 and the first of sequence 1 do not mix sequences
    let it = ds.item(3).unwrap();
    assert!(
        it.frames.iter().all(|p| name(p).contains("_000001_")),
        "{it:?}"
    );
    assert_eq!(it.keep_rows, Some(1.0 - HOOD_CROP));
    // intrinsics of the cropped 96×36 frame, from the snippet's one camera JSON
    let k = ds.item(0).unwrap().intrinsics;
    let cam = read_camera_json(
        &fixture().join("camera/train/synthcity/synthcity_000000_000019_camera.json"),
    )
    .unwrap();
    assert!((cam.fx - FX).abs() < 1e-9);
    assert!((k.fx - cam.fx / 96.0).abs() < 1e-12);
    assert!((k.fy - cam.fy / 36.0).abs() < 1e-12);
    assert!((k.cy - cam.cy / 36.0).abs() < 1e-12);
    // the val split by name, and through open_dataset
    let val = open_dataset(DatasetKind::Cityscapes, &fixture(), Some(Path::new("val"))).unwrap();
    assert_eq!(val.len(), 1);
}

#[test]
fn loader_crops_the_hood_before_resizing() {
    let ds = Cityscapes::open(&fixture(), None).unwrap();
    let it = ds.item(0).unwrap();
    let opts = LoaderOptions {
        height: 32,
        width: 96,
        ..LoaderOptions::eval()
    };
    let s = load_sample(&it, 0, &opts, &mut Rng::new(0)).unwrap();
    let img = load_rgb(&it.frames[0]).unwrap();
    assert_eq!(img.shape(), [3, 48, 96]);
    let want = resize_lanczos(&crop_top_rows(&img, 0.75), 32, 96);
    assert_eq!(s.color[0][0].data(), want.data());
    let uncropped = resize_lanczos(&img, 32, 96);
    assert_ne!(s.color[0][0].data(), uncropped.data());
}

fn write_frames(dir: &Path, city: &str, seq: &str, frames: std::ops::Range<u64>) {
    let src = fixture()
        .join("leftImg8bit_sequence/train/synthcity/synthcity_000000_000015_leftImg8bit.png");
    std::fs::create_dir_all(dir).unwrap();
    for f in frames {
        std::fs::copy(
            &src,
            dir.join(format!("{city}_{seq}_{f:06}_leftImg8bit.png")),
        )
        .unwrap();
    }
}

#[test]
fn long_runs_are_cut_into_30_frame_snippets() {
    let root = tmp("blocks");
    let d = root.join("leftImg8bit_sequence/train/ulm");
    write_frames(&d, "ulm", "000007", 100..132);
    let cam = root.join("camera/train/ulm");
    std::fs::create_dir_all(&cam).unwrap();
    std::fs::copy(
        fixture().join("camera/train/synthcity/synthcity_000000_000019_camera.json"),
        cam.join("ulm_000007_000119_camera.json"),
    )
    .unwrap();
    let ds = Cityscapes::open(&root, None).unwrap();
    assert_eq!(
        ds.snippets.iter().map(Vec::len).collect::<Vec<_>>(),
        [SNIPPET_FRAMES, 2]
    );
    assert_eq!(ds.len(), SNIPPET_FRAMES - 2);
}

#[test]
fn bad_layouts_fail_naming_the_file() {
    let root = tmp("bad");
    let e = Cityscapes::open(&root, None).unwrap_err().to_string();
    assert!(e.contains("leftImg8bit_sequence"), "{e}");
    // frames without any camera JSON
    let d = root.join("leftImg8bit_sequence/train/ulm");
    write_frames(&d, "ulm", "000003", 0..3);
    let e = Cityscapes::open(&root, None).unwrap_err().to_string();
    assert!(
        e.contains("no camera JSON for ulm_000003") && e.contains("ulm_000003_000000_camera.json"),
        "{e}"
    );
    // a camera JSON without intrinsic.v0
    let cam = root.join("camera/train/ulm");
    std::fs::create_dir_all(&cam).unwrap();
    let j = cam.join("ulm_000003_000001_camera.json");
    std::fs::write(
        &j,
        r#"{"intrinsic": {"fx": 2262.5, "fy": 2265.3, "u0": 1096.9}}"#,
    )
    .unwrap();
    let e = Cityscapes::open(&root, None).unwrap_err().to_string();
    assert!(
        e.contains("ulm_000003_000001_camera.json") && e.contains("intrinsic.v0"),
        "{e}"
    );
    std::fs::write(&j, "{\n \"intrinsic\": {\"fx\": 2262.5,,}\n}").unwrap();
    let e = Cityscapes::open(&root, None).unwrap_err().to_string();
    assert!(e.contains("ulm_000003_000001_camera.json:2"), "{e}");
    // a badly named frame
    std::fs::write(
        &j,
        r#"{"intrinsic": {"fx": 2262.5, "fy": 2265.3, "u0": 1096.9, "v0": 513.1}}"#,
    )
    .unwrap();
    assert_eq!(Cityscapes::open(&root, None).unwrap().len(), 1);
    let bad = d.join("ulm_3_frame_leftImg8bit.png");
    std::fs::write(&bad, b"").unwrap();
    let e = Cityscapes::open(&root, None).unwrap_err().to_string();
    assert!(
        e.contains("ulm_3_frame_leftImg8bit.png") && e.contains("<city>_<seq>_<frame>"),
        "{e}"
    );
}

#[test]
fn trains_one_step_on_the_fixture() {
    let out = tmp("train");
    let run = Command::new(env!("CARGO_BIN_EXE_tcdepth"))
        .args([
            "train",
            "--dataset",
            "cityscapes",
            "--data",
            fixture().to_str().unwrap(),
            "--out",
            out.join("run").to_str().unwrap(),
            "--height",
            "32",
            "--width",
            "96",
            "--width-multiplier",
            "0.0625",
            "--batch-size",
            "1",
            "--max-steps",
            "1",
            "--epochs",
            "1",
            "--no-validate",
        ])
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&run.stderr);
    assert!(run.status.success(), "{err}");
    assert!(out.join("run/checkpoint.safetensors").is_file());
}
