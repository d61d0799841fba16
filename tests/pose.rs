//! A pose network started at exactly the identity (output layer zeroed, `--pose-init-scale 0`)
//! learns to turn with the smooth axis-angle rotation and never turns with the reference's.
//!
//! The pose network alone is trained on a synthetic drive with real turns (`synth --curvature`),
//! with the rendered depth standing in for the depth network, by the photometric error of the two
//! source frames warped into the target (§5.2–5.3) — so what it learns is the rotation's gradient
//! path, not a depth network's quality. The check is on the drive it trained on.

use crate::scratch;
use scratch::Scratch;

use nalgebra::Matrix4;
use tcdepth::autograd::Tape;
use tcdepth::data::Dataset;
use tcdepth::data::KittiRaw;
use tcdepth::data::depth_png::{KITTI_DEPTH_SCALE, read_depth_png};
use tcdepth::data::pipeline::{Batch, LoaderOptions, make_batch};
use tcdepth::data::poses::read_kitti_poses;
use tcdepth::data::synth::{SynthOptions, generate};
use tcdepth::geometry::{
    Padding, PoseRotation, backproject, project, tensor_to_matrix, transformation_from_parameters,
};
use tcdepth::loss::photometric_error;
use tcdepth::model::{ModelConfig, PoseNet};
use tcdepth::nn::optim::{Adam, AdamConfig};
use tcdepth::nn::{BnMode, Ctx, ParamStore};
use tcdepth::tensor::Tensor;

const H: usize = 64;
const W: usize = 192;

struct Drive {
    /// `[N, 3 views, 3, H, W]`.
    color: Tensor,
    /// `[N, 1, H, W]`, sky at 1000 m.
    depth: Tensor,
    k: Tensor,
    inv_k: Tensor,
    /// True yaw of T_{0→+1} per sample (radians).
    yaw: Vec<f64>,
}

/// Rotation angle about the camera's y axis (down): R ≈ Ry(φ) = [[c, 0, s], [0, 1, 0], [−s, 0, c]].
fn yaw_of(m: &Matrix4<f64>) -> f64 {
    m[(0, 2)].atan2(m[(2, 2)])
}

fn drive() -> Drive {
    let scratch = Scratch::new("pose");
    let root = scratch.join("synth");
    generate(&SynthOptions {
        out: root.clone(),
        width: W,
        height: H,
        frames: 14,
        drives: 3,
        seed: 4,
        moving_cars: 0,
        lidar_azimuths: 200,
        curvature: 6.0,
        ..SynthOptions::default()
    })
    .expect("synth");
    let mut batches: Vec<Batch> = Vec::new();
    let mut depth: Vec<Tensor> = Vec::new();
    let mut yaw: Vec<f64> = Vec::new();
    for split in ["train_files.txt", "val_files.txt", "test_files.txt"] {
        let file = root.join("splits/synth").join(split);
        if !file.exists() {
            continue;
        }
        let ds = KittiRaw::open(&root, &file).expect("split");
        let lo = LoaderOptions {
            height: H,
            width: W,
            ..LoaderOptions::eval()
        };
        let order: Vec<usize> = (0..ds.len()).collect();
        for i in 0..order.len() {
            batches.push(make_batch(&ds, &order, i, &lo, 0).expect("sample"));
            let item = ds.item(i).expect("item");
            // The dense rendered z-depth (the loader's ground truth is the sparse LiDAR).
            let f = &item.frames[0];
            let png = f
                .parent()
                .unwrap()
                .parent()
                .unwrap()
                .parent()
                .unwrap()
                .join("proj_depth/groundtruth/image_02")
                .join(f.file_name().unwrap());
            let d = read_depth_png(&png, KITTI_DEPTH_SCALE).expect("dense depth");
            assert_eq!(d.numel(), H * W, "depth at the training size");
            depth.push(Tensor::from_vec(
                &[1, 1, H, W],
                d.data()
                    .iter()
                    .map(|&z| if z > 0.0 { z } else { 1000.0 })
                    .collect(),
            ));
            // Camera-to-world P of the odometry view (camera 0, rigidly beside camera 2, so the
            // same relative rotation): T_{0→+1} = P₊₁⁻¹ · P₀.
            let drive_dir = f.parent().unwrap().parent().unwrap().parent().unwrap();
            let dname = drive_dir.file_name().unwrap().to_str().unwrap();
            let d: usize = dname
                .trim_end_matches("_sync")
                .rsplit('_')
                .next()
                .unwrap()
                .parse()
                .unwrap();
            let poses =
                read_kitti_poses(&root.join(format!("odometry/poses/{:02}.txt", d - 1))).unwrap();
            let index = |p: &std::path::Path| -> usize {
                p.file_stem().unwrap().to_str().unwrap().parse().unwrap()
            };
            let (p0, p1) = (poses[index(&item.frames[0])], poses[index(&item.frames[2])]);
            yaw.push(yaw_of(&(p1.try_inverse().expect("rigid") * p0)));
        }
    }
    let color = Tensor::concat(&batches.iter().map(|b| &b.color[0]).collect::<Vec<_>>(), 0);
    let depth = Tensor::concat(&depth.iter().collect::<Vec<_>>(), 0);
    let k = Tensor::concat(&batches.iter().map(|b| &b.k[0]).collect::<Vec<_>>(), 0);
    let inv_k = Tensor::concat(&batches.iter().map(|b| &b.inv_k[0]).collect::<Vec<_>>(), 0);
    Drive {
        color,
        depth,
        k,
        inv_k,
        yaw,
    }
}

/// Rows `idx` of `t` along axis 0.
fn rows(t: &Tensor, idx: &[usize]) -> Tensor {
    t.index_select(0, idx)
}

fn view(t: &Tensor, v: usize) -> Tensor {
    let s = t.shape();
    t.slice(1, v, v + 1).into_reshape(&[s[0], s[2], s[3], s[4]])
}

/// Trains the zero-started pose network for `steps` and returns the predicted yaw of T_{0→+1}
/// for every sample.
fn train_pose(d: &Drive, rotation: PoseRotation, steps: usize) -> Vec<f64> {
    let mut store = ParamStore::new();
    let net = PoseNet::new(
        &mut store,
        &ModelConfig {
            width: 0.25,
            seed: 1,
        },
    );
    for n in ["pose/net.3.weight", "pose/net.3.bias"] {
        let id = store.find(n).expect("pose output layer");
        *store.get_mut(id) = Tensor::zeros(store.get(id).shape());
    }
    let mut adam = Adam::new(AdamConfig {
        lr: 2e-3,
        ..AdamConfig::default()
    });
    let n = d.yaw.len();
    let batch = 4;
    for step in 0..steps {
        let idx: Vec<usize> = (0..batch).map(|i| (step * batch + i * 5) % n).collect();
        let color = rows(&d.color, &idx);
        let frames: Vec<Tensor> = (0..3).map(|v| view(&color, v)).collect();
        let tape = Tape::new();
        let ctx = Ctx::new(&tape, &store, BnMode::Train);
        let k = tape.constant(rows(&d.k, &idx));
        let points = backproject(
            tape.constant(rows(&d.depth, &idx)),
            tape.constant(rows(&d.inv_k, &idx)),
        );
        let target = tape.constant(frames[0].clone());
        let mut loss = None;
        // As the trainer: (I₋₁, I₀) predicts T₋₁→₀ (inverted for T₀→₋₁), (I₀, I₊₁) T₀→₊₁.
        for (a, b, src, inverted) in [(1, 0, 1, true), (0, 2, 2, false)] {
            let pair = tape.constant(Tensor::concat(&[&frames[a], &frames[b]], 1));
            let out = net.forward(&ctx, pair);
            let aa = out.axisangle.slice(1, 0, 1).reshape(&[batch, 1, 3]);
            let tr = out.translation.slice(1, 0, 1).reshape(&[batch, 1, 3]);
            let t = transformation_from_parameters(aa, tr, inverted, rotation);
            let grid = project(points, k, t, H, W);
            let warped =
                tape.constant(frames[src].clone())
                    .grid_sample(grid, Padding::Border, true);
            let e = photometric_error(warped, target).mean();
            loss = Some(match loss {
                Some(l) => l + e,
                None => e,
            });
        }
        let grads = tape.backward(loss.expect("two sources"));
        let updates = ctx.into_updates();
        adam.step(&mut store, &grads)
            .expect("every pose tensor has a gradient");
        updates.apply(&mut store);
    }
    // Prediction with the running statistics, as `predict_pose`.
    let tape = Tape::no_grad();
    let ctx = Ctx::new(&tape, &store, BnMode::Eval);
    let pair = Tensor::concat(&[&view(&d.color, 0), &view(&d.color, 2)], 1);
    let out = net.forward(&ctx, tape.constant(pair));
    let aa = out.axisangle.slice(1, 0, 1).reshape(&[n, 1, 3]);
    let tr = out.translation.slice(1, 0, 1).reshape(&[n, 1, 3]);
    let t = transformation_from_parameters(aa, tr, false, rotation).to_tensor();
    (0..n).map(|i| yaw_of(&tensor_to_matrix(&t, i))).collect()
}

fn correlation(a: &[f64], b: &[f64]) -> f64 {
    let n = a.len() as f64;
    let (ma, mb) = (a.iter().sum::<f64>() / n, b.iter().sum::<f64>() / n);
    let cov: f64 = a.iter().zip(b).map(|(x, y)| (x - ma) * (y - mb)).sum();
    let va: f64 = a.iter().map(|x| (x - ma).powi(2)).sum();
    let vb: f64 = b.iter().map(|y| (y - mb).powi(2)).sum();
    cov / (va * vb).sqrt().max(1e-300)
}

#[test]
fn zero_started_pose_learns_yaw_only_with_the_smooth_rotation() {
    let d = drive();
    let truth = &d.yaw;
    let spread = truth.iter().fold(0.0f64, |m, y| m.max(y.abs()));
    assert!(
        spread > 0.01,
        "the drive does not turn enough to test yaw ({spread} rad)"
    );

    // The reference's rotation has no gradient at v = 0: the yaw stays exactly zero.
    let reference = train_pose(&d, PoseRotation::Reference, 4);
    assert!(
        reference.iter().all(|&y| y == 0.0),
        "reference rotation turned: {reference:?}"
    );

    let smooth = train_pose(&d, PoseRotation::Smooth, STEPS);
    let r = correlation(&smooth, truth);
    let mae = smooth
        .iter()
        .zip(truth)
        .map(|(p, t)| (p - t).abs())
        .sum::<f64>()
        / truth.len() as f64;
    let mean_abs = truth.iter().map(|t| t.abs()).sum::<f64>() / truth.len() as f64;
    let bias = smooth.iter().zip(truth).map(|(p, t)| p - t).sum::<f64>() / truth.len() as f64;
    eprintln!(
        "yaw of T(0→+1) over {} samples: correlation {r:.3}, mean abs error {:.3}° (bias {:.3}°; \
         a zero prediction's error is {:.3}°)",
        truth.len(),
        mae.to_degrees(),
        bias.to_degrees(),
        mean_abs.to_degrees()
    );
    // Measured: correlation 0.907; mean abs error 1.15°, nearly all of it a constant bias of
    // about −1.1° that this short run leaves (the correlation is what shows the yaw is learnt).
    assert!(r > 0.7, "correlation {r:.3}");
}

/// Optimiser steps of the smooth run (batch 4, lr 2e-3).
const STEPS: usize = 100;
