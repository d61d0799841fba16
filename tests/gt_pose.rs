//! Training with the data set's camera poses (`--pose-source ground-truth`) on the KITTI-odometry
//! copy of a synthetic drive: the relative pose convention (T_{0→f} = P_f⁻¹·P_0, mirrored for
//! flipped samples) against the drive's known motion and against the photometric error, and a
//! two-step run that reloads and predicts.

use crate::scratch;
use scratch::Scratch;

use std::path::{Path, PathBuf};

use nalgebra::{Matrix4, Vector4};
use tcdepth::Tape;
use tcdepth::camera::matrix_to_tensor;
use tcdepth::data::pipeline::{Sample, make_batch};
use tcdepth::data::synth::{SynthOptions, generate};
use tcdepth::data::{DatasetKind, LoaderOptions, open_dataset};
use tcdepth::geometry::{Padding, warp};
use tcdepth::infer::{Networks, predict_disp};
use tcdepth::loss::photometric::photometric_error;
use tcdepth::tensor::Tensor;
use tcdepth::train::open_networks;
use tcdepth::train::{ModelKind, PoseSource, TrainOptions, checkpoint, train};

const SPEED: f64 = 0.8;
const W: usize = 192;
const H: usize = 64;

fn tmp(name: &str) -> Scratch {
    Scratch::new(&format!("gtpose_{name}"))
}

/// A straight-ish synthetic drive rendered at the training size (so the ground-truth depth PNGs
/// need no resizing).
fn drive(dir: &Path, frames: usize) -> PathBuf {
    let out = dir.join("synth");
    generate(&SynthOptions {
        out: out.clone(),
        width: W,
        height: H,
        frames,
        seed: 5,
        speed: SPEED,
        moving_cars: 0,
        lidar_azimuths: 200,
        supersample: 1,
        ..SynthOptions::default()
    })
    .expect("synth");
    out
}

fn loader(augment: bool, seed: u64, batch_size: usize) -> LoaderOptions {
    LoaderOptions {
        height: H,
        width: W,
        batch_size,
        augment,
        shuffle: false,
        ..LoaderOptions::train(seed)
    }
}

fn rotation_angle(t: &Matrix4<f64>) -> f64 {
    let tr = t[(0, 0)] + t[(1, 1)] + t[(2, 2)];
    ((tr - 1.0) / 2.0).clamp(-1.0, 1.0).acos()
}

#[test]
fn ground_truth_relative_pose_is_the_drives_forward_motion_and_flip_mirrors_it() {
    let dir = tmp("motion");
    let data = drive(&dir, 8);
    let ds = open_dataset(DatasetKind::KittiOdom, &data.join("odometry"), None).unwrap();
    let order: Vec<usize> = (0..ds.len()).collect();
    let batch = make_batch(ds.as_ref(), &order, 0, &loader(false, 0, ds.len()), 0).unwrap();
    for smp in &batch.samples {
        let [to_prev, to_next] = smp.relative_poses().expect("odometry samples have poses");
        // The camera drives forward `SPEED` m per frame: a point ahead of camera 0 is SPEED
        // nearer to camera +1 and SPEED farther from camera −1; the drive turns only slightly.
        for (t, dz) in [(to_next, -SPEED), (to_prev, SPEED)] {
            let tr = t.fixed_view::<3, 1>(0, 3);
            assert!(
                (tr[2] - dz).abs() < 0.05 * SPEED && tr[0].abs() < 0.05 && tr[1].abs() < 0.05,
                "sample {}: translation {tr:?}, expected ≈ (0, 0, {dz})",
                smp.index
            );
            assert!(rotation_angle(&t) < 0.03, "sample {}: {t}", smp.index);
        }
        // The two motions of a constant-speed drive nearly undo each other.
        assert!(((to_prev * to_next) - Matrix4::identity()).abs().max() < 0.05);

        // Flipped: the same motion seen through mirrored images, F·T·F with F = diag(−1, 1, 1, 1).
        let mirrored = Sample {
            flipped: true,
            ..smp.clone()
        };
        let [m_prev, m_next] = mirrored.relative_poses().unwrap();
        let f = Matrix4::from_diagonal(&Vector4::new(-1.0, 1.0, 1.0, 1.0));
        for (t, m) in [(to_prev, m_prev), (to_next, m_next)] {
            assert!((m - f * t * f).abs().max() < 1e-12);
            assert_eq!(m[(0, 3)], -t[(0, 3)]);
            assert_eq!(m[(2, 3)], t[(2, 3)]);
            assert_eq!(m[(0, 1)], -t[(0, 1)]);
            assert_eq!(m[(1, 2)], t[(1, 2)]);
            // A point and its mirror image move consistently.
            let p = Vector4::new(1.5, -0.4, 7.0, 1.0);
            assert!((m * (f * p) - f * (t * p)).abs().max() < 1e-12);
        }
    }
}

/// Mean photometric error of the warps of sample `b` of a batch into its target with the given
/// T_{0→f} per source and the ground-truth depth (sky = 100 m).
fn warp_error(batch: &tcdepth::data::Batch, b: usize, depth: &Tensor, t: [Matrix4<f64>; 2]) -> f64 {
    let tape = Tape::no_grad();
    let pick = |x: &Tensor| x.slice(0, b, b + 1);
    let color = pick(&batch.color[0]);
    let view = |v: usize| color.slice(1, v, v + 1).into_reshape(&[1, 3, H, W]);
    let target = tape.constant(view(0));
    let d = tape.constant(
        depth
            .map(|z| if z > 0.0 { z } else { 100.0 })
            .into_reshape(&[1, 1, H, W]),
    );
    let k = tape.constant(pick(&batch.k[0]));
    let inv_k = tape.constant(pick(&batch.inv_k[0]));
    let mut total = 0.0;
    for (f, t) in t.iter().enumerate() {
        let src = tape.constant(view(f + 1));
        let pred = warp(
            src,
            d,
            k,
            inv_k,
            tape.constant(matrix_to_tensor(t, 1)),
            Padding::Border,
            true,
        );
        total += photometric_error(pred, target).mean().item() as f64;
    }
    total / 2.0
}

#[test]
fn ground_truth_poses_and_depth_explain_the_images_better_than_identity() {
    let dir = tmp("photo");
    let data = drive(&dir, 10);
    let ds = open_dataset(DatasetKind::KittiOdom, &data.join("odometry"), None).unwrap();
    let order: Vec<usize> = (0..ds.len()).collect();
    // Augmented: some samples are flipped, and their mirrored poses must fit mirrored images.
    let batch = make_batch(ds.as_ref(), &order, 0, &loader(true, 3, ds.len()), 0).unwrap();
    let flips: Vec<bool> = batch.samples.iter().map(|s| s.flipped).collect();
    assert!(
        flips.contains(&true) && flips.contains(&false),
        "the test needs flipped and unflipped samples: {flips:?}"
    );
    for (b, smp) in batch.samples.iter().enumerate() {
        let frame = smp.index + 1; // odometry samples start at frame 1
        let png = data.join(format!(
            "2011_09_26/2011_09_26_drive_0001_sync/proj_depth/groundtruth/image_02/{frame:010}.png"
        ));
        let mut depth = tcdepth::data::depth_png::read_depth_png(&png, 256.0).unwrap();
        if smp.flipped {
            depth = depth.flip_last_axis();
        }
        let gt = smp.relative_poses().unwrap();
        let e_gt = warp_error(&batch, b, &depth, gt);
        let e_id = warp_error(&batch, b, &depth, [Matrix4::identity(); 2]);
        // The other direction (T_{f→0}) and the unmirrored pose of a flipped sample are wrong.
        let inverse = gt.map(|t| t.try_inverse().unwrap());
        let e_inv = warp_error(&batch, b, &depth, inverse);
        assert!(
            e_gt < 0.8 * e_id && e_gt < 0.8 * e_inv,
            "sample {b} (flipped {}): photometric error with ground-truth poses {e_gt:.4}, identity {e_id:.4}, inverted {e_inv:.4}",
            smp.flipped
        );
        if smp.flipped {
            let unmirrored = Sample {
                flipped: false,
                ..smp.clone()
            }
            .relative_poses()
            .unwrap();
            let e_un = warp_error(&batch, b, &depth, unmirrored);
            assert!(
                e_gt < e_un,
                "flipped sample {b}: mirrored {e_gt:.4}, unmirrored {e_un:.4}"
            );
        }
    }
}

fn gt_options(data: &Path, out: &Path) -> TrainOptions {
    TrainOptions {
        model: ModelKind::TcDepth,
        dataset: DatasetKind::KittiOdom,
        pose_source: PoseSource::GroundTruth,
        data: data.to_path_buf(),
        out: out.to_path_buf(),
        height: H,
        width: W,
        batch_size: 2,
        epochs: 3,
        max_steps: Some(2),
        learning_rate: 1e-3,
        width_multiplier: 0.25,
        augment: true,
        progress: false,
        checkpoint_every: 1000,
        ..TrainOptions::default()
    }
}

#[test]
fn two_steps_on_an_odometry_folder_with_ground_truth_poses_then_predict() {
    let dir = tmp("train");
    let data = drive(&dir, 14);
    let odom = data.join("odometry");
    let out = dir.join("run");
    let opts = gt_options(&odom, &out);
    let s = train(&opts, false).expect("train with ground-truth poses");
    assert_eq!(s.steps, 2);
    assert!(s.last_loss.is_some_and(f32::is_finite));

    let json: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("options.json")).unwrap()).unwrap();
    assert_eq!(json["dataset"], "kitti-odom");
    assert_eq!(json["pose_source"], "ground-truth");

    // The pose network is frozen: its tensors are those of a fresh build; the depth network moved.
    let (nets, back) = open_networks(&out).expect("reload");
    assert_eq!(back.pose_source, PoseSource::GroundTruth);
    assert_eq!(back.dataset, DatasetKind::KittiOdom);
    let fresh = Networks::build(&opts.network_spec());
    let (mut pose_same, mut depth_moved) = (0, 0);
    for id in nets.store().ids() {
        let name = nets.store().name(id);
        let same = nets.store().get(id) == fresh.store().get(fresh.store().find(name).unwrap());
        if name.starts_with("pose") {
            assert!(same, "frozen pose tensor {name} changed");
            pose_same += 1;
        } else if name.starts_with("depth/") && !same {
            depth_moved += 1;
        }
    }
    assert!(
        pose_same > 0 && depth_moved > 0,
        "{pose_same} pose, {depth_moved} depth"
    );

    // Predict on a validation sample (every 10th sample goes to validation).
    let ds = open_dataset(DatasetKind::KittiOdom, &odom, None).unwrap();
    let order: Vec<usize> = (0..ds.len()).collect();
    let batch = make_batch(
        ds.as_ref(),
        &order,
        9,
        &LoaderOptions {
            height: H,
            width: W,
            ..LoaderOptions::eval()
        },
        0,
    )
    .unwrap();
    let disp = predict_disp(&nets, &batch).unwrap();
    assert_eq!(disp.shape(), &[1, 1, H, W]);
    assert!(
        disp.data()
            .iter()
            .all(|v| v.is_finite() && *v > 0.0 && *v < 1.0)
    );

    // Resuming with the other pose source is refused.
    let e = train(
        &TrainOptions {
            pose_source: PoseSource::Network,
            max_steps: Some(3),
            ..opts.clone()
        },
        true,
    )
    .unwrap_err()
    .to_string();
    assert!(e.contains("--pose-source ground-truth"), "{e}");
    assert!(checkpoint::resolve(&out).is_ok());
}

#[test]
fn ground_truth_poses_need_a_data_set_with_poses() {
    let dir = tmp("nopose");
    let data = drive(&dir, 8);
    // KITTI raw items carry no poses.
    let e = train(
        &TrainOptions {
            dataset: DatasetKind::KittiRaw,
            ..gt_options(&data, &dir.join("raw"))
        },
        false,
    )
    .unwrap_err()
    .to_string();
    assert!(
        e.contains("--pose-source ground-truth")
            && e.contains("no camera poses")
            && e.contains("kitti-raw"),
        "{e}"
    );
    // Split files are a kitti-raw notion.
    let e = train(
        &TrainOptions {
            split_dir: Some(dir.join("splits")),
            ..gt_options(&data.join("odometry"), &dir.join("odom"))
        },
        false,
    )
    .unwrap_err()
    .to_string();
    assert!(e.contains("--split-dir") && e.contains("kitti-odom"), "{e}");
}
