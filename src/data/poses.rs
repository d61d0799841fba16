//! Camera trajectories: KITTI odometry `poses/XX.txt` (12 numbers per line, row-major 3×4
//! camera-to-world), TUM (`t x y z qx qy qz qw`), and plain 4×4 text matrices (ViSP `cMo`).
//!
//! Poses are `nalgebra::Matrix4<f64>`. The relative pose target → source is
//! `T_{t→s} = P_s⁻¹ · P_t` (spec §6.5).

use std::path::Path;

use nalgebra::{Matrix4, Quaternion, UnitQuaternion, Vector3};

use crate::error::{Error, Result};

/// A timestamped pose (TUM files carry a time; KITTI lines use the line index).
#[derive(Clone, Debug, PartialEq)]
pub struct StampedPose {
    pub time: f64,
    pub pose: Matrix4<f64>,
}

fn numbers(line: &str, path: &Path, lineno: usize) -> Result<Vec<f64>> {
    line.split_whitespace()
        .map(|t| {
            t.parse::<f64>().map_err(|_| {
                Error::parse(
                    path,
                    lineno,
                    format!("{t:?} is not a number (line {line:?})"),
                )
            })
        })
        .collect()
}

/// Data lines (1-based number, trimmed text), skipping blank lines and `#` comments.
fn data_lines(text: &str) -> impl Iterator<Item = (usize, &str)> {
    text.lines()
        .enumerate()
        .map(|(i, l)| (i + 1, l.trim()))
        .filter(|(_, l)| !l.is_empty() && !l.starts_with('#'))
}

fn from_3x4(v: &[f64]) -> Matrix4<f64> {
    let mut m = Matrix4::identity();
    for i in 0..3 {
        for j in 0..4 {
            m[(i, j)] = v[4 * i + j];
        }
    }
    m
}

/// Parses KITTI odometry poses (one row-major 3×4 per line).
pub fn parse_kitti_poses(text: &str, path: &Path) -> Result<Vec<Matrix4<f64>>> {
    data_lines(text)
        .map(|(n, l)| {
            let v = numbers(l, path, n)?;
            if v.len() != 12 {
                return Err(Error::parse(
                    path,
                    n,
                    format!("KITTI pose needs 12 numbers, got {}", v.len()),
                ));
            }
            check_finite(&v, path, n)?;
            let m = from_3x4(&v);
            check_rigid(&m, path, n)?;
            Ok(m)
        })
        .collect()
}

/// A camera pose must be rigid: its rotation part a rotation (a scaled or mirrored matrix would
/// silently scale or mirror every back-projected point).
fn check_rigid(m: &Matrix4<f64>, path: &Path, n: usize) -> Result<()> {
    let r: nalgebra::Matrix3<f64> = m.fixed_view::<3, 3>(0, 0).into();
    if let Some(why) = crate::data::calib::rotation_problem(&r) {
        return Err(Error::parse(path, n, format!("pose rotation {why}")));
    }
    let last = [m[(3, 0)], m[(3, 1)], m[(3, 2)], m[(3, 3)]];
    if last != [0.0, 0.0, 0.0, 1.0] {
        return Err(Error::parse(
            path,
            n,
            format!("pose bottom row must be 0 0 0 1, got {last:?}"),
        ));
    }
    Ok(())
}

fn check_finite(v: &[f64], path: &Path, n: usize) -> Result<()> {
    match v.iter().find(|x| !x.is_finite()) {
        Some(x) => Err(Error::parse(path, n, format!("non-finite value {x}"))),
        None => Ok(()),
    }
}

/// Reads a KITTI odometry poses file.
pub fn read_kitti_poses(path: &Path) -> Result<Vec<Matrix4<f64>>> {
    let text = std::fs::read_to_string(path).map_err(|e| Error::io(path, e))?;
    parse_kitti_poses(&text, path)
}

/// Writes poses as KITTI lines (`%e`, 12 per line).
pub fn write_kitti_poses(path: &Path, poses: &[Matrix4<f64>]) -> Result<()> {
    let mut s = String::new();
    for p in poses {
        let v: Vec<String> = (0..3)
            .flat_map(|i| (0..4).map(move |j| (i, j)))
            .map(|(i, j)| format!("{:.9e}", p[(i, j)]))
            .collect();
        s.push_str(&v.join(" "));
        s.push('\n');
    }
    std::fs::write(path, s).map_err(|e| Error::io(path, e))
}

/// Parses a TUM trajectory (`t tx ty tz qx qy qz qw`, Hamilton quaternion, camera-to-world).
pub fn parse_tum_poses(text: &str, path: &Path) -> Result<Vec<StampedPose>> {
    data_lines(text)
        .map(|(n, l)| {
            let v = numbers(l, path, n)?;
            if v.len() != 8 {
                return Err(Error::parse(
                    path,
                    n,
                    format!(
                        "TUM pose needs 8 numbers (t x y z qx qy qz qw), got {}",
                        v.len()
                    ),
                ));
            }
            check_finite(&v, path, n)?;
            let q = Quaternion::new(v[7], v[4], v[5], v[6]);
            if q.norm() < 1e-9 {
                return Err(Error::parse(path, n, "zero quaternion"));
            }
            // TUM stores unit quaternions; another norm means a corrupt or mis-ordered line
            // (normalising it would hide that).
            if (q.norm() - 1.0).abs() > 1e-3 {
                return Err(Error::parse(
                    path,
                    n,
                    format!("quaternion (qx qy qz qw) has norm {:.6}, not 1", q.norm()),
                ));
            }
            let r = UnitQuaternion::from_quaternion(q).to_rotation_matrix();
            let mut m = Matrix4::identity();
            m.fixed_view_mut::<3, 3>(0, 0).copy_from(r.matrix());
            m.fixed_view_mut::<3, 1>(0, 3)
                .copy_from(&Vector3::new(v[1], v[2], v[3]));
            Ok(StampedPose {
                time: v[0],
                pose: m,
            })
        })
        .collect()
}

/// Writes a TUM trajectory.
pub fn write_tum_poses(path: &Path, poses: &[StampedPose]) -> Result<()> {
    let mut s = String::from("# timestamp tx ty tz qx qy qz qw\n");
    for p in poses {
        let r = nalgebra::Rotation3::from_matrix_unchecked(p.pose.fixed_view::<3, 3>(0, 0).into());
        let q = UnitQuaternion::from_rotation_matrix(&r);
        s.push_str(&format!(
            "{:.6} {:.9} {:.9} {:.9} {:.9} {:.9} {:.9} {:.9}\n",
            p.time,
            p.pose[(0, 3)],
            p.pose[(1, 3)],
            p.pose[(2, 3)],
            q.i,
            q.j,
            q.k,
            q.w
        ));
    }
    std::fs::write(path, s).map_err(|e| Error::io(path, e))
}

/// Reads `poses.txt` in either format, told apart by the count of numbers on the first data line
/// (12 → KITTI, 8 → TUM). KITTI poses get time = line index.
pub fn read_poses_auto(path: &Path) -> Result<Vec<StampedPose>> {
    let text = std::fs::read_to_string(path).map_err(|e| Error::io(path, e))?;
    let first = data_lines(&text).next();
    match first.map(|(_, l)| l.split_whitespace().count()) {
        Some(12) => Ok(parse_kitti_poses(&text, path)?
            .into_iter()
            .enumerate()
            .map(|(i, pose)| StampedPose {
                time: i as f64,
                pose,
            })
            .collect()),
        Some(8) => parse_tum_poses(&text, path),
        Some(n) => Err(Error::parse(
            path,
            first.map(|f| f.0).unwrap_or(0),
            format!("{n} numbers: expected 12 (KITTI 3×4) or 8 (TUM t x y z qx qy qz qw)"),
        )),
        None => Err(Error::Data(format!("{}: no poses", path.display()))),
    }
}

/// Reads a 4×4 matrix written as 4 lines of 4 numbers (e.g. ViSP `CameraPose/Camera_NNN.txt`).
pub fn read_matrix4_text(path: &Path) -> Result<Matrix4<f64>> {
    let text = std::fs::read_to_string(path).map_err(|e| Error::io(path, e))?;
    let mut v = Vec::new();
    let mut last = 0;
    for (n, l) in data_lines(&text) {
        v.extend(numbers(l, path, n)?);
        last = n;
    }
    if v.len() != 16 {
        return Err(Error::parse(
            path,
            last,
            format!("expected a 4×4 matrix (16 numbers), got {}", v.len()),
        ));
    }
    check_finite(&v, path, last)?;
    let m = Matrix4::from_row_slice(&v);
    check_rigid(&m, path, last)?;
    Ok(m)
}

/// `T_{t→s} = P_s⁻¹ · P_t` for camera-to-world poses (maps target-camera points to the source camera).
///
/// Uses the general 4×4 inverse (falling back to the rigid one if singular): KITTI's poses are
/// printed with 7 digits, so their rotations are orthonormal only to ~1e-6, and with the exact
/// inverse chained relative poses telescope back to the absolute ones (the transpose would drift
/// ~6 cm over sequence 00).
pub fn relative_pose(p_target: &Matrix4<f64>, p_source: &Matrix4<f64>) -> Matrix4<f64> {
    p_source
        .try_inverse()
        .unwrap_or_else(|| rigid_inverse(p_source))
        * p_target
}

/// `F·T·F` with `F = diag(−1, 1, 1, 1)`: the motion `T` as seen through left-right mirrored
/// images (a point `(x, y, z)` of the mirrored camera is `(−x, y, z)` of the real one, and `F` is
/// its own inverse). The rotation keeps its angle and mirrors its axis, `t_x` changes sign.
pub fn mirrored(t: &Matrix4<f64>) -> Matrix4<f64> {
    let f = Matrix4::from_diagonal(&nalgebra::Vector4::new(-1.0, 1.0, 1.0, 1.0));
    f * t * f
}

/// Inverse of a rigid transform (one definition, in [`crate::camera`]).
pub use crate::camera::rigid_inverse;

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn kitti_and_tum_roundtrip() {
        let scratch = tempfile::tempdir().unwrap();
        let dir = scratch.path();
        let r = nalgebra::Rotation3::from_euler_angles(0.1, -0.2, 0.3);
        let mut m = Matrix4::identity();
        m.fixed_view_mut::<3, 3>(0, 0).copy_from(r.matrix());
        m[(0, 3)] = 1.5;
        m[(2, 3)] = -4.0;
        let p = dir.join("k.txt");
        write_kitti_poses(&p, &[Matrix4::identity(), m]).unwrap();
        let back = read_kitti_poses(&p).unwrap();
        assert!((back[1] - m).abs().max() < 1e-8);
        let p = dir.join("t.txt");
        write_tum_poses(&p, &[StampedPose { time: 2.0, pose: m }]).unwrap();
        let back = read_poses_auto(&p).unwrap();
        assert!((back[0].pose - m).abs().max() < 1e-8);
        assert_eq!(back[0].time, 2.0);
        let rel = relative_pose(&m, &m);
        assert!((rel - Matrix4::identity()).abs().max() < 1e-12);
    }

    #[test]
    fn bad_lines_are_located() {
        let t = "1 0 0 0 0 1 0 0 0 0 1 0\n1 0 0 0 0 1 0 0 0 0 1\n";
        let e = parse_kitti_poses(t, Path::new("p.txt"))
            .unwrap_err()
            .to_string();
        assert!(e.contains("p.txt:2") && e.contains("12"), "{e}");
        let t = "# c\n1 0 0 0 0 1 0 zz 0 0 1 0\n";
        let e = parse_kitti_poses(t, Path::new("p.txt"))
            .unwrap_err()
            .to_string();
        assert!(e.contains("p.txt:2") && e.contains("zz"), "{e}");
        let e = parse_tum_poses("0 1 2 3 0 0 0 0\n", Path::new("t.txt"))
            .unwrap_err()
            .to_string();
        assert!(e.contains("t.txt:1") && e.contains("quaternion"), "{e}");
        let t = "1 0 0 0 0 1 0 0 0 0 1 0\n2 0 0 0 0 2 0 0 0 0 2 0\n";
        let e = parse_kitti_poses(t, Path::new("p.txt"))
            .unwrap_err()
            .to_string();
        assert!(e.contains("p.txt:2") && e.contains("not a rotation"), "{e}");
    }
}
