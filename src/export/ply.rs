//! Coloured point clouds: back-projection of a depth map, fusion of several frames with 4×4 poses,
//! and PLY files.
//!
//! File layout written by [`write_ply`] (readable by MeshLab, CloudCompare, Open3D, Blender):
//! ```text
//! ply
//! format binary_little_endian 1.0      (or: format ascii 1.0)
//! comment written by tcdepth
//! element vertex N
//! property float x
//! property float y
//! property float z
//! property uchar red
//! property uchar green
//! property uchar blue
//! end_header
//! ```
//! followed by N records `x y z r g b` (binary: 3 little-endian f32 + 3 u8 = 15 bytes each; ASCII:
//! one line per vertex). Coordinates are metres in the camera frame of the frame (x right, y down,
//! z forward) or, after [`fuse`], in the world frame of the given poses.

use std::io::Write as _;
use std::path::Path;

use nalgebra::{Matrix3, Matrix4, Vector3, Vector4};

use crate::error::{Error, Result};
use crate::metrics::plane_dims;
use crate::tensor::Tensor;

/// Points with colours (same length).
#[derive(Clone, Debug, Default, PartialEq)]
pub struct PointCloud {
    /// xyz in metres
    pub points: Vec<[f32; 3]>,
    /// sRGB 8-bit colours
    pub colors: Vec<[u8; 3]>,
}

impl PointCloud {
    /// Number of points.
    pub fn len(&self) -> usize {
        self.points.len()
    }

    /// True without points.
    pub fn is_empty(&self) -> bool {
        self.points.is_empty()
    }

    /// Applies a 4×4 rigid transform to every point (`p ← T·p`).
    pub fn transform(&mut self, t: &Matrix4<f64>) {
        for p in &mut self.points {
            let q = t * Vector4::new(p[0] as f64, p[1] as f64, p[2] as f64, 1.0);
            *p = [q.x as f32, q.y as f32, q.z as f32];
        }
    }
}

/// PLY encoding.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum PlyFormat {
    /// `format ascii 1.0`
    Ascii,
    /// `format binary_little_endian 1.0`
    BinaryLe,
}

/// Back-projects `depth` (`[H, W]`, metres; leading unit axes allowed) with pixel intrinsics `k`:
/// pixel (u, v) (integer coordinates, as the spec's §3.1 `BackprojectDepth`) becomes
/// `depth · K⁻¹ (u, v, 1)`. Pixels with depth ≤ 0, non-finite or `> max_depth` are skipped.
/// Colours come from `image` (`[3, H, W]` in [0, 1], same H × W) or grey 200 without one.
pub fn backproject(
    depth: &Tensor,
    k: &Matrix3<f64>,
    image: Option<&Tensor>,
    max_depth: f64,
) -> Result<PointCloud> {
    let (h, w) = plane_dims(depth, "depth")?;
    if let Some(img) = image
        && img.shape() != [3, h, w]
    {
        return Err(Error::Data(format!(
            "point cloud: image has shape {:?} but the depth map is {h}x{w} (expected [3, {h}, {w}])",
            img.shape()
        )));
    }
    let k_inv = k.try_inverse().ok_or_else(|| {
        Error::Data(format!(
            "point cloud: intrinsics are singular: {:?}",
            k.as_slice()
        ))
    })?;
    let d = depth.data();
    let mut cloud = PointCloud::default();
    for v in 0..h {
        for u in 0..w {
            let z = d[v * w + u] as f64;
            if !(z > 0.0 && z.is_finite() && z <= max_depth) {
                continue;
            }
            let p = k_inv * Vector3::new(u as f64, v as f64, 1.0) * z;
            cloud.points.push([p.x as f32, p.y as f32, p.z as f32]);
            cloud.colors.push(match image {
                Some(img) => {
                    let c = |ch: usize| {
                        (img.data()[ch * h * w + v * w + u].clamp(0.0, 1.0) * 255.0).round() as u8
                    };
                    [c(0), c(1), c(2)]
                }
                None => [200, 200, 200],
            });
        }
    }
    Ok(cloud)
}

/// Fuses per-frame clouds (each in its own camera frame) into the frame of `poses[reference]`:
/// cloud i is mapped by `poses[reference]⁻¹ · poses[i]` (poses are camera-to-world 4×4, e.g.
/// KITTI odometry rows or a folder data set's `poses.txt`). Errors on a length mismatch or a
/// singular reference pose.
pub fn fuse(clouds: &[PointCloud], poses: &[Matrix4<f64>], reference: usize) -> Result<PointCloud> {
    if clouds.len() != poses.len() || reference >= poses.len() {
        return Err(Error::Data(format!(
            "fuse: {} clouds, {} poses, reference frame {reference}",
            clouds.len(),
            poses.len()
        )));
    }
    let inv = poses[reference].try_inverse().ok_or_else(|| {
        Error::Data(format!(
            "fuse: pose of reference frame {reference} is singular"
        ))
    })?;
    let mut out = PointCloud::default();
    for (c, p) in clouds.iter().zip(poses) {
        let mut c = c.clone();
        c.transform(&(inv * p));
        out.points.extend(c.points);
        out.colors.extend(c.colors);
    }
    Ok(out)
}

/// Writes `cloud` as PLY (layout in the module docs).
pub fn write_ply(path: &Path, cloud: &PointCloud, format: PlyFormat) -> Result<()> {
    if cloud.points.len() != cloud.colors.len() {
        return Err(Error::Data(format!(
            "{}: {} points but {} colours",
            path.display(),
            cloud.points.len(),
            cloud.colors.len()
        )));
    }
    let fmt = match format {
        PlyFormat::Ascii => "ascii",
        PlyFormat::BinaryLe => "binary_little_endian",
    };
    let mut out = Vec::with_capacity(256 + cloud.len() * 15);
    let _ = write!(
        out,
        "ply\nformat {fmt} 1.0\ncomment written by tcdepth\nelement vertex {}\n\
         property float x\nproperty float y\nproperty float z\n\
         property uchar red\nproperty uchar green\nproperty uchar blue\nend_header\n",
        cloud.len()
    );
    for (p, c) in cloud.points.iter().zip(&cloud.colors) {
        match format {
            PlyFormat::Ascii => {
                let _ = writeln!(out, "{} {} {} {} {} {}", p[0], p[1], p[2], c[0], c[1], c[2]);
            }
            PlyFormat::BinaryLe => {
                for v in p {
                    out.extend_from_slice(&v.to_le_bytes());
                }
                out.extend_from_slice(c);
            }
        }
    }
    std::fs::write(path, out).map_err(|e| Error::io(path, e))
}

/// Reads a PLY file in exactly the layout [`write_ply`] produces (either format).
pub fn read_ply(path: &Path) -> Result<PointCloud> {
    let bytes = std::fs::read(path).map_err(|e| Error::io(path, e))?;
    let bad = |why: String| Error::Data(format!("{}: {why}", path.display()));
    let end = b"end_header\n";
    let hend = bytes
        .windows(end.len())
        .position(|w| w == end)
        .ok_or_else(|| bad("no `end_header` line".into()))?
        + end.len();
    let header = String::from_utf8_lossy(&bytes[..hend]);
    let mut lines = header.lines();
    if lines.next() != Some("ply") {
        return Err(bad("not a PLY file (first line is not `ply`)".into()));
    }
    let mut format = None;
    let mut n = None;
    let mut props = Vec::new();
    for l in lines {
        let t: Vec<&str> = l.split_whitespace().collect();
        match t.as_slice() {
            ["format", "ascii", _] => format = Some(PlyFormat::Ascii),
            ["format", "binary_little_endian", _] => format = Some(PlyFormat::BinaryLe),
            ["format", f, _] => return Err(bad(format!("unsupported format {f}"))),
            ["element", "vertex", c] => {
                n = Some(
                    c.parse::<usize>()
                        .map_err(|_| bad(format!("bad vertex count {c:?}")))?,
                )
            }
            ["property", ty, name] => props.push(format!("{ty} {name}")),
            _ => {}
        }
    }
    let want = [
        "float x",
        "float y",
        "float z",
        "uchar red",
        "uchar green",
        "uchar blue",
    ];
    if props != want {
        return Err(bad(format!(
            "vertex properties {props:?}, expected {want:?}"
        )));
    }
    let format = format.ok_or_else(|| bad("no `format` line".into()))?;
    let n = n.ok_or_else(|| bad("no `element vertex` line".into()))?;
    let body = &bytes[hend..];
    let mut cloud = PointCloud::default();
    match format {
        PlyFormat::BinaryLe => {
            if body.len() < 15 * n {
                return Err(bad(format!(
                    "{} bytes of vertex data, {n} vertices need {}",
                    body.len(),
                    15 * n
                )));
            }
            for r in body.chunks_exact(15).take(n) {
                let f = |i: usize| f32::from_le_bytes(r[4 * i..4 * i + 4].try_into().unwrap());
                cloud.points.push([f(0), f(1), f(2)]);
                cloud.colors.push([r[12], r[13], r[14]]);
            }
        }
        PlyFormat::Ascii => {
            let text = String::from_utf8_lossy(body);
            for (i, l) in text
                .lines()
                .filter(|l| !l.trim().is_empty())
                .take(n)
                .enumerate()
            {
                let t: Vec<&str> = l.split_whitespace().collect();
                let parse_err = || bad(format!("vertex {i}: bad line {l:?}"));
                if t.len() != 6 {
                    return Err(parse_err());
                }
                let f = |j: usize| t[j].parse::<f32>().map_err(|_| parse_err());
                let b = |j: usize| t[j].parse::<u8>().map_err(|_| parse_err());
                cloud.points.push([f(0)?, f(1)?, f(2)?]);
                cloud.colors.push([b(3)?, b(4)?, b(5)?]);
            }
            if cloud.len() != n {
                return Err(bad(format!("{} vertices, header says {n}", cloud.len())));
            }
        }
    }
    Ok(cloud)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn k() -> Matrix3<f64> {
        Matrix3::new(10.0, 0.0, 2.0, 0.0, 10.0, 1.0, 0.0, 0.0, 1.0)
    }

    #[test]
    fn backprojection_by_hand_and_ply_round_trips() {
        // 2×4 depth; pixel (u=2, v=1) at depth 5 lies on the optical axis's neighbour row
        let mut d = vec![0.0f32; 8];
        d[4 + 2] = 5.0; // (u 2, v 1): K⁻¹(2,1,1) = (0, 0, 1) → (0, 0, 5)
        d[0] = 2.0; // (0,0): ((0−2)/10, (0−1)/10, 1)·2 = (−0.4, −0.2, 2)
        d[1] = 1000.0; // beyond max depth
        let depth = Tensor::from_vec(&[2, 4], d);
        let img = Tensor::from_vec(&[3, 2, 4], (0..24).map(|i| i as f32 / 23.0).collect());
        let c = backproject(&depth, &k(), Some(&img), 100.0).unwrap();
        assert_eq!(c.len(), 2);
        let near = |a: [f32; 3], b: [f32; 3]| a.iter().zip(b).all(|(x, y)| (x - y).abs() < 1e-6);
        assert!(near(c.points[0], [-0.4, -0.2, 2.0]), "{:?}", c.points[0]);
        assert!(near(c.points[1], [0.0, 0.0, 5.0]), "{:?}", c.points[1]);
        assert_eq!(
            c.colors[0],
            [
                0,
                (8.0f32 / 23.0 * 255.0).round() as u8,
                (16.0f32 / 23.0 * 255.0).round() as u8
            ]
        );
        let scratch = tempfile::tempdir().unwrap();
        let dir = scratch.path();
        for f in [PlyFormat::Ascii, PlyFormat::BinaryLe] {
            let p = dir.join(format!("{f:?}.ply"));
            write_ply(&p, &c, f).unwrap();
            assert_eq!(read_ply(&p).unwrap(), c, "{f:?}");
        }
        assert!(backproject(&depth, &k(), Some(&Tensor::zeros(&[3, 2, 5])), 100.0).is_err());
        std::fs::write(dir.join("bad.ply"), b"hello").unwrap();
        let e = read_ply(&dir.join("bad.ply")).unwrap_err().to_string();
        assert!(e.contains("bad.ply"), "{e}");
    }

    #[test]
    fn fusion_moves_clouds_into_the_reference_frame() {
        // the same world point seen from two cameras 1 m apart along z fuses to one location
        let mut p1 = Matrix4::identity();
        p1[(2, 3)] = 1.0;
        let a = PointCloud {
            points: vec![[0.0, 0.0, 5.0]],
            colors: vec![[1, 2, 3]],
        };
        let b = PointCloud {
            points: vec![[0.0, 0.0, 4.0]],
            colors: vec![[4, 5, 6]],
        };
        let f = fuse(&[a.clone(), b], &[Matrix4::identity(), p1], 0).unwrap();
        let near = |a: [f32; 3], b: [f32; 3]| a.iter().zip(b).all(|(x, y)| (x - y).abs() < 1e-6);
        assert!(
            near(f.points[0], [0.0, 0.0, 5.0]) && near(f.points[1], [0.0, 0.0, 5.0]),
            "{:?}",
            f.points
        );
        assert_eq!(f.colors, vec![[1, 2, 3], [4, 5, 6]]);
        let g = fuse(&[a.clone(), a.clone()], &[Matrix4::identity(), p1], 1).unwrap();
        assert!(near(g.points[0], [0.0, 0.0, 4.0]), "{:?}", g.points);
        assert!(fuse(&[a], &[], 0).is_err());
    }
}
