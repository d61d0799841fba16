//! `tcdepth synth`: a procedural driving world rendered by a rayon ray caster, written in the very
//! formats of KITTI so that every loader and command runs without the real data.
//!
//! Output (`<out>` = [`SynthOptions::out`], date folder [`SYNTH_DATE`], drive `d` = 1, 2, …):
//! ```text
//! <out>/<date>/calib_cam_to_cam.txt, calib_velo_to_cam.txt, calib_imu_to_velo.txt
//! <out>/<date>/<date>_drive_<dddd>_sync/image_02/data/<%010d>.png      left colour (image_03 with --stereo)
//! <out>/<date>/<date>_drive_<dddd>_sync/velodyne_points/data/<%010d>.bin  64-beam scan, KITTI mounting
//! <out>/<date>/<date>_drive_<dddd>_sync/proj_depth/groundtruth/image_02/<%010d>.png  dense z-depth · 256 (uint16, 0 = sky)
//! <out>/<date>/<date>_drive_<dddd>_sync/moving_mask/image_02/<%010d>.png  255 where a moving car is seen
//! <out>/odometry/sequences/<%02d>/image_2/<%06d>.png, velodyne/<%06d>.bin (hard links), calib.txt, times.txt
//! <out>/odometry/poses/<%02d>.txt        camera-0 poses (3×4 camera-to-world, frame 0 = identity)
//! <out>/splits/synth/{train,val,test}_files.txt   Monodepth2 split files
//! ```
//!
//! Camera model: intrinsics are Monodepth2's normalised KITTI K at the chosen size (fx = 0.58·W,
//! fy = 1.92·H, cx = W/2, cy = H/2, 0-based pixel coordinates, spec §0). The calibration files
//! store the principal point in KITTI's MATLAB (1-based) convention, cx + 1, cy + 1, so that
//! `generate_depth_map` (which subtracts 1) lands every LiDAR point on the pixel that was rendered.
//! Camera 2 is 0.06 m left of camera 0 (`P_rect_02[0,3] = 0.06·fx`), camera 3 0.48 m right; the
//! LiDAR is 0.27 m behind and 0.08 m above camera 0, which is 1.65 m above the road.

pub mod world;

use std::path::{Path, PathBuf};

use nalgebra::{Matrix3, Matrix3x4, Matrix4, Rotation3, Vector3};
use rayon::prelude::*;

use crate::camera::{Intrinsics, KITTI_NORMALISED};
use crate::data::calib::{write_cam_to_cam, write_velo_to_cam};
use crate::data::depth_png::{KITTI_DEPTH_SCALE, write_depth_png};
use crate::data::poses::write_kitti_poses;
use crate::data::split::{Side, SplitEntry, write_split};
use crate::data::velodyne::{VeloPoint, write_velodyne};
use crate::error::{Error, Result};
use crate::tensor::{Rng, Tensor};
use world::{Hit, Shape, V3, World};

/// The date folder synthetic drives are written under (a real KITTI date, so date-keyed code paths
/// behave as on KITTI).
pub const SYNTH_DATE: &str = "2011_09_26";
/// Camera 0 height above the road (KITTI).
pub const CAMERA_HEIGHT: f64 = 1.65;
/// Camera 2 position in camera-0 coordinates (x right): 6 cm to the left.
pub const CAM2_OFFSET_X: f64 = -0.06;
/// Camera 3 position in camera-0 coordinates.
pub const CAM3_OFFSET_X: f64 = 0.48;
/// LiDAR origin in camera-0 coordinates (x right, y down, z forward).
pub const VELO_IN_CAM0: [f64; 3] = [0.0, -0.08, -0.27];
/// Beam elevations of the simulated HDL-64E: linearly from +2° to −24.8°.
pub const LIDAR_BEAMS: usize = 64;

/// Options of `tcdepth synth` (every field has a CLI flag of the same name).
#[derive(Clone, Debug, PartialEq)]
pub struct SynthOptions {
    /// Output root.
    pub out: PathBuf,
    pub width: usize,
    pub height: usize,
    /// Frames per drive.
    pub frames: usize,
    /// Number of drives (each a different world from the same seed).
    pub drives: usize,
    pub seed: u64,
    /// Metres per frame.
    pub speed: f64,
    /// Also render the right camera (image_03) and put `r` lines in the splits.
    pub stereo: bool,
    /// Per-frame exposure gain ~ U(1 − j, 1 + j); 0 = off (photo-consistent).
    pub exposure_jitter: f64,
    /// Number of moving cars per drive.
    pub moving_cars: usize,
    /// LiDAR azimuth steps per revolution (KITTI ≈ 4000; fewer is faster).
    pub lidar_azimuths: usize,
    /// Write JPEG instead of PNG colour images.
    pub jpeg: bool,
    /// Colour rays per pixel along each axis (the colour is their mean, a box filter): road and
    /// pavement textures alias badly with one ray per pixel at the small sizes a CPU trains at,
    /// and aliased texture changes between frames, which no depth can explain photometrically.
    /// Depth, the moving mask and the LiDAR come from the pixel-centre ray only.
    pub supersample: usize,
    /// Factor on the road's curvature (1 = a slow sinusoid of at most ≈ 1/180 m⁻¹, ≈ 0.3° of
    /// yaw per metre; the output is then byte-identical to a build without this option). Larger
    /// values give drives with real turns, e.g. 6 ≈ 1/30 m⁻¹ (≈ 1.9° per metre) to test that a
    /// pose network learns yaw.
    pub curvature: f64,
    /// Show a progress bar of the frames rendered (on stderr, when it is a terminal).
    pub progress: bool,
}

impl Default for SynthOptions {
    fn default() -> Self {
        SynthOptions {
            out: PathBuf::from("synth_kitti"),
            width: 1242,
            height: 375,
            frames: 100,
            drives: 1,
            seed: 0,
            speed: 1.0,
            stereo: false,
            exposure_jitter: 0.0,
            moving_cars: 4,
            lidar_azimuths: 2000,
            jpeg: false,
            supersample: 3,
            curvature: 1.0,
            progress: false,
        }
    }
}

/// One rendered view.
pub struct View {
    /// `[3, H, W]` in [0, 1].
    pub image: Tensor,
    /// `[H, W]` z-depth in metres, 0 = sky.
    pub depth: Tensor,
    /// `[H, W]` 1 where a moving object is seen.
    pub moving: Tensor,
}

/// Camera 0 → world of every frame of a drive (camera axes x right, y down, z forward).
pub fn camera_poses(world: &World, opts: &SynthOptions, rng: &mut Rng) -> Vec<Matrix4<f64>> {
    let ph: [f64; 6] = std::array::from_fn(|_| rng.uniform(0.0, std::f64::consts::TAU));
    let lane = 1.75;
    (0..opts.frames)
        .map(|i| {
            let s = 5.0 + i as f64 * opts.speed;
            let (x, z, h) = world.road.point(s, lane);
            let t = i as f64;
            let yaw = h + 0.01 * (t * 0.07 + ph[0]).sin();
            let pitch = 0.006 * (t * 0.9 + ph[1]).sin() + 0.003 * (t * 2.3 + ph[2]).sin();
            let roll = 0.005 * (t * 0.6 + ph[3]).sin() + 0.002 * (t * 1.7 + ph[4]).sin();
            let bounce = 0.01 * (t * 1.3 + ph[5]).sin();
            let f = V3::new(yaw.sin(), 0.0, yaw.cos());
            let r = V3::new(-yaw.cos(), 0.0, yaw.sin());
            let d = V3::new(0.0, -1.0, 0.0);
            let base = Matrix3::from_columns(&[r, d, f]);
            let local = Rotation3::from_axis_angle(&Vector3::x_axis(), pitch)
                * Rotation3::from_axis_angle(&Vector3::z_axis(), roll);
            let rot = base * local.matrix();
            let mut m = Matrix4::identity();
            m.fixed_view_mut::<3, 3>(0, 0).copy_from(&rot);
            m.fixed_view_mut::<3, 1>(0, 3)
                .copy_from(&V3::new(x, CAMERA_HEIGHT + bounce, z));
            m
        })
        .collect()
}

/// Sun direction (towards the sun), fixed for the whole drive.
fn sun() -> V3 {
    V3::new(0.35, 0.8, -0.45).normalize()
}

/// Shaded colour of a hit (Lambert, fixed sun, ambient term); view-independent.
pub fn shade(world: &World, h: &Hit) -> [f32; 3] {
    let a = world.albedo(h);
    let l = (0.4 + 0.6 * h.normal.dot(&sun()).max(0.0)) as f32;
    a.map(|c| (c * l * 1.15).min(1.0))
}

fn sky(d: &V3) -> [f32; 3] {
    let e = (d.y / d.norm()).clamp(0.0, 1.0) as f32;
    [0.62 - 0.25 * e, 0.75 - 0.2 * e, 0.92 - 0.05 * e]
}

/// Renders the view of a camera with pose `cam_to_world` (camera axes) and pixel intrinsics `k`,
/// with `supersample`² colour rays per pixel (see [`SynthOptions::supersample`]).
#[allow(clippy::too_many_arguments)]
pub fn render_view(
    world: &World,
    cam_to_world: &Matrix4<f64>,
    k: &Intrinsics,
    width: usize,
    height: usize,
    moving: &[Shape],
    gain: f32,
    supersample: usize,
) -> View {
    let ss = supersample.max(1);
    let rot = cam_to_world.fixed_view::<3, 3>(0, 0).into_owned();
    let o = V3::new(
        cam_to_world[(0, 3)],
        cam_to_world[(1, 3)],
        cam_to_world[(2, 3)],
    );
    let n = width * height;
    // Per row: colours, depths, moving flags.
    type Row = (Vec<[f32; 3]>, Vec<f32>, Vec<f32>);
    let rows: Vec<Row> = (0..height)
        .into_par_iter()
        .map(|v| {
            let mut col = Vec::with_capacity(width);
            let mut dep = Vec::with_capacity(width);
            let mut mov = Vec::with_capacity(width);
            for u in 0..width {
                // Unnormalised direction with z = 1 in camera space: t is the z-depth.
                let ray = |du: f64, dv: f64| {
                    let dc = V3::new(
                        (u as f64 + du - k.cx) / k.fx,
                        (v as f64 + dv - k.cy) / k.fy,
                        1.0,
                    );
                    let dw = rot * dc;
                    let hit = world.cast(&o, &dw, 1e-4, 250.0, moving);
                    let c = match &hit {
                        Some(h) => shade(world, h),
                        None => sky(&dw),
                    };
                    (c, hit)
                };
                let (centre, hit) = ray(0.0, 0.0);
                let colour = if ss == 1 {
                    centre
                } else {
                    let mut acc = [0f32; 3];
                    for sy in 0..ss {
                        for sx in 0..ss {
                            let off = |i: usize| (i as f64 + 0.5) / ss as f64 - 0.5;
                            let (c, _) = ray(off(sx), off(sy));
                            for ch in 0..3 {
                                acc[ch] += c[ch];
                            }
                        }
                    }
                    acc.map(|a| a / (ss * ss) as f32)
                };
                col.push(colour.map(|c| (c * gain).min(1.0)));
                match hit {
                    Some(h) => {
                        dep.push(h.t as f32);
                        mov.push(if h.moving { 1.0 } else { 0.0 });
                    }
                    None => {
                        dep.push(0.0);
                        mov.push(0.0);
                    }
                }
            }
            (col, dep, mov)
        })
        .collect();
    let mut img = vec![0f32; 3 * n];
    let mut depth = Vec::with_capacity(n);
    let mut mask = Vec::with_capacity(n);
    for (v, (col, dep, mov)) in rows.into_iter().enumerate() {
        for (u, c) in col.iter().enumerate() {
            for ch in 0..3 {
                img[ch * n + v * width + u] = c[ch];
            }
        }
        depth.extend(dep);
        mask.extend(mov);
    }
    View {
        image: Tensor::from_vec(&[3, height, width], img),
        depth: Tensor::from_vec(&[height, width], depth),
        moving: Tensor::from_vec(&[height, width], mask),
    }
}

/// velo → cam0 (KITTI mounting: velo x forward, y left, z up).
pub fn velo_to_cam0() -> Matrix4<f64> {
    let r = Matrix3::new(0.0, -1.0, 0.0, 0.0, 0.0, -1.0, 1.0, 0.0, 0.0);
    crate::data::calib::rigid(&r, &V3::from(VELO_IN_CAM0))
}

/// A simulated 64-beam scan in velodyne coordinates (x forward, y left, z up, reflectance).
pub fn lidar_scan(
    world: &World,
    cam0_to_world: &Matrix4<f64>,
    azimuths: usize,
    moving: &[Shape],
) -> Vec<VeloPoint> {
    let velo_to_world = cam0_to_world * velo_to_cam0();
    let rot = velo_to_world.fixed_view::<3, 3>(0, 0).into_owned();
    let o = V3::new(
        velo_to_world[(0, 3)],
        velo_to_world[(1, 3)],
        velo_to_world[(2, 3)],
    );
    let beams: Vec<Vec<VeloPoint>> = (0..LIDAR_BEAMS)
        .into_par_iter()
        .map(|b| {
            let el = (2.0 - 26.8 * b as f64 / (LIDAR_BEAMS - 1) as f64).to_radians();
            let mut pts = Vec::new();
            for a in 0..azimuths {
                let az = std::f64::consts::TAU * a as f64 / azimuths as f64;
                let dv = V3::new(el.cos() * az.cos(), el.cos() * az.sin(), el.sin());
                if let Some(h) = world.cast(&o, &(rot * dv), 0.5, 120.0, moving) {
                    let p = dv * h.t;
                    let al = world.albedo(&h);
                    let refl = (al[0] + al[1] + al[2]) / 3.0;
                    pts.push([p.x as f32, p.y as f32, p.z as f32, refl]);
                }
            }
            pts
        })
        .collect();
    beams.into_iter().flatten().collect()
}

/// Pixel intrinsics of the synthetic cameras at `width × height`.
pub fn synth_intrinsics(width: usize, height: usize) -> Intrinsics {
    Intrinsics::from_normalised(&KITTI_NORMALISED, width, height)
}

/// `P_rect_0c` as written to `calib_cam_to_cam.txt` (MATLAB principal point, cx + 1, cy + 1).
pub fn synth_p_rect(k: &Intrinsics) -> [Matrix3x4<f64>; 4] {
    let p = |tx: f64| {
        Matrix3x4::new(
            k.fx,
            0.0,
            k.cx + 1.0,
            -k.fx * tx,
            0.0,
            k.fy,
            k.cy + 1.0,
            0.0,
            0.0,
            0.0,
            1.0,
            0.0,
        )
    };
    [p(0.0), p(0.54), p(CAM2_OFFSET_X), p(CAM3_OFFSET_X)]
}

/// Camera c → world from camera 0 → world.
pub fn camera_c_pose(cam0: &Matrix4<f64>, offset_x: f64) -> Matrix4<f64> {
    let mut t = Matrix4::identity();
    t[(0, 3)] = offset_x;
    cam0 * t
}

/// Folder name of drive `d` (1-based).
pub fn drive_folder(d: usize) -> String {
    format!("{SYNTH_DATE}/{SYNTH_DATE}_drive_{d:04}_sync")
}

fn mkdir(p: &Path) -> Result<()> {
    std::fs::create_dir_all(p).map_err(|e| Error::io(p, e))
}

fn save_gray_u8(path: &Path, t: &Tensor) -> Result<()> {
    t.to_gray_image().save(path).map_err(|e| Error::Image {
        path: path.to_path_buf(),
        reason: e.to_string(),
    })
}

/// Summary of a generated data set.
#[derive(Clone, Debug, PartialEq)]
pub struct SynthSummary {
    pub drives: Vec<String>,
    pub frames: usize,
    pub train: usize,
    pub val: usize,
    pub test: usize,
}

/// Most frames per drive (frame numbers have ten digits; more would be a typo).
pub const MAX_FRAMES: usize = 1_000_000;

/// Most LiDAR azimuth steps per revolution (a real Velodyne HDL-64E has about 4000).
pub const MAX_LIDAR_AZIMUTHS: usize = 100_000;

/// Generates the whole data set (see the module docs for the layout), replacing what an earlier
/// run wrote under `out` (`2011_09_26/`, `odometry/`, `splits/synth/`).
pub fn generate(opts: &SynthOptions) -> Result<SynthSummary> {
    if opts.width < 16 || opts.height < 8 || opts.frames < 3 || opts.drives == 0 {
        return Err(Error::Config(format!(
            "synth: need width ≥ 16, height ≥ 8, frames ≥ 3, drives ≥ 1 (got {}×{}, {} frames, {} drives)",
            opts.width, opts.height, opts.frames, opts.drives
        )));
    }
    if opts.drives > 99 {
        return Err(Error::Config("synth: at most 99 drives".into()));
    }
    if !(opts.curvature.is_finite() && (0.0..=10.0).contains(&opts.curvature)) {
        return Err(Error::Config(format!(
            "synth: --curvature {} out of [0, 10] (1 = the default roads, ≤ 1/180 m⁻¹)",
            opts.curvature
        )));
    }
    if !(opts.speed > 0.0 && opts.speed < 10.0) {
        return Err(Error::Config(format!(
            "synth: speed {} m/frame out of (0, 10)",
            opts.speed
        )));
    }
    if let Some(why) = crate::data::calib::image_size_problem(opts.width, opts.height) {
        return Err(Error::Config(format!("synth: --width/--height {why}")));
    }
    if opts.frames > MAX_FRAMES {
        return Err(Error::Config(format!(
            "synth: --frames {}: at most {MAX_FRAMES} per drive",
            opts.frames
        )));
    }
    if !(opts.exposure_jitter.is_finite() && (0.0..1.0).contains(&opts.exposure_jitter)) {
        return Err(Error::Config(format!(
            "synth: --exposure-jitter {}: must be a number in [0, 1) (the gain is drawn from \
             U(1 − j, 1 + j))",
            opts.exposure_jitter
        )));
    }
    if !(1..=MAX_LIDAR_AZIMUTHS).contains(&opts.lidar_azimuths) {
        return Err(Error::Config(format!(
            "synth: --lidar-azimuths {}: must be in 1..={MAX_LIDAR_AZIMUTHS} (0 would give scans \
             without a point)",
            opts.lidar_azimuths
        )));
    }
    let root = &opts.out;
    // A previous run's frames would otherwise survive next to the new ones.
    for owned in [
        root.join(SYNTH_DATE),
        root.join("odometry"),
        root.join("splits/synth"),
    ] {
        if owned.exists() {
            std::fs::remove_dir_all(&owned).map_err(|e| Error::io(&owned, e))?;
        }
    }
    let date_dir = root.join(SYNTH_DATE);
    mkdir(&date_dir)?;
    let k = synth_intrinsics(opts.width, opts.height);
    let p_rect = synth_p_rect(&k);
    write_cam_to_cam(
        &date_dir.join("calib_cam_to_cam.txt"),
        (opts.width, opts.height),
        &p_rect,
    )?;
    write_velo_to_cam(&date_dir.join("calib_velo_to_cam.txt"), &velo_to_cam0())?;
    let imu = "calib_time: 01-Jan-2000 00:00:00\nR: 1 0 0 0 1 0 0 0 1\nT: -0.81 0.32 -0.8\n";
    std::fs::write(date_dir.join("calib_imu_to_velo.txt"), imu)
        .map_err(|e| Error::io(date_dir.join("calib_imu_to_velo.txt"), e))?;
    let ext = if opts.jpeg { "jpg" } else { "png" };
    let (mut train, mut val, mut test) = (Vec::new(), Vec::new(), Vec::new());
    let mut drives = Vec::new();
    let base_rng = Rng::new(opts.seed);
    let bar = crate::progress::bar(
        "rendering frames",
        (opts.drives as u64).saturating_mul(opts.frames as u64),
        0,
        opts.progress,
    );
    for d in 1..=opts.drives {
        let mut rng = base_rng.fork(d as u64);
        let length = 5.0 + opts.frames as f64 * opts.speed + 90.0;
        let world = World::build_curved(
            rng.next_u64(),
            length,
            opts.moving_cars,
            opts.speed,
            opts.curvature,
        );
        let poses0 = camera_poses(&world, opts, &mut rng);
        let folder = drive_folder(d);
        let drive_dir = root.join(&folder);
        let cams: Vec<(usize, f64)> = if opts.stereo {
            vec![(2, CAM2_OFFSET_X), (3, CAM3_OFFSET_X)]
        } else {
            vec![(2, CAM2_OFFSET_X)]
        };
        for &(c, _) in &cams {
            mkdir(&drive_dir.join(format!("image_{c:02}/data")))?;
            mkdir(&drive_dir.join(format!("proj_depth/groundtruth/image_{c:02}")))?;
            mkdir(&drive_dir.join(format!("moving_mask/image_{c:02}")))?;
        }
        mkdir(&drive_dir.join("velodyne_points/data"))?;
        let gains: Vec<f32> = (0..opts.frames)
            .map(|_| {
                if opts.exposure_jitter > 0.0 {
                    rng.uniform(1.0 - opts.exposure_jitter, 1.0 + opts.exposure_jitter) as f32
                } else {
                    1.0
                }
            })
            .collect();
        // Frames are independent: render and encode them in parallel (PNG encoding overlaps the
        // ray casting of other frames). Output does not depend on the scheduling.
        poses0
            .par_iter()
            .enumerate()
            .try_for_each(|(i, pose0)| -> Result<()> {
                let moving = world.moving_shapes(i);
                for &(c, off) in &cams {
                    let view = render_view(
                        &world,
                        &camera_c_pose(pose0, off),
                        &k,
                        opts.width,
                        opts.height,
                        &moving,
                        gains[i],
                        opts.supersample,
                    );
                    let name = format!("{i:010}");
                    crate::tensor::image_io::save_rgb(
                        &view.image,
                        &drive_dir.join(format!("image_{c:02}/data/{name}.{ext}")),
                    )?;
                    write_depth_png(
                        &drive_dir.join(format!("proj_depth/groundtruth/image_{c:02}/{name}.png")),
                        &view.depth,
                        KITTI_DEPTH_SCALE,
                    )?;
                    save_gray_u8(
                        &drive_dir.join(format!("moving_mask/image_{c:02}/{name}.png")),
                        &view.moving,
                    )?;
                }
                let scan = lidar_scan(&world, pose0, opts.lidar_azimuths, &moving);
                write_velodyne(
                    &drive_dir.join(format!("velodyne_points/data/{i:010}.bin")),
                    &scan,
                )?;
                bar.inc(1);
                Ok(())
            })?;
        // Odometry view of the same drive: sequence d − 1.
        let seq = format!("{:02}", d - 1);
        let odo = root.join("odometry");
        let seq_dir = odo.join("sequences").join(&seq);
        mkdir(&seq_dir.join("image_2"))?;
        mkdir(&seq_dir.join("velodyne"))?;
        mkdir(&odo.join("poses"))?;
        for i in 0..opts.frames {
            let pairs = [
                (
                    drive_dir.join(format!("image_02/data/{i:010}.{ext}")),
                    seq_dir.join(format!("image_2/{i:06}.{ext}")),
                ),
                (
                    drive_dir.join(format!("velodyne_points/data/{i:010}.bin")),
                    seq_dir.join(format!("velodyne/{i:06}.bin")),
                ),
            ];
            for (src, dst) in pairs {
                let _ = std::fs::remove_file(&dst);
                if std::fs::hard_link(&src, &dst).is_err() {
                    std::fs::copy(&src, &dst).map_err(|e| Error::io(&dst, e))?;
                }
            }
        }
        let mut calib = String::new();
        for (c, p) in p_rect.iter().enumerate() {
            let row: Vec<String> = (0..12)
                .map(|j| format!("{:.12e}", p[(j / 4, j % 4)]))
                .collect();
            calib.push_str(&format!("P{c}: {}\n", row.join(" ")));
        }
        let tr = velo_to_cam0();
        let row: Vec<String> = (0..12)
            .map(|j| format!("{:.12e}", tr[(j / 4, j % 4)]))
            .collect();
        calib.push_str(&format!("Tr: {}\n", row.join(" ")));
        std::fs::write(seq_dir.join("calib.txt"), calib)
            .map_err(|e| Error::io(seq_dir.join("calib.txt"), e))?;
        let times: String = (0..opts.frames)
            .map(|i| format!("{:e}\n", i as f64 * 0.1))
            .collect();
        std::fs::write(seq_dir.join("times.txt"), times)
            .map_err(|e| Error::io(seq_dir.join("times.txt"), e))?;
        let inv0 = crate::data::poses::rigid_inverse(&poses0[0]);
        let rel: Vec<Matrix4<f64>> = poses0.iter().map(|p| inv0 * p).collect();
        write_kitti_poses(&odo.join("poses").join(format!("{seq}.txt")), &rel)?;
        // Splits: interior frames; every 10th → test, every 10th + 5 → val, rest train.
        for i in 1..opts.frames - 1 {
            let mk = |side| SplitEntry {
                folder: folder.clone(),
                frame: i,
                side,
                line: 0,
            };
            match i % 10 {
                0 => test.push(mk(Side::Left)),
                5 => {
                    val.push(mk(Side::Left));
                    if opts.stereo {
                        val.push(mk(Side::Right));
                    }
                }
                _ => {
                    train.push(mk(Side::Left));
                    if opts.stereo {
                        train.push(mk(Side::Right));
                    }
                }
            }
        }
        drives.push(folder);
    }
    if test.is_empty() {
        // Short drives: make sure every split has at least one line.
        test.push(train[0].clone());
    }
    if val.is_empty() {
        val.push(train[0].clone());
    }
    bar.finish_and_clear();
    let sd = root.join("splits/synth");
    write_split(&sd.join("train_files.txt"), &train)?;
    write_split(&sd.join("val_files.txt"), &val)?;
    write_split(&sd.join("test_files.txt"), &test)?;
    Ok(SynthSummary {
        drives,
        frames: opts.frames,
        train: train.len(),
        val: val.len(),
        test: test.len(),
    })
}
