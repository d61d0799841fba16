//! `tcdepth import` of the checked-in `.pth` fixture (tests/data/pth/, made by its
//! `make_fixture.py`): bit-identical to `tools/convert_pth.py`'s output, import → predict, strided
//! and mixed-dtype storages, and the bad inputs (truncated file, foreign global, missing and
//! mis-shaped tensors) that must fail naming the file and the tensor.

use crate::scratch;
use scratch::Scratch;

use std::path::{Path, PathBuf};

use crate::common;
use common::{fails, ok, s};

use safetensors::SafeTensors;
use tcdepth::data::pth::{PthDtype, PthValue, read_pth};
use tcdepth::infer::Networks;
use tcdepth::train::TrainOptions;

/// The width multiplier and input size the fixture was made for.
const WIDTH: f64 = 1.0 / 64.0;

fn fixture() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/data/pth")
}

/// Regenerates `tests/data/pth/shapes.txt` (`component name d0,d1,…` per line), the tensor names
/// and shapes `make_fixture.py` gives the fixture: every component of a TC-Depth model with
/// teacher at width ×1/64, in the store's order.
#[test]
#[ignore]
fn write_shape_manifest() {
    let opts = TrainOptions {
        width_multiplier: WIDTH,
        teacher: Some("teacher".into()),
        ..TrainOptions::default()
    };
    let nets = Networks::build(&opts.network_spec());
    let mut text = String::new();
    for id in nets.store().ids() {
        let (c, n) = nets.store().name(id).split_once('/').unwrap();
        let dims: Vec<String> = nets
            .store()
            .get(id)
            .shape()
            .iter()
            .map(|d| d.to_string())
            .collect();
        text += &format!("{c} {n} {}\n", dims.join(","));
    }
    std::fs::write(fixture().join("shapes.txt"), text).unwrap();
}

/// A fresh scratch folder for one test.
fn scratch(name: &str) -> Scratch {
    Scratch::new(&format!("import_{name}"))
}

/// A copy of a fixture folder that a test may change.
fn copy_dir(from: &Path, to: &Path) {
    std::fs::create_dir_all(to).unwrap();
    for e in std::fs::read_dir(from).unwrap() {
        let e = e.unwrap();
        std::fs::copy(e.path(), to.join(e.file_name())).unwrap();
    }
}

/// Every tensor of `a` equals `b`'s of the same name bit for bit, and neither has others.
fn assert_same_tensors(a: &Path, b: &Path) {
    let (ba, bb) = (std::fs::read(a).unwrap(), std::fs::read(b).unwrap());
    let (ta, tb) = (
        SafeTensors::deserialize(&ba).unwrap(),
        SafeTensors::deserialize(&bb).unwrap(),
    );
    let mut na: Vec<_> = ta.names();
    let mut nb: Vec<_> = tb.names();
    na.sort();
    nb.sort();
    assert_eq!(na, nb, "{} vs {}: tensor names", a.display(), b.display());
    assert!(!na.is_empty());
    for n in na {
        let (x, y) = (ta.tensor(n).unwrap(), tb.tensor(n).unwrap());
        assert_eq!(x.dtype(), y.dtype(), "{n}");
        assert_eq!(x.shape(), y.shape(), "{n}");
        assert!(x.data() == y.data(), "{}: `{n}` differs", a.display());
    }
}

fn write_png(path: &Path, w: u32, h: u32) {
    let img = image::RgbImage::from_fn(w, h, |x, y| {
        image::Rgb([
            (x * 255 / w) as u8,
            (y * 255 / h) as u8,
            ((x + y) % 256) as u8,
        ])
    });
    img.save(path).unwrap();
}

#[test]
fn strided_offset_shared_and_mixed_dtype_storages_decode_like_pytorch() {
    let bytes = std::fs::read(fixture().join("views_expected.safetensors")).unwrap();
    let expected = SafeTensors::deserialize(&bytes).unwrap();
    for file in ["views.pth", "views_legacy.pth"] {
        let sd = read_pth(&fixture().join(file)).unwrap();
        let mut n = 0;
        for (name, t) in sd.tensors() {
            let e = expected.tensor(name).unwrap();
            assert_eq!(t.shape, e.shape(), "{file} {name}");
            let bits: Vec<u8> = t.data.iter().flat_map(|v| v.to_le_bytes()).collect();
            assert!(bits == e.data(), "{file} {name}: {:?}", t.data);
            n += 1;
        }
        assert_eq!(n, expected.len(), "{file}");
        let dtype = |k: &str| match sd.get(k) {
            Some(PthValue::Tensor(t)) => t.dtype,
            v => panic!("{k}: {v:?}"),
        };
        assert_eq!(dtype("f16"), PthDtype::F16);
        assert_eq!(dtype("bf16"), PthDtype::BF16);
        assert_eq!(dtype("f64"), PthDtype::F64);
        assert_eq!(dtype("i64"), PthDtype::I64);
        assert_eq!(dtype("i32"), PthDtype::I32);
        assert_eq!(dtype("param"), PthDtype::F32);
        assert_eq!(sd.int("height"), Some(64));
        assert_eq!(sd.int("big"), Some(-(1 << 40)));
        assert_eq!(sd.get("flag"), Some(&PthValue::Bool(true)));
        assert_eq!(sd.get("ratio"), Some(&PthValue::Float(0.5)));
        assert_eq!(sd.get("name"), Some(&PthValue::Str("x".into())));
        assert_eq!(sd.get("nothing"), Some(&PthValue::None));
        // The view at storage offset 3 of arange(20).
        match sd.get("f32_off") {
            Some(PthValue::Tensor(t)) => assert_eq!(t.data[0], 3.0),
            v => panic!("{v:?}"),
        }
    }
}

#[test]
fn import_matches_the_python_converter_and_predicts() {
    let dir = scratch("ok");
    let png = dir.join("frame.png");
    write_png(&png, 200, 80);
    let conv = fixture().join("converted");

    let tc = dir.join("tc");
    let out = ok(&[
        "import",
        "--tc-depth",
        s(&fixture().join("tc")),
        "--teacher",
        s(&fixture().join("md2")),
        "--out",
        s(&tc),
    ]);
    assert!(out.contains("160×64"), "{out}");
    for c in [
        "encoder",
        "depth",
        "ref_depth",
        "spa_temp",
        "pose_encoder",
        "pose",
    ] {
        assert_same_tensors(
            &tc.join(format!("weights_0/{c}.safetensors")),
            &conv.join(format!("tc/{c}.safetensors")),
        );
    }
    for c in ["teacher_encoder", "teacher_depth"] {
        assert_same_tensors(
            &tc.join(format!("weights_0/{c}.safetensors")),
            &conv.join(format!("md2/{c}.safetensors")),
        );
    }
    let opts: TrainOptions =
        serde_json::from_str(&std::fs::read_to_string(tc.join("options.json")).unwrap()).unwrap();
    assert_eq!(
        (opts.height, opts.width, opts.width_multiplier),
        (64, 160, WIDTH)
    );
    let pred = ok(&[
        "predict",
        "--checkpoint",
        s(&tc),
        "--image",
        s(&png),
        "--out",
        s(&dir.join("pred_tc")),
        "--no-ply",
    ]);
    assert!(pred.contains("TcDepth"), "{pred}");
    assert!(dir.join("pred_tc/frame_depth.npy").is_file());

    let md2 = dir.join("md2");
    ok(&[
        "import",
        "--monodepth2",
        s(&fixture().join("md2")),
        "--out",
        s(&md2),
    ]);
    for c in ["teacher_encoder", "teacher_depth", "pose_encoder", "pose"] {
        assert_same_tensors(
            &md2.join(format!("weights_0/{c}.safetensors")),
            &conv.join(format!("md2/{c}.safetensors")),
        );
    }
    ok(&[
        "predict",
        "--checkpoint",
        s(&md2),
        "--image",
        s(&png),
        "--out",
        s(&dir.join("pred_md2")),
        "--no-ply",
    ]);
    assert!(dir.join("pred_md2/frame_depth.npy").is_file());
}

#[test]
fn bad_pth_files_fail_naming_the_file_and_the_tensor() {
    let dir = scratch("bad");
    let bad = fixture().join("bad");
    let case = |name: &str, change: &dyn Fn(&Path)| -> (PathBuf, String) {
        let src = dir.join(name);
        copy_dir(&fixture().join("tc"), &src);
        change(&src);
        let e = fails(&[
            "import",
            "--tc-depth",
            s(&src),
            "--out",
            s(&dir.join(format!("{name}_out"))),
        ]);
        assert!(!e.contains("panicked"), "{e}");
        assert!(
            !dir.join(format!("{name}_out/checkpoint.safetensors"))
                .exists()
        );
        (src, e)
    };

    let (src, e) = case("truncated", &|d| {
        let f = d.join("spa_temp.pth");
        let b = std::fs::read(&f).unwrap();
        std::fs::write(&f, &b[..b.len() * 2 / 3]).unwrap();
    });
    assert!(
        e.contains(s(&src.join("spa_temp.pth"))) && e.contains("zip"),
        "{e}"
    );

    let (src, e) = case("evil", &|d| {
        std::fs::copy(bad.join("evil.pth"), d.join("depth.pth")).unwrap();
    });
    assert!(
        e.contains(s(&src.join("depth.pth"))) && e.contains("system`") && e.contains("not allowed"),
        "{e}"
    );

    let (src, e) = case("missing", &|d| {
        std::fs::copy(bad.join("depth_missing.pth"), d.join("depth.pth")).unwrap();
    });
    assert!(
        e.contains(s(&src.join("depth.pth")))
            && e.contains("missing tensor `decoder.11.conv.bias`"),
        "{e}"
    );

    let (src, e) = case("misshaped", &|d| {
        std::fs::copy(bad.join("depth_misshaped.pth"), d.join("depth.pth")).unwrap();
    });
    assert!(
        e.contains(s(&src.join("depth.pth")))
            && e.contains("`decoder.0.conv.conv.weight` has shape [8, 2, 3, 3]"),
        "{e}"
    );

    let (src, e) = case("no_pose", &|d| {
        std::fs::remove_file(d.join("pose.pth")).unwrap()
    });
    assert!(
        e.contains(s(&src.join("pose.pth"))) && e.contains("no such file"),
        "{e}"
    );

    // A truncated legacy-format (Monodepth2) file.
    let md2 = dir.join("md2_truncated");
    copy_dir(&fixture().join("md2"), &md2);
    let f = md2.join("encoder.pth");
    let b = std::fs::read(&f).unwrap();
    std::fs::write(&f, &b[..b.len() - 100]).unwrap();
    let e = fails(&[
        "import",
        "--monodepth2",
        s(&md2),
        "--out",
        s(&dir.join("md2_out")),
    ]);
    assert!(e.contains(s(&f)) && e.contains("truncated"), "{e}");
}

/// Truncations and byte flips of both layouts are errors or values, never panics.
#[test]
fn mutated_pth_bytes_never_panic() {
    use tcdepth::data::pth::parse_pth;
    for file in ["views.pth", "views_legacy.pth"] {
        let b = std::fs::read(fixture().join(file)).unwrap();
        assert!(parse_pth(&b).is_ok());
        for cut in (0..b.len()).step_by(7) {
            assert!(parse_pth(&b[..cut]).is_err(), "{file} cut at {cut}");
        }
        let mut state = 0x2545_f491_4f6c_dd1du64;
        for _ in 0..3000 {
            state ^= state << 13;
            state ^= state >> 7;
            state ^= state << 17;
            let mut m = b.clone();
            let i = (state % m.len() as u64) as usize;
            m[i] = (state >> 32) as u8;
            let _ = parse_pth(&m);
        }
    }
}
