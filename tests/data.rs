//! Data layer: loaders on `tcdepth synth` output, LiDAR ground truth against the rendered dense
//! depth, format round trips, bad inputs, and the real fixtures in tests/data/ (ViSP Castle as a
//! folder data set, KITTI odometry sequence 00 poses).

use crate::scratch;
use scratch::Scratch;

use std::path::{Path, PathBuf};
use std::sync::{Arc, OnceLock};

use nalgebra::{Matrix4, Vector4};
use tcdepth::Tensor;
use tcdepth::camera::{Intrinsics, KITTI_NORMALISED};
use tcdepth::data::depth_png::{KITTI_DEPTH_SCALE, read_depth_png};
use tcdepth::data::gt::{eigen_gt_depths, export_gt, read_gt_depths};
use tcdepth::data::pipeline::{DataShard, EpochLoader, LoaderOptions};
use tcdepth::data::poses::{read_kitti_poses, relative_pose};
use tcdepth::data::split::{Side, read_split};
use tcdepth::data::synth::{SynthOptions, drive_folder, generate, synth_intrinsics};
use tcdepth::data::velodyne::{DepthMapOptions, DuplicateIndex};
use tcdepth::data::{Dataset, FolderDataset, KittiOdom, KittiRaw};

const W: usize = 160;
const H: usize = 48;
const FRAMES: usize = 24;

fn tmp(name: &str) -> Scratch {
    Scratch::new(&format!("data_{name}"))
}

fn fixtures() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/data")
}

/// One small synthetic drive shared by the tests.
fn synth() -> &'static Path {
    static ROOT: OnceLock<PathBuf> = OnceLock::new();
    ROOT.get_or_init(|| {
        let out = scratch::per_process("data_synth");
        let opts = SynthOptions {
            out: out.clone(),
            width: W,
            height: H,
            frames: FRAMES,
            seed: 7,
            lidar_azimuths: 1500,
            ..SynthOptions::default()
        };
        let s = generate(&opts).unwrap();
        assert_eq!(s.drives.len(), 1);
        out
    })
}

/// Warps target depth into the source camera with `t` (target → source) and compares it with the
/// source depth at the nearest pixel: returns (median relative error, number of pairs).
fn warp_agreement(
    dt: &Tensor,
    ds: &Tensor,
    k: &Intrinsics,
    t: &Matrix4<f64>,
    skip: Option<(&Tensor, &Tensor)>,
) -> (f64, usize) {
    let (h, w) = (dt.shape()[0], dt.shape()[1]);
    let mut errs = Vec::new();
    for v in 0..h {
        for u in 0..w {
            let d = dt.at(&[v, u]) as f64;
            if d <= 0.0 {
                continue;
            }
            if skip.is_some_and(|(mt, _)| mt.at(&[v, u]) > 0.0) {
                continue;
            }
            let x = Vector4::new(
                d * (u as f64 - k.cx) / k.fx,
                d * (v as f64 - k.cy) / k.fy,
                d,
                1.0,
            );
            let y = t * x;
            if y.z <= 0.1 {
                continue;
            }
            let us = (k.fx * y.x / y.z + k.cx).round();
            let vs = (k.fy * y.y / y.z + k.cy).round();
            if us < 0.0 || vs < 0.0 || us >= w as f64 || vs >= h as f64 {
                continue;
            }
            let (us, vs) = (us as usize, vs as usize);
            if skip.is_some_and(|(_, ms)| ms.at(&[vs, us]) > 0.0) {
                continue;
            }
            let s = ds.at(&[vs, us]) as f64;
            if s > 0.0 {
                errs.push((y.z - s).abs() / s);
            }
        }
    }
    errs.sort_by(|a, b| a.partial_cmp(b).unwrap());
    (errs[errs.len() / 2], errs.len())
}

// ------------------------------------------------------------------------------- KITTI raw

#[test]
fn synth_kitti_raw_loads_with_triplets_and_intrinsics() {
    let root = synth();
    let split = root.join("splits/synth/train_files.txt");
    let ds = KittiRaw::open(root, &split).unwrap();
    let entries = read_split(&split).unwrap();
    assert_eq!(ds.len(), entries.len());
    assert!(ds.len() >= FRAMES / 2);
    let it = ds.item(0).unwrap();
    let f = entries[0].frame;
    let name = |p: &Path| {
        p.file_stem()
            .unwrap()
            .to_str()
            .unwrap()
            .parse::<usize>()
            .unwrap()
    };
    assert_eq!(
        it.frames.iter().map(|p| name(p)).collect::<Vec<_>>(),
        vec![f, f - 1, f + 1],
        "view order [0, -1, +1]"
    );
    assert!(it.frames[0].to_str().unwrap().contains("image_02/data"));
    assert_eq!(it.intrinsics, KITTI_NORMALISED);
    assert!(it.depth.is_some(), "velodyne exists");
    // Calibrated intrinsics of the synthetic rig equal the default normalised K (to the f32
    // rounding of its pixel K, camera::Intrinsics::from_normalised): the calibration's 1-based
    // principal point (cx + 1) is read back 0-based.
    let dsc = KittiRaw::open(root, &split)
        .unwrap()
        .with_calib_intrinsics()
        .unwrap();
    let kc = dsc.item(0).unwrap().intrinsics;
    assert!((kc.fx - 0.58).abs() < 1e-7 && (kc.fy - 1.92).abs() < 1e-7);
    assert!(
        (kc.cx - 0.5).abs() < 1e-9 && (kc.cy - 0.5).abs() < 1e-9,
        "{kc:?}"
    );
}

#[test]
fn drive_boundaries_use_the_centre_frame() {
    let root = synth();
    let dir = tmp("boundary");
    let split = dir.join("s.txt");
    let folder = drive_folder(1);
    std::fs::write(&split, format!("{folder} 0 l\n{folder} {} l\n", FRAMES - 1)).unwrap();
    let ds = KittiRaw::open(root, &split).unwrap();
    let a = ds.triplet_paths(0);
    assert_eq!(a[1], a[0], "frame −1 of frame 0 is the centre");
    assert_ne!(a[2], a[0]);
    let b = ds.triplet_paths(1);
    assert_eq!(b[2], b[0], "frame +1 of the last frame is the centre");
}

#[test]
fn lidar_gt_agrees_with_rendered_dense_depth() {
    let root = synth();
    let split = root.join("splits/synth/test_files.txt");
    let entries = read_split(&split).unwrap();
    let z = DepthMapOptions {
        cam: 2,
        vel_depth: false,
        duplicates: DuplicateIndex::Monodepth2,
    };
    let maps = eigen_gt_depths(root, &split, &z).unwrap();
    assert_eq!(maps.len(), entries.len());
    for (e, gt) in entries.iter().zip(&maps) {
        assert_eq!(gt.shape(), &[H, W]);
        let dense = read_depth_png(
            &root.join(&e.folder).join(format!(
                "proj_depth/groundtruth/image_02/{:010}.png",
                e.frame
            )),
            KITTI_DEPTH_SCALE,
        )
        .unwrap();
        let mut rel: Vec<f64> = Vec::new();
        for (&g, &d) in gt.data().iter().zip(dense.data()) {
            if g > 0.0 && d > 0.0 {
                rel.push(((g - d).abs() / d) as f64);
            }
        }
        assert!(rel.len() > 200, "only {} LiDAR pixels", rel.len());
        rel.sort_by(|a, b| a.partial_cmp(b).unwrap());
        let med = rel[rel.len() / 2];
        let within = rel.iter().filter(|&&r| r < 0.05).count() as f64 / rel.len() as f64;
        assert!(med < 0.01, "median relative error {med}");
        assert!(within > 0.85, "only {within} within 5 %");
    }
}

#[test]
fn export_gt_writes_monodepth2_npz_that_reads_back() {
    let root = synth();
    let split = root.join("splits/synth/test_files.txt");
    let dir = tmp("gt");
    let out = dir.join("gt_depths.npz");
    let n = export_gt(root, &split, &out, &DepthMapOptions::eigen_gt()).unwrap();
    let back = read_gt_depths(&out).unwrap();
    assert_eq!(back.len(), n);
    let direct = eigen_gt_depths(root, &split, &DepthMapOptions::eigen_gt()).unwrap();
    assert_eq!(back, direct);
    // vel_depth: velodyne x = camera z + 0.27 m (the LiDAR sits 0.27 m behind camera 0).
    let z = DepthMapOptions {
        vel_depth: false,
        ..DepthMapOptions::eigen_gt()
    };
    let zmaps = eigen_gt_depths(root, &split, &z).unwrap();
    for (a, b) in back[0].data().iter().zip(zmaps[0].data()) {
        if *a > 0.0 && *b > 0.0 {
            assert!((a - b - 0.27).abs() < 1e-3, "{a} vs {b}");
        }
    }
}

#[test]
fn synth_is_deterministic_per_seed() {
    let mk = |name: &str, seed| {
        let out = tmp(name);
        generate(&SynthOptions {
            out: out.to_path_buf(),
            width: 32,
            height: 16,
            frames: 3,
            seed,
            lidar_azimuths: 100,
            ..SynthOptions::default()
        })
        .unwrap();
        let f = format!("{}/image_02/data/0000000001.png", drive_folder(1));
        let v = format!("{}/velodyne_points/data/0000000001.bin", drive_folder(1));
        (
            std::fs::read(out.join(&f)).unwrap(),
            std::fs::read(out.join(&v)).unwrap(),
        )
    };
    let a = mk("det_a", 3);
    let b = mk("det_b", 3);
    let c = mk("det_c", 4);
    assert_eq!(a, b);
    assert_ne!(a.0, c.0);
}

// ------------------------------------------------------------------------------- odometry

#[test]
fn synth_odometry_poses_are_consistent_with_depth() {
    let root = synth();
    let odo = KittiOdom::open(&root.join("odometry"), &["00"], Side::Left, false).unwrap();
    assert_eq!(odo.len(), FRAMES - 2);
    let seq = &odo.sequences[0];
    let poses = seq.poses.as_ref().unwrap();
    assert_eq!(poses.len(), FRAMES);
    assert!((poses[0] - Matrix4::identity()).abs().max() < 1e-9);
    // About 1 m per frame, mostly forward (+z).
    let t = relative_pose(&poses[5], &poses[6]);
    let step = (t[(0, 3)].powi(2) + t[(1, 3)].powi(2) + t[(2, 3)].powi(2)).sqrt();
    assert!((step - 1.0).abs() < 0.05, "{step}");
    assert!(
        t[(2, 3)] < -0.9,
        "target points are ~1 m closer in the next frame"
    );
    // Warping the dense depth of frame 8 with the colour-camera poses reproduces frame 9's depth
    // on static pixels.
    let k = synth_intrinsics(W, H);
    // calib.txt holds 13 significant digits.
    assert!((seq.k.fx - k.fx).abs() < 1e-9, "{} vs {}", seq.k.fx, k.fx);
    // The odometry calib.txt holds KITTI's 1-based principal point; the reader makes it 0-based,
    // the rendering camera's.
    assert!(
        (seq.k.cx - k.cx).abs() < 1e-9 && (seq.k.cy - k.cy).abs() < 1e-9,
        "{:?}",
        seq.k
    );
    // The odometry copy has the scans too (tcm --dataset kitti-odom reads them).
    let velo = root.join("odometry/sequences/00/velodyne/000003.bin");
    assert_eq!(
        std::fs::read(&velo).unwrap(),
        std::fs::read(
            root.join(drive_folder(1))
                .join("velodyne_points/data/0000000003.bin")
        )
        .unwrap()
    );
    let drive = root.join(drive_folder(1));
    let depth = |i: usize| {
        read_depth_png(
            &drive.join(format!("proj_depth/groundtruth/image_02/{i:010}.png")),
            256.0,
        )
        .unwrap()
    };
    let mask = |i: usize| {
        tcdepth::tensor::image_io::load_gray(
            &drive.join(format!("moving_mask/image_02/{i:010}.png")),
        )
        .unwrap()
        .reshape(&[H, W])
    };
    let tc = relative_pose(
        &seq.colour_camera_pose(8).unwrap(),
        &seq.colour_camera_pose(9).unwrap(),
    );
    let (med, n) = warp_agreement(&depth(8), &depth(9), &k, &tc, Some((&mask(8), &mask(9))));
    assert!(n > W * H / 3, "{n} pairs");
    assert!(med < 0.01, "median relative error {med}");
    // The item carries the three poses in view order.
    let it = odo.item(7).unwrap();
    assert_eq!(it.poses.unwrap()[0], seq.colour_camera_pose(8).unwrap());
    assert_eq!(it.poses.unwrap()[1], seq.colour_camera_pose(7).unwrap());
}

#[test]
fn kitti_odometry_00_gt_poses_parse_and_chain() {
    let p = read_kitti_poses(&fixtures().join("kitti-odometry-poses/KITTI_00_gt.txt")).unwrap();
    assert_eq!(p.len(), 4541);
    assert!((p[0] - Matrix4::identity()).abs().max() < 1e-6);
    let mut chained = p[0];
    let mut length = 0.0;
    for i in 0..p.len() - 1 {
        let r = p[i].fixed_view::<3, 3>(0, 0).into_owned();
        assert!(
            (r.transpose() * r - nalgebra::Matrix3::identity())
                .abs()
                .max()
                < 1e-5,
            "pose {i} not a rotation"
        );
        // T_{i+1 → i} = P_i⁻¹ P_{i+1}; chaining the relative motions rebuilds the trajectory.
        let rel = relative_pose(&p[i + 1], &p[i]);
        chained *= rel;
        length += rel.fixed_view::<3, 1>(0, 3).norm();
        let step = rel.fixed_view::<3, 1>(0, 3).norm();
        assert!(step < 2.5, "frame {i}: {step} m in 0.1 s");
    }
    let drift = (chained - p[p.len() - 1]).abs().max();
    assert!(
        drift < 1e-6,
        "chained relative poses drift {drift} from the last pose"
    );
    // Sequence 00 is about 3.7 km long.
    assert!(length > 3500.0 && length < 3900.0, "{length}");
}

// ------------------------------------------------------------------------------- own videos

#[test]
fn visp_castle_as_folder_dataset_with_poses_and_depth() {
    let dst = tmp("castle");
    let n = tcdepth::data::visp::visp_castle_to_folder(
        &fixtures().join("visp-castle-simu"),
        &dst,
        1,
        3,
    )
    .unwrap();
    assert_eq!(n, 3);
    let ds = FolderDataset::open(&dst, true).unwrap();
    assert_eq!(ds.len(), 3);
    assert_eq!(ds.size, (640, 480));
    assert_eq!((ds.k.fx, ds.k.cx, ds.k.cy), (700.0, 320.0, 240.0));
    let it = ds.item(1).unwrap();
    let poses = it.poses.unwrap();
    let d = |i: usize| ds.item(i).unwrap().depth.unwrap().load().unwrap();
    let (d1, d2) = (d(1), d(2));
    let valid = d1.data().iter().filter(|&&x| x > 0.0).count();
    assert!(valid > 640 * 480 / 10, "{valid} depth pixels");
    assert!(d1.data().iter().all(|&x| x == 0.0 || (x > 0.1 && x < 2.0)));
    // Frame 2 depth warped into frame 3 (T = P3⁻¹ P2) matches frame 3's depth.
    let t = relative_pose(&poses[0], &poses[2]);
    let (med, pairs) = warp_agreement(&d1, &d2, &ds.k, &t, None);
    assert!(pairs > 10_000, "{pairs}");
    assert!(med < 0.005, "median relative error {med}");
    // Training-size loading resizes with the intrinsics scaled.
    let opts = LoaderOptions {
        height: 96,
        width: 128,
        batch_size: 3,
        ..LoaderOptions::eval()
    };
    let b = EpochLoader::start(Arc::new(ds), opts, 0)
        .unwrap()
        .next()
        .unwrap()
        .unwrap();
    assert_eq!(b.color[0].shape(), &[3, 3, 3, 96, 128]);
    let k0 = b.k[0].data();
    assert!(
        (k0[0] - 700.0 * 128.0 / 640.0).abs() < 1e-4 && (k0[6] - 240.0 * 96.0 / 480.0).abs() < 1e-4
    );
    assert!(b.poses.is_some());
    assert_eq!(b.depth_gt[0].as_ref().unwrap().shape(), &[480, 640]);
}

// ------------------------------------------------------------------------------- pipeline

#[test]
fn pipeline_shards_together_are_the_global_batch() {
    let root = synth();
    let split = root.join("splits/synth/train_files.txt");
    let ds: Arc<dyn Dataset> = Arc::new(KittiRaw::open(root, &split).unwrap());
    let opts = |batch_size, shard| LoaderOptions {
        height: 48,
        width: 160,
        batch_size,
        shard,
        ..LoaderOptions::train(11)
    };
    let run = |o: LoaderOptions| -> Vec<tcdepth::data::Batch> {
        EpochLoader::start(ds.clone(), o, 1)
            .unwrap()
            .map(|b| b.unwrap())
            .collect()
    };
    let whole = run(opts(4, DataShard::WHOLE));
    let shards: Vec<_> = (0..2)
        .map(|index| run(opts(2, DataShard { index, count: 2 })))
        .collect();
    assert_eq!(shards[0].len(), whole.len());
    for (b, w) in whole.iter().enumerate() {
        let (x, y) = (&shards[0][b], &shards[1][b]);
        assert_eq!([&x.indices[..], &y.indices[..]].concat(), w.indices);
        let aug = Tensor::concat(&[&x.color_aug[0], &y.color_aug[0]], 0);
        assert_eq!(aug.data(), w.color_aug[0].data(), "batch {b}");
    }
}

#[test]
fn pipeline_batches_are_shaped_and_deterministic() {
    let root = synth();
    let split = root.join("splits/synth/train_files.txt");
    let ds: Arc<dyn Dataset> = Arc::new(KittiRaw::open(root, &split).unwrap());
    let opts = LoaderOptions {
        height: 48,
        width: 160,
        batch_size: 4,
        prefetch: 2,
        load_depth: true,
        ..LoaderOptions::train(11)
    };
    let run = || -> Vec<tcdepth::data::Batch> {
        EpochLoader::start(ds.clone(), opts.clone(), 1)
            .unwrap()
            .map(|b| b.unwrap())
            .collect()
    };
    let a = run();
    assert_eq!(a.len(), ds.len() / 4);
    let b0 = &a[0];
    for s in 0..4 {
        assert_eq!(b0.color[s].shape(), &[4, 3, 3, 48 >> s, 160 >> s]);
        assert_eq!(b0.color_aug[s].shape(), &[4, 3, 3, 48 >> s, 160 >> s]);
        assert_eq!(b0.k[s].shape(), &[4, 4, 4]);
    }
    let k = b0.k[0].data();
    assert!((k[0] - 0.58 * 160.0).abs() < 1e-4 && (k[2] - 80.0).abs() < 1e-4);
    let ik = b0.inv_k[3].data();
    assert!((ik[0] - 1.0 / (0.58 * 20.0)).abs() < 1e-6);
    assert!(
        b0.depth_gt
            .iter()
            .all(|d| d.as_ref().unwrap().shape() == [H, W])
    );
    let b = run();
    for (x, y) in a.iter().zip(&b) {
        assert_eq!(x.indices, y.indices);
        assert_eq!(x.color_aug[0].data(), y.color_aug[0].data());
    }
    // Augmentation happened somewhere (flip or jitter) but raw colour stays un-jittered.
    let any_flip = a.iter().flat_map(|b| &b.samples).any(|s| s.flipped);
    let any_jitter = a
        .iter()
        .flat_map(|b| &b.samples)
        .any(|s| s.color[0][0].max_abs_diff(&s.color_aug[0][0]) > 1e-3);
    assert!(any_flip && any_jitter);
}

// ------------------------------------------------------------------------------- bad input

#[test]
fn bad_inputs_name_file_line_and_value() {
    let root = synth();
    let dir = tmp("bad");
    let folder = drive_folder(1);
    // Split line pointing to a missing frame.
    let split = dir.join("split.txt");
    std::fs::write(&split, format!("{folder} 1 l\n{folder} 999 l\n")).unwrap();
    let e = KittiRaw::open(root, &split).unwrap_err().to_string();
    assert!(e.contains("split.txt:2") && e.contains("0000000999"), "{e}");
    // Malformed calibration value.
    let calib = dir.join("2011_09_26");
    std::fs::create_dir_all(&calib).unwrap();
    let c2c = std::fs::read_to_string(root.join("2011_09_26/calib_cam_to_cam.txt")).unwrap();
    let broken: String = c2c
        .lines()
        .map(|l| {
            if l.starts_with("P_rect_02:") {
                "P_rect_02: 1 2 3 abc 5 6 7 8 9 10 11 12".to_string()
            } else {
                l.to_string()
            }
        })
        .collect::<Vec<_>>()
        .join("\n");
    std::fs::write(calib.join("calib_cam_to_cam.txt"), broken).unwrap();
    std::fs::copy(
        root.join("2011_09_26/calib_velo_to_cam.txt"),
        calib.join("calib_velo_to_cam.txt"),
    )
    .unwrap();
    let e = tcdepth::data::calib::KittiRawCalib::read(&calib)
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("calib_cam_to_cam.txt:") && e.contains("\"abc\"") && e.contains("P_rect_02"),
        "{e}"
    );
    // Unreadable image inside the pipeline: path and reason.
    let vid = dir.join("video");
    std::fs::create_dir_all(vid.join("images")).unwrap();
    for i in 0..3 {
        let img = Tensor::full(&[3, 8, 8], 0.5);
        tcdepth::tensor::image_io::save_rgb(&img, &vid.join(format!("images/{i:03}.png"))).unwrap();
    }
    std::fs::write(vid.join("images/002.png"), b"garbage").unwrap();
    std::fs::write(vid.join("intrinsics.txt"), "10 10 4 4\n").unwrap();
    // Opening reads every frame's header (one size): garbage is named there.
    let e = FolderDataset::open(&vid, false).unwrap_err().to_string();
    assert!(e.contains("002.png"), "{e}");
    // A frame of another size: both files and sizes named.
    let img = Tensor::full(&[3, 8, 16], 0.5);
    tcdepth::tensor::image_io::save_rgb(&img, &vid.join("images/002.png")).unwrap();
    let e = FolderDataset::open(&vid, false).unwrap_err().to_string();
    assert!(
        e.contains("002.png") && e.contains("16×8") && e.contains("000.png") && e.contains("8×8"),
        "{e}"
    );
    // A valid header over truncated pixel data passes the open and fails in the pipeline.
    let img = Tensor::full(&[3, 8, 8], 0.5);
    tcdepth::tensor::image_io::save_rgb(&img, &vid.join("images/002.png")).unwrap();
    let bytes = std::fs::read(vid.join("images/002.png")).unwrap();
    std::fs::write(vid.join("images/002.png"), &bytes[..bytes.len() - 16]).unwrap();
    let ds = FolderDataset::open(&vid, false).unwrap();
    let opts = LoaderOptions {
        height: 8,
        width: 8,
        ..LoaderOptions::eval()
    };
    let r = EpochLoader::start(Arc::new(ds), opts, 0)
        .unwrap()
        .next()
        .unwrap();
    let e = r.unwrap_err().to_string();
    assert!(e.contains("002.png") && e.contains("decode"), "{e}");
    // Malformed poses line.
    std::fs::write(
        vid.join("poses.txt"),
        "1 0 0 0 0 1 0 0 0 0 1 0\n1 0 0 0 0 1 0 0 0 0 1 0\n1 0 0 nan? 0 1 0 0 0 0 1 0\n",
    )
    .unwrap();
    let e = FolderDataset::open(&vid, false).unwrap_err().to_string();
    assert!(e.contains("poses.txt:3") && e.contains("nan?"), "{e}");
    // Truncated velodyne scan in the GT export.
    let vroot = dir.join("kr");
    let vdir = vroot.join(&folder).join("velodyne_points/data");
    std::fs::create_dir_all(&vdir).unwrap();
    std::fs::create_dir_all(vroot.join("2011_09_26")).unwrap();
    for f in ["calib_cam_to_cam.txt", "calib_velo_to_cam.txt"] {
        std::fs::copy(
            root.join("2011_09_26").join(f),
            vroot.join("2011_09_26").join(f),
        )
        .unwrap();
    }
    std::fs::write(vdir.join("0000000001.bin"), [0u8; 10]).unwrap();
    let s2 = dir.join("test.txt");
    std::fs::write(&s2, format!("{folder} 1 l\n{folder} 2 l\n")).unwrap();
    let e = eigen_gt_depths(&vroot, &s2, &DepthMapOptions::eigen_gt())
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("0000000001.bin") || e.contains("test.txt:2"),
        "{e}"
    );
    // Not a zip.
    let z = dir.join("x.npz");
    std::fs::write(&z, b"PK nonsense").unwrap();
    let e = read_gt_depths(&z).unwrap_err().to_string();
    assert!(e.contains("x.npz"), "{e}");
}

#[test]
fn reads_gt_depths_written_by_numpy() {
    let a = Tensor::from_vec(&[2, 3], vec![0.0, 0.5, 1.0, 1.5, 2.0, 2.5]);
    let b = Tensor::from_vec(&[1, 2], vec![7.0, 80.0]);
    let dir = fixtures().join("numpy");
    for f in ["gt_object_np2.npz", "gt_object_pickle2.npz"] {
        let r = read_gt_depths(&dir.join(f)).unwrap_or_else(|e| panic!("{f}: {e}"));
        assert_eq!(r, vec![a.clone(), b.clone()], "{f}");
    }
    let r = read_gt_depths(&dir.join("gt_stacked_np2.npz")).unwrap();
    assert_eq!(r, vec![a.clone(), a]);
}

#[test]
fn open_dataset_dispatches_on_kind() {
    use tcdepth::data::{DatasetKind, open_dataset};
    let root = synth();
    let split = root.join("splits/synth/val_files.txt");
    let k: DatasetKind = "kitti-raw".parse().unwrap();
    assert_eq!(
        open_dataset(k, root, Some(&split)).unwrap().len(),
        read_split(&split).unwrap().len()
    );
    let o = open_dataset("kitti-odom".parse().unwrap(), &root.join("odometry"), None).unwrap();
    assert_eq!(o.len(), FRAMES - 2);
    assert!("nope".parse::<DatasetKind>().is_err());
    assert!(open_dataset(k, root, None).is_err());
}

#[test]
fn jpeg_drives_load_and_moving_masks_mark_cars() {
    let out = tmp("jpeg");
    generate(&SynthOptions {
        out: out.to_path_buf(),
        width: 64,
        height: 24,
        frames: 4,
        seed: 5,
        jpeg: true,
        lidar_azimuths: 100,
        ..SynthOptions::default()
    })
    .unwrap();
    let split = out.join("splits/synth/train_files.txt");
    let ds = KittiRaw::open(&out, &split).unwrap();
    let it = ds.item(0).unwrap();
    assert!(it.frames.iter().all(|p| p.extension().unwrap() == "jpg"));
    let img = tcdepth::tensor::image_io::load_rgb(&it.frames[0]).unwrap();
    assert_eq!(img.shape(), &[3, 24, 64]);
    // Some frame of the shared drive sees a moving car.
    let drive = synth().join(drive_folder(1));
    let seen: usize = (0..FRAMES)
        .map(|i| {
            tcdepth::tensor::image_io::load_gray(
                &drive.join(format!("moving_mask/image_02/{i:010}.png")),
            )
            .unwrap()
            .data()
            .iter()
            .filter(|&&v| v > 0.5)
            .count()
        })
        .sum();
    assert!(seen > 0, "no moving car in {FRAMES} frames");
}
