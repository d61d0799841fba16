//! Training: the loss goes down on a tiny synthetic drive, resume is bit-exact, checkpoints are
//! atomic, and a non-finite loss is named and stops the step.

use crate::scratch;
use scratch::Scratch;

use std::path::{Path, PathBuf};

use tcdepth::Tape;
use tcdepth::data::synth::{SynthOptions, generate};
use tcdepth::infer::Networks;
use tcdepth::nn::{BnMode, Ctx};
use tcdepth::train::checkpoint;
use tcdepth::train::trainer::forward_loss;
use tcdepth::train::{ModelKind, TrainOptions, open_networks, train};

fn tmp(name: &str) -> Scratch {
    Scratch::new(&format!("train_{name}"))
}

fn drive(dir: &Path, frames: usize) -> PathBuf {
    let out = dir.join("synth");
    let opts = SynthOptions {
        out: out.clone(),
        width: 192,
        height: 64,
        frames,
        seed: 3,
        ..SynthOptions::default()
    };
    generate(&opts).expect("synth");
    out
}

fn options(data: &Path, out: &Path, model: ModelKind, steps: u64) -> TrainOptions {
    TrainOptions {
        model,
        data: data.to_path_buf(),
        out: out.to_path_buf(),
        height: 64,
        width: 192,
        batch_size: 2,
        epochs: 10,
        max_steps: Some(steps),
        learning_rate: 1e-3,
        width_multiplier: 0.25,
        augment: false,
        validate: false,
        progress: false,
        checkpoint_every: 1000,
        keep_epochs: 0,
        ..TrainOptions::default()
    }
}

fn photometric(out: &Path) -> Vec<f64> {
    let (names, rows) = tcdepth::train::log::read_log(&out.join("log.csv")).unwrap();
    let col = names
        .iter()
        .position(|n| n == "photometric/s0")
        .expect("photometric column");
    rows.iter().map(|(_, v)| v[col]).collect()
}

#[test]
fn baseline_and_tcdepth_learn_on_a_synthetic_drive() {
    let dir = tmp("learn");
    let data = drive(&dir, 30);
    for (model, steps) in [(ModelKind::Monodepth2, 48u64), (ModelKind::TcDepth, 36)] {
        let out = dir.join(format!("{model:?}"));
        let s = train(&options(&data, &out, model, steps), false).expect("train");
        assert_eq!(s.steps, steps);
        let p = photometric(&out);
        let k = 8;
        let first: f64 = p[..k].iter().sum::<f64>() / k as f64;
        let last: f64 = p[p.len() - k..].iter().sum::<f64>() / k as f64;
        assert!(
            last < 0.95 * first,
            "{model:?}: photometric loss did not fall clearly: first {first:.4}, last {last:.4} (ratio {:.3})",
            last / first
        );
        assert!(out.join("loss.png").exists() && out.join("options.json").exists());
        assert!(out.join("weights_0").join("pose.safetensors").exists());
    }
}

#[test]
fn resume_is_bit_identical_and_checkpoints_are_atomic() {
    let dir = tmp("resume");
    let data = drive(&dir, 16);
    let full = dir.join("full");
    let part = dir.join("part");
    train(&options(&data, &full, ModelKind::TcDepth, 6), false).unwrap();
    train(&options(&data, &part, ModelKind::TcDepth, 3), false).unwrap();
    train(&options(&data, &part, ModelKind::TcDepth, 6), true).unwrap();
    let load = |out: &Path| {
        let mut nets = Networks::build(&options(&data, out, ModelKind::TcDepth, 6).network_spec());
        let l = checkpoint::load(&out.join("checkpoint.safetensors"), nets.store_mut()).unwrap();
        (nets, l)
    };
    let (a, la) = load(&full);
    let (b, lb) = load(&part);
    assert_eq!(la.progress, lb.progress);
    assert_eq!(la.adam.step, 6);
    for id in a.store().ids() {
        assert!(
            a.store().get(id) == b.store().get(id),
            "tensor {} differs between the uninterrupted and the resumed run",
            a.store().name(id)
        );
    }
    for ((n1, m1, v1), (n2, m2, v2)) in la.adam.moments.iter().zip(&lb.adam.moments) {
        assert!(
            n1 == n2 && m1 == m2 && v1 == v2,
            "Adam moments of {n1} differ"
        );
    }

    // A save that fails (its temp file cannot be created) leaves the previous checkpoint intact.
    let ckpt = full.join("checkpoint.safetensors");
    let before = std::fs::read(&ckpt).unwrap();
    std::fs::create_dir_all(full.join("checkpoint.safetensors.tmp")).unwrap();
    let mut nets = a;
    let e = checkpoint::save(&ckpt, nets.store(), &la.adam, &la.progress, &la.options);
    assert!(e.is_err(), "saving over a blocked temp path must fail");
    assert_eq!(
        std::fs::read(&ckpt).unwrap(),
        before,
        "the previous checkpoint was damaged"
    );
    checkpoint::load(&ckpt, nets.store_mut()).expect("previous checkpoint still loads");
    // A truncated file is refused with the path in the message.
    let bad = dir.join("bad.safetensors");
    std::fs::write(&bad, &before[..before.len() / 2]).unwrap();
    let msg = checkpoint::load(&bad, nets.store_mut())
        .err()
        .expect("truncated checkpoint")
        .to_string();
    assert!(msg.contains("bad.safetensors"), "{msg}");
}

#[test]
fn a_non_finite_loss_is_named() {
    let dir = tmp("nan");
    let data = drive(&dir, 8);
    let opts = options(&data, &dir.join("out"), ModelKind::TcDepth, 1);
    let mut nets = Networks::build(&opts.network_spec());
    let id = nets
        .store()
        .find("depth/decoder.0.conv.conv.weight")
        .expect("decoder weight");
    nets.store_mut().get_mut(id).data_mut()[0] = f32::NAN;
    let ds =
        tcdepth::data::KittiRaw::open(&data, &data.join("splits/synth/train_files.txt")).unwrap();
    let lopts = tcdepth::data::LoaderOptions {
        height: 64,
        width: 192,
        batch_size: 2,
        augment: false,
        ..tcdepth::data::LoaderOptions::train(0)
    };
    let order: Vec<usize> = (0..tcdepth::data::Dataset::len(&ds)).collect();
    let batch = tcdepth::data::pipeline::make_batch(&ds, &order, 0, &lopts, 0).unwrap();
    let tape = Tape::new();
    let ctx = Ctx::new(&tape, nets.store(), BnMode::Train);
    let mut rng = tcdepth::tensor::Rng::new(1);
    let e = match forward_loss(
        &nets, &tape, &ctx, None, &batch, &opts, false, &mut rng, None,
    ) {
        Ok(_) => panic!("a NaN weight must give a non-finite loss error"),
        Err(e) => e.to_string(),
    };
    assert!(
        e.contains("photometric") || e.contains("loss"),
        "error does not name the term: {e}"
    );
}

#[test]
fn init_pose_and_pose_init_scale_set_the_starting_pose_network() {
    let dir = tmp("initpose");
    let data = drive(&dir, 8);
    // A baseline run whose pose decoder starts from zero output weights.
    let md2 = dir.join("md2");
    let o = TrainOptions {
        pose_init_scale: 0.0,
        ..options(&data, &md2, ModelKind::Monodepth2, 1)
    };
    train(&o, false).expect("baseline");
    // One step later the output layer has moved off zero, but its rotation rows have not: the
    // axis-angle has no gradient at exactly zero rotation (TrainOptions::pose_init_scale).
    let mut nets = Networks::build(&o.network_spec());
    checkpoint::load(&md2.join("checkpoint.safetensors"), nets.store_mut()).unwrap();
    let w = nets
        .store()
        .get(nets.store().find("pose/net.3.weight").unwrap());
    let per_row = w.numel() / 12;
    let row_abs = |r: usize| -> f32 {
        w.data()[r * per_row..(r + 1) * per_row]
            .iter()
            .map(|v| v.abs())
            .sum()
    };
    assert!(
        (0..3).all(|r| row_abs(r) == 0.0),
        "rotation rows moved off zero"
    );
    assert!(
        (3..6).any(|r| row_abs(r) > 0.0),
        "translation rows did not learn"
    );
    // TC-Depth started from that pose network (no steps): its pose tensors are the baseline's.
    let tc = dir.join("tc");
    let t = TrainOptions {
        init_pose: Some(md2.join("weights_0")),
        ..options(&data, &tc, ModelKind::TcDepth, 0)
    };
    train(&t, false).expect("tcdepth");
    let mut tc_nets = Networks::build(&t.network_spec());
    checkpoint::load(&tc.join("checkpoint.safetensors"), tc_nets.store_mut()).unwrap();
    for id in tc_nets.store().ids() {
        let name = tc_nets.store().name(id).to_string();
        if name.starts_with("pose") {
            let theirs = nets.store().get(nets.store().find(&name).unwrap());
            assert_eq!(tc_nets.store().get(id).data(), theirs.data(), "{name}");
        }
    }
    // A missing folder is an error naming it.
    let e = train(
        &TrainOptions {
            init_pose: Some(dir.join("nowhere")),
            ..options(&data, &dir.join("tc2"), ModelKind::TcDepth, 0)
        },
        false,
    )
    .unwrap_err()
    .to_string();
    assert!(e.contains("nowhere"), "{e}");
}

/// Every ablation switch of spec §8.3 trains two steps, is recorded in `options.json` and the
/// checkpoint, and `open_networks` rebuilds the graph it was trained with and predicts.
#[test]
fn every_ablation_switch_trains_reloads_and_predicts() {
    use tcdepth::geometry::PoseRotation;
    use tcdepth::infer::predict_disp_triplets;
    use tcdepth::loss::{GeometricMask, Switch};
    use tcdepth::model::{Attention, DrnArch};
    let dir = tmp("ablation");
    let data = drive(&dir, 8);
    let teacher = dir.join("teacher");
    train(&options(&data, &teacher, ModelKind::Monodepth2, 1), false).expect("teacher");
    let base = |name: &str| TrainOptions {
        teacher: Some(teacher.clone()),
        ..options(&data, &dir.join(name), ModelKind::TcDepth, 2)
    };
    let variants: Vec<(&str, TrainOptions)> = vec![
        (
            "attention-none",
            TrainOptions {
                attention: Attention::None,
                ..base("attention-none")
            },
        ),
        (
            "attention-spatial",
            TrainOptions {
                attention: Attention::Spatial,
                ..base("attention-spatial")
            },
        ),
        (
            "attention-temporal",
            TrainOptions {
                attention: Attention::Temporal,
                ..base("attention-temporal")
            },
        ),
        (
            "geometric-off",
            TrainOptions {
                geometric_loss: Switch::Off,
                ..base("geometric-off")
            },
        ),
        (
            "geometric-min",
            TrainOptions {
                geometric_mask: GeometricMask::Min,
                ..base("geometric-min")
            },
        ),
        (
            "motion-off",
            TrainOptions {
                motion_loss: Switch::Off,
                ..base("motion-off")
            },
        ),
        (
            "drn-d-54",
            TrainOptions {
                encoder: DrnArch::D54,
                ..base("drn-d-54")
            },
        ),
        (
            "pose-smooth",
            TrainOptions {
                pose_rotation: PoseRotation::Smooth,
                ..base("pose-smooth")
            },
        ),
    ];
    let image = tcdepth::Tensor::rand_uniform(&[1, 3, 3, 64, 192], 0.05, 0.95, 5);
    for (name, o) in variants {
        let s = train(&o, false).unwrap_or_else(|e| panic!("{name}: {e}"));
        assert_eq!(s.steps, 2, "{name}");
        let (nets, back) = open_networks(&o.out).unwrap_or_else(|e| panic!("{name}: {e}"));
        // The run records its camera (synth: KITTI's normalised K) next to the given options.
        assert_eq!(
            back.intrinsics,
            Some(tcdepth::camera::KITTI_NORMALISED),
            "{name}"
        );
        let back = TrainOptions {
            intrinsics: None,
            ..back
        };
        assert_eq!(back, o, "{name}: recorded options");
        let json: TrainOptions =
            serde_json::from_str(&std::fs::read_to_string(o.out.join("options.json")).unwrap())
                .unwrap();
        assert_eq!(json.intrinsics, Some(tcdepth::camera::KITTI_NORMALISED));
        let json = TrainOptions {
            intrinsics: None,
            ..json
        };
        assert_eq!(json, o, "{name}: options.json");
        let comps = nets.components();
        let Networks::TcDepth { depth: tc, .. } = &nets else {
            panic!("{name}: not a TC-Depth network")
        };
        assert_eq!(
            comps.iter().any(|c| c == "ref_depth"),
            o.attention.spatial(),
            "{name}: {comps:?}"
        );
        assert_eq!(tc.ref_depth.is_some(), o.attention.spatial(), "{name}");
        assert_eq!(
            comps.iter().any(|c| c == "spa_temp"),
            o.attention != Attention::None,
            "{name}"
        );
        assert_eq!(
            comps.iter().any(|c| c == "teacher_encoder"),
            o.motion_loss == Switch::On,
            "{name}"
        );
        let d = predict_disp_triplets(&nets, &image).unwrap_or_else(|e| panic!("{name}: {e}"));
        assert_eq!(d.shape(), [1, 1, 64, 192], "{name}");
        assert!(
            d.data()
                .iter()
                .all(|v| v.is_finite() && *v > 0.0 && *v < 1.0),
            "{name}"
        );
        // The loss terms the switches leave out are not logged.
        let (cols, _) = tcdepth::train::log::read_log(&o.out.join("log.csv")).unwrap();
        let has = |p: &str| cols.iter().any(|c| c.starts_with(p));
        assert_eq!(
            has("geometric"),
            o.geometric_loss == Switch::On,
            "{name}: {cols:?}"
        );
        assert_eq!(
            has("consistency"),
            o.motion_loss == Switch::On,
            "{name}: {cols:?}"
        );
        assert_eq!(has("reference"), o.attention.spatial(), "{name}: {cols:?}");
    }
    // Resuming with a different switch is refused, naming it.
    let o = TrainOptions {
        attention: Attention::None,
        ..base("attention-none")
    };
    let e = train(
        &TrainOptions {
            max_steps: Some(3),
            attention: Attention::Temporal,
            ..o
        },
        true,
    )
    .unwrap_err()
    .to_string();
    assert!(e.contains("--attention"), "{e}");
    // The baseline refuses TC-Depth-only switches.
    let e = train(
        &TrainOptions {
            geometric_loss: Switch::Off,
            ..options(&data, &dir.join("md2-bad"), ModelKind::Monodepth2, 1)
        },
        false,
    )
    .unwrap_err()
    .to_string();
    assert!(e.contains("--geometric-loss off"), "{e}");
}

/// With the smooth rotation the zero-started pose decoder's rotation rows receive a gradient in
/// the very first step (with the reference's they stay exactly zero, see
/// `init_pose_and_pose_init_scale_set_the_starting_pose_network`).
#[test]
fn smooth_rotation_gives_the_zero_start_a_rotation_gradient() {
    let dir = tmp("smoothpose");
    let data = drive(&dir, 8);
    let out = dir.join("md2");
    let o = TrainOptions {
        pose_init_scale: 0.0,
        pose_rotation: tcdepth::geometry::PoseRotation::Smooth,
        ..options(&data, &out, ModelKind::Monodepth2, 1)
    };
    train(&o, false).expect("baseline");
    let (nets, _) = open_networks(&out).unwrap();
    let w = nets
        .store()
        .get(nets.store().find("pose/net.3.weight").unwrap());
    let per_row = w.numel() / 12;
    let row_abs = |r: usize| -> f32 {
        w.data()[r * per_row..(r + 1) * per_row]
            .iter()
            .map(|v| v.abs())
            .sum()
    };
    assert!(
        (0..3).all(|r| row_abs(r) > 0.0),
        "rotation rows stayed zero"
    );
}

/// A folder data set (`images/`, `intrinsics.txt`, `depth/`) of `n` textured frames of
/// `w × h` pixels whose camera is not KITTI's.
fn own_video(dir: &Path, n: usize, (w, h): (u32, u32), k: &str) -> PathBuf {
    let root = dir.join("video");
    std::fs::create_dir_all(root.join("images")).unwrap();
    std::fs::create_dir_all(root.join("depth")).unwrap();
    for i in 0..n {
        let img = image::RgbImage::from_fn(w, h, |x, y| {
            let u = x as f32 + 2.0 * i as f32;
            let v = y as f32;
            let a = (0.5 + 0.5 * (u * 0.31).sin() * (v * 0.23).cos()) * 255.0;
            image::Rgb([a as u8, (255.0 - a) as u8, ((u + v) * 3.0) as u8])
        });
        // Names as a phone export makes them: 1-based, not the frame index.
        img.save(root.join(format!("images/Image_{:04}.png", i + 1)))
            .unwrap();
        let depth = tcdepth::Tensor::from_vec(
            &[h as usize, w as usize],
            (0..h * w).map(|p| 4.0 + (p / w) as f32 * 0.05).collect(),
        );
        tcdepth::data::depth_png::write_depth_png(
            &root.join(format!("depth/Image_{:04}.png", i + 1)),
            &depth,
            256.0,
        )
        .unwrap();
    }
    std::fs::write(root.join("intrinsics.txt"), k).unwrap();
    root
}

#[test]
fn a_folder_trains_with_its_own_intrinsics_and_records_them() {
    use tcdepth::camera::Intrinsics;
    use tcdepth::data::pipeline::{LoaderOptions, make_batch};
    use tcdepth::data::{Dataset, DatasetKind, FolderDataset};
    let dir = tmp("folder_k");
    // 144×96 frames, fx/W = 0.83, fy/H = 1.04: far from KITTI's 0.58 / 1.92.
    let data = own_video(&dir, 12, (144, 96), "# a phone\n120 100 70 50\n");
    let out = dir.join("run");
    let opts = TrainOptions {
        dataset: DatasetKind::Folder,
        height: 64,
        width: 96,
        validate: true,
        ..options(&data, &out, ModelKind::TcDepth, 2)
    };
    let s = train(&opts, false).expect("train on a folder");
    assert_eq!(s.steps, 2);
    // The K the loss sees at the 96×64 training size: row 0 × 96/144, row 1 × 64/96.
    let expected = Intrinsics {
        fx: 80.0,
        fy: 100.0 * 64.0 / 96.0,
        cx: 70.0 * 96.0 / 144.0,
        cy: 50.0 * 64.0 / 96.0,
    };
    let ds = FolderDataset::open(&data, false).unwrap();
    let lopts = LoaderOptions {
        height: 64,
        width: 96,
        load_depth: false,
        ..LoaderOptions::eval()
    };
    let batch = make_batch(&ds, &[0], 0, &lopts, 0).unwrap();
    let k0 = batch.k[0].data();
    let got = [k0[0], k0[5], k0[2], k0[6]];
    let want = [expected.fx, expected.fy, expected.cx, expected.cy];
    for (g, w) in got.iter().zip(want) {
        assert!(
            (*g as f64 - w).abs() < 1e-4,
            "loss K {got:?}, expected {want:?}"
        );
    }
    // Scale 3 (12×8): the same normalised K times the smaller size.
    let k3 = batch.k[3].data();
    assert!((k3[0] as f64 - 10.0).abs() < 1e-5, "{}", k3[0]);
    // The checkpoint and options.json record that camera, normalised.
    let recorded = checkpoint::read_options(&s.checkpoint)
        .unwrap()
        .intrinsics
        .expect("the checkpoint records the camera");
    // Scaled back with the f32 rounding of camera::Intrinsics::from_normalised.
    let px = Intrinsics::from_normalised(&recorded, 96, 64);
    for (g, w) in [px.fx, px.fy, px.cx, px.cy].iter().zip(want) {
        assert!(
            (g - w).abs() < 1e-4,
            "recorded {px:?}, expected {expected:?}"
        );
    }
    let json: TrainOptions =
        serde_json::from_str(&std::fs::read_to_string(out.join("options.json")).unwrap()).unwrap();
    assert_eq!(json.intrinsics, Some(recorded));
    // Ten samples: the 10th validates, against depth/, although the run stopped mid-epoch.
    assert_eq!(ds.len(), 10);
    assert_eq!(s.validation.len(), 1, "{:?}", s.validation);
    assert!(s.validation[0].1.mean.abs_rel.is_finite());
    assert!(out.join("weights_0").is_dir());
}

#[test]
fn per_epoch_weights_are_thinned_and_pruned() {
    let dir = tmp("keep");
    let data = drive(&dir, 8);
    let out = dir.join("run");
    let o = TrainOptions {
        epochs: 5,
        max_steps: None,
        batch_size: 5,
        save_every: 2,
        keep_epochs: 2,
        ..options(&data, &out, ModelKind::Monodepth2, 100)
    };
    let s = train(&o, false).unwrap();
    assert_eq!(s.steps, 5);
    let mut kept: Vec<String> = std::fs::read_dir(&out)
        .unwrap()
        .filter_map(|e| e.ok())
        .map(|e| e.file_name().to_string_lossy().into_owned())
        .filter(|n| n.starts_with("weights_"))
        .collect();
    kept.sort();
    // Epochs 1 and 3 (every 2nd) and the last, 4; the newest two stay.
    assert_eq!(kept, ["weights_3", "weights_4"]);
}
