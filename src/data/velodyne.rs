//! Velodyne scans (`.bin`: little-endian f32 quadruples x forward, y left, z up, reflectance) and the
//! projection to a sparse ground-truth depth map, exactly as Monodepth2's `generate_depth_map`
//! (spec §6.3).

use std::collections::BTreeMap;
use std::path::Path;

use crate::data::calib::KittiRawCalib;
use crate::error::{Error, Result};
use crate::tensor::Tensor;

/// One LiDAR return: x forward, y left, z up (metres), reflectance.
pub type VeloPoint = [f32; 4];

/// Reads a velodyne `.bin` file.
pub fn read_velodyne(path: &Path) -> Result<Vec<VeloPoint>> {
    let bytes = std::fs::read(path).map_err(|e| Error::io(path, e))?;
    if bytes.len() % 16 != 0 {
        return Err(Error::Data(format!(
            "{}: velodyne file has {} bytes, not a multiple of 16 (4 × f32 per point)",
            path.display(),
            bytes.len()
        )));
    }
    let points: Vec<VeloPoint> = bytes
        .chunks_exact(16)
        .map(|c| {
            let f = |i: usize| f32::from_le_bytes([c[i], c[i + 1], c[i + 2], c[i + 3]]);
            [f(0), f(4), f(8), f(12)]
        })
        .collect();
    // An empty or all-NaN scan would give a ground-truth map without a single measurement.
    if !points.iter().any(|p| p[..3].iter().all(|v| v.is_finite())) {
        return Err(Error::Data(format!(
            "{}: velodyne scan has no finite points ({} points in {} bytes)",
            path.display(),
            points.len(),
            bytes.len()
        )));
    }
    Ok(points)
}

/// Writes a velodyne `.bin` file.
pub fn write_velodyne(path: &Path, points: &[VeloPoint]) -> Result<()> {
    let mut bytes = Vec::with_capacity(points.len() * 16);
    for p in points {
        for v in p {
            bytes.extend_from_slice(&v.to_le_bytes());
        }
    }
    std::fs::write(path, bytes).map_err(|e| Error::io(path, e))
}

/// How LiDAR points that fall on the same pixel are found.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum DuplicateIndex {
    /// Monodepth2's `sub2ind`: `idx = v·(W−1) + u − 1`. Besides true duplicates it also merges the
    /// distinct pixels `(v, W−1)` and `(v+1, 0)` (spec §6.3 QUIRK, §9.15). Reproduces
    /// `gt_depths.npz` exactly; the default.
    Monodepth2,
    /// The correct row-major index `v·W + u` (a documented deviation, opt-in).
    RowMajor,
}

/// Options of [`generate_depth_map`].
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct DepthMapOptions {
    /// Camera (2 = left colour, 3 = right colour).
    pub cam: usize,
    /// Store the velodyne x (forward distance) instead of the camera z (`gt_depths.npz` uses true).
    pub vel_depth: bool,
    pub duplicates: DuplicateIndex,
}

impl DepthMapOptions {
    /// The settings of Monodepth2's `export_gt_depth.py` (camera 2, vel_depth, sub2ind quirk).
    pub fn eigen_gt() -> Self {
        DepthMapOptions {
            cam: 2,
            vel_depth: true,
            duplicates: DuplicateIndex::Monodepth2,
        }
    }
}

/// Projects LiDAR points to a sparse depth map `[H, W]` (size from `S_rect_02`), 0 = no measurement.
///
/// Steps (computed in f64 like numpy, then stored as f32): keep points with x ≥ 0; project with
/// `P_rect_0c · R_rect_00 · T_velo2cam`; u, v = round-half-even(a/z, b/z) − 1; keep pixels inside the
/// image; write in point order (later points overwrite); for every group of points sharing a
/// duplicate index, set the pixel of the group's first point to the group's minimum; finally clamp
/// negative depths to 0.
///
/// # Panics
/// If `opts.cam > 3`.
pub fn generate_depth_map(
    calib: &KittiRawCalib,
    points: &[VeloPoint],
    opts: &DepthMapOptions,
) -> Tensor {
    let p = calib.velo_to_image(opts.cam);
    let (w, h) = calib.size_02;
    // (u, v, value) of the points inside the image, in point order.
    let mut kept: Vec<(usize, usize, f64)> = Vec::new();
    for pt in points {
        let x = pt[0] as f64;
        if x < 0.0 || x.is_nan() {
            continue;
        }
        let (y, z) = (pt[1] as f64, pt[2] as f64);
        let row = |i: usize| p[(i, 0)] * x + p[(i, 1)] * y + p[(i, 2)] * z + p[(i, 3)];
        let (a, b, c) = (row(0), row(1), row(2));
        let u = (a / c).round_ties_even() - 1.0;
        let v = (b / c).round_ties_even() - 1.0;
        let value = if opts.vel_depth { x } else { c };
        // NaN comparisons are false, so points with c = 0 drop out here as in numpy.
        if u >= 0.0 && v >= 0.0 && u < w as f64 && v < h as f64 {
            kept.push((u as usize, v as usize, value));
        }
    }
    let mut depth = vec![0f64; w * h];
    for &(u, v, val) in &kept {
        depth[v * w + u] = val;
    }
    // Duplicate groups: index → (first point's pixel, count, min value). A BTreeMap keeps the
    // processing order deterministic (each pixel belongs to exactly one group, so order does not
    // change the result anyway).
    let mut groups: BTreeMap<i64, ((usize, usize), usize, f64)> = BTreeMap::new();
    for &(u, v, val) in &kept {
        let idx = match opts.duplicates {
            DuplicateIndex::Monodepth2 => v as i64 * (w as i64 - 1) + u as i64 - 1,
            DuplicateIndex::RowMajor => (v * w + u) as i64,
        };
        groups
            .entry(idx)
            .and_modify(|g| {
                g.1 += 1;
                if val < g.2 {
                    g.2 = val;
                }
            })
            .or_insert(((u, v), 1, val));
    }
    for ((u, v), count, min) in groups.into_values() {
        if count > 1 {
            depth[v * w + u] = min;
        }
    }
    let data = depth
        .into_iter()
        .map(|d| if d < 0.0 { 0.0 } else { d as f32 })
        .collect();
    Tensor::from_vec(&[h, w], data)
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{Matrix3, Matrix3x4, Matrix4};

    fn calib(w: usize, h: usize) -> KittiRawCalib {
        // Identity rig, velo axes = camera axes rotated (x fwd → z, y left → −x, z up → −y).
        let p = Matrix3x4::new(
            100.0,
            0.0,
            w as f64 / 2.0,
            0.0,
            0.0,
            100.0,
            h as f64 / 2.0,
            0.0,
            0.0,
            0.0,
            1.0,
            0.0,
        );
        let mut v2c = Matrix4::zeros();
        v2c[(0, 1)] = -1.0;
        v2c[(1, 2)] = -1.0;
        v2c[(2, 0)] = 1.0;
        v2c[(3, 3)] = 1.0;
        KittiRawCalib {
            p_rect: [p; 4],
            r_rect_00: Matrix3::identity(),
            size_02: (w, h),
            velo_to_cam: v2c,
        }
    }

    #[test]
    fn projects_centre_point_with_matlab_offset() {
        let c = calib(10, 6);
        // Straight ahead at 5 m: (u, v) = (5, 3) → minus 1 → (4, 2).
        let d = generate_depth_map(&c, &[[5.0, 0.0, 0.0, 1.0]], &DepthMapOptions::eigen_gt());
        assert_eq!(d.shape(), &[6, 10]);
        assert_eq!(d.at(&[2, 4]), 5.0);
        assert_eq!(d.data().iter().filter(|&&x| x > 0.0).count(), 1);
        // Behind the sensor is dropped.
        let d = generate_depth_map(&c, &[[-5.0, 0.0, 0.0, 1.0]], &DepthMapOptions::eigen_gt());
        assert!(d.data().iter().all(|&x| x == 0.0));
    }

    #[test]
    fn duplicates_take_the_minimum_and_quirk_merges_row_ends() {
        let c = calib(10, 6);
        let o = DepthMapOptions::eigen_gt();
        let d = generate_depth_map(&c, &[[6.0, 0.0, 0.0, 1.0], [5.0, 0.0, 0.0, 1.0]], &o);
        assert_eq!(d.at(&[2, 4]), 5.0);
        let d = generate_depth_map(&c, &[[5.0, 0.0, 0.0, 1.0], [6.0, 0.0, 0.0, 1.0]], &o);
        assert_eq!(d.at(&[2, 4]), 5.0, "min, not last");
        // Pixel (v=2, u=9) and (v=3, u=0) share the sub2ind index 2·9+9−1 = 26 = 3·9+0−1.
        // Point for (u,v)=(9,2): round(a/z)=10, round(b/z)=3 → y = −(10−5)·z/100, z-cam = x.
        let pa = [10.0, -0.5, 0.0, 1.0]; // u = 5 + 100·0.5/10 = 10 → 9; v = 3 → 2
        let pb = [8.0, 0.32, -0.08, 1.0]; // u = 5 − 4 = 1 → 0; v = 3 + 1 = 4 → 3
        let d = generate_depth_map(&c, &[pa, pb], &o);
        assert_eq!(
            d.at(&[2, 9]),
            8.0,
            "quirk: first point's pixel gets the min"
        );
        assert_eq!(d.at(&[3, 0]), 8.0);
        let fixed = DepthMapOptions {
            duplicates: DuplicateIndex::RowMajor,
            ..o
        };
        let d = generate_depth_map(&c, &[pa, pb], &fixed);
        assert_eq!((d.at(&[2, 9]), d.at(&[3, 0])), (10.0, 8.0));
    }

    #[test]
    fn bin_roundtrip_and_bad_length() {
        let scratch = tempfile::tempdir().unwrap();
        let dir = scratch.path();
        let p = dir.join("a.bin");
        let pts = vec![[1.0, 2.0, 3.0, 0.5], [-1.0, 0.0, 1e-3, 0.0]];
        write_velodyne(&p, &pts).unwrap();
        assert_eq!(read_velodyne(&p).unwrap(), pts);
        std::fs::write(&p, [0u8; 17]).unwrap();
        let e = read_velodyne(&p).unwrap_err().to_string();
        assert!(e.contains("a.bin") && e.contains("17"), "{e}");
    }
}
