//! KITTI calibration files: `calib_cam_to_cam.txt`, `calib_velo_to_cam.txt` (raw drives) and the
//! odometry `calib.txt` (spec §6.1, §6.5).
//!
//! Format: one `key: values` per line, floats separated by white space. Values that are not all
//! numbers (e.g. `calib_time: 09-Jan-2012 13:57:47`) are kept as text, like Monodepth2's
//! `read_calib_file`. Every entry remembers its line so that a bad value is reported as
//! `file:line: key …`.
//!
//! Matrices are validated when they are read, by what KITTI's key names say they are, so that a
//! broken file fails at load time naming its line instead of producing empty or mirrored ground
//! truth later: every value finite; a projection (`P…`, `P_rect_…`) has positive focal lengths
//! and the bottom row `0 0 1 ·`; a rotation (`R`, `R_rect_…`, `R_0…`) and the rotation part of
//! `Tr` are orthonormal within [`ROTATION_TOLERANCE`] with determinant +1; an image size
//! (`S_rect_…`) is at most [`MAX_IMAGE_SIDE`] pixels a side and [`MAX_IMAGE_PIXELS`] in all.

use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use nalgebra::{Matrix3, Matrix3x4, Matrix4, Vector3};

use crate::camera::Intrinsics;
use crate::error::{Error, Result};

/// Largest accepted image side in pixels (KITTI's are 1242×375); a larger size in a calibration
/// file is a typo or corruption, and believing it would mean allocating maps of that size.
pub const MAX_IMAGE_SIDE: usize = 16_384;

/// Largest accepted image area in pixels (64 Mpx: one f32 depth map of it is 256 MB).
pub const MAX_IMAGE_PIXELS: usize = 1 << 26;

/// Largest `max |RᵀR − I|` accepted for a rotation; KITTI's files are printed to 7 digits, a
/// scaled or sheared matrix is far beyond this.
pub const ROTATION_TOLERANCE: f64 = 1e-3;

/// Why `r` is not a rotation (orthonormal within [`ROTATION_TOLERANCE`], determinant +1), if it
/// is not one.
pub fn rotation_problem(r: &Matrix3<f64>) -> Option<String> {
    if r.iter().any(|x| !x.is_finite()) {
        return Some("has a non-finite value".into());
    }
    let err = (r.transpose() * r - Matrix3::identity()).abs().max();
    if err > ROTATION_TOLERANCE {
        return Some(format!(
            "is not a rotation: max |RᵀR − I| = {err:.3e} (tolerance {ROTATION_TOLERANCE:e})"
        ));
    }
    let det = r.determinant();
    if det < 0.0 {
        return Some(format!(
            "is a reflection, not a rotation (determinant {det:.4})"
        ));
    }
    None
}

/// Why `(width, height)` is not an image size this crate accepts, if it is not one.
pub fn image_size_problem(width: usize, height: usize) -> Option<String> {
    if width == 0 || height == 0 {
        return Some(format!("{width}×{height} is empty"));
    }
    if width > MAX_IMAGE_SIDE || height > MAX_IMAGE_SIDE || width * height > MAX_IMAGE_PIXELS {
        let gb = (width as f64) * (height as f64) * 4.0 / 1e9;
        return Some(format!(
            "{width}×{height} is larger than accepted (at most {MAX_IMAGE_SIDE} px a side and \
             {MAX_IMAGE_PIXELS} px in all; one float map of it would take {gb:.1} GB)"
        ));
    }
    None
}

/// One `key: value` line.
#[derive(Clone, Debug, PartialEq)]
pub struct CalibEntry {
    pub key: String,
    /// The raw text after the colon, trimmed.
    pub text: String,
    /// The parsed numbers, or `None` if some token is not a number.
    pub values: Option<Vec<f64>>,
    /// 1-based line number in the file.
    pub line: usize,
}

/// A parsed calibration file; entries in file order (a repeated key: the last one wins, as in a
/// Python dict).
#[derive(Clone, Debug, PartialEq)]
pub struct CalibFile {
    pub path: PathBuf,
    pub entries: Vec<CalibEntry>,
}

impl CalibFile {
    /// Reads and parses a calibration file.
    pub fn read(path: &Path) -> Result<CalibFile> {
        let text = std::fs::read_to_string(path).map_err(|e| Error::io(path, e))?;
        CalibFile::parse(&text, path)
    }

    /// Parses calibration text; `path` is only used in error messages.
    pub fn parse(text: &str, path: &Path) -> Result<CalibFile> {
        let mut entries = Vec::new();
        for (i, raw) in text.lines().enumerate() {
            let line = raw.trim();
            if line.is_empty() || line.starts_with('#') {
                continue;
            }
            let Some((key, value)) = line.split_once(':') else {
                return Err(Error::parse(
                    path,
                    i + 1,
                    format!("expected `key: values`, got {line:?}"),
                ));
            };
            let value = value.trim();
            let values: Option<Vec<f64>> = value
                .split_whitespace()
                .map(|t| t.parse::<f64>().ok())
                .collect();
            entries.push(CalibEntry {
                key: key.trim().to_string(),
                text: value.to_string(),
                values,
                line: i + 1,
            });
        }
        Ok(CalibFile {
            path: path.to_path_buf(),
            entries,
        })
    }

    /// The entry for `key` (the last one if repeated).
    pub fn entry(&self, key: &str) -> Option<&CalibEntry> {
        self.entries.iter().rev().find(|e| e.key == key)
    }

    /// Exactly `n` numbers under `key`, or an error naming the file, line and value.
    pub fn floats(&self, key: &str, n: usize) -> Result<Vec<f64>> {
        let e = self.entry(key).ok_or_else(|| {
            Error::parse(
                &self.path,
                0,
                format!("missing key `{key}` (need {n} numbers)"),
            )
        })?;
        match &e.values {
            Some(v) if v.len() == n => Ok(v.clone()),
            Some(v) => Err(Error::parse(
                &self.path,
                e.line,
                format!("`{key}` needs {n} numbers, got {}: {:?}", v.len(), e.text),
            )),
            None => {
                let bad = e
                    .text
                    .split_whitespace()
                    .find(|t| t.parse::<f64>().is_err())
                    .unwrap_or("");
                Err(Error::parse(
                    &self.path,
                    e.line,
                    format!("`{key}`: {bad:?} is not a number (value {:?})", e.text),
                ))
            }
        }
    }

    /// An error at the line of `key`.
    fn invalid(&self, key: &str, why: impl std::fmt::Display) -> Error {
        let e = self.entry(key);
        Error::parse(
            &self.path,
            e.map_or(0, |e| e.line),
            format!("`{key}` {why} (value {:?})", e.map_or("", |e| &e.text)),
        )
    }

    /// `n` numbers under `key`, all finite.
    fn finite(&self, key: &str, n: usize) -> Result<Vec<f64>> {
        let v = self.floats(key, n)?;
        if let Some(x) = v.iter().find(|x| !x.is_finite()) {
            return Err(self.invalid(key, format!("has a non-finite value {x}")));
        }
        Ok(v)
    }

    /// A 3×4 row-major matrix under `key`, validated by its name: a projection (`P…`) needs
    /// positive focal lengths and the bottom row `0 0 1 ·`; `Tr` needs a rotation on the left.
    pub fn mat3x4(&self, key: &str) -> Result<Matrix3x4<f64>> {
        let m = Matrix3x4::from_row_slice(&self.finite(key, 12)?);
        if key.starts_with('P') {
            if !(m[(0, 0)] > 0.0 && m[(1, 1)] > 0.0) {
                return Err(self.invalid(
                    key,
                    format!(
                        "is not a camera projection: focal lengths fx = {}, fy = {} must be positive",
                        m[(0, 0)],
                        m[(1, 1)]
                    ),
                ));
            }
            let bottom = [m[(2, 0)], m[(2, 1)], m[(2, 2)] - 1.0];
            if bottom.iter().any(|x| x.abs() > 1e-3) {
                return Err(self.invalid(
                    key,
                    "is not a rectified projection: its bottom row must be `0 0 1 t`",
                ));
            }
        } else if key == "Tr" {
            let r: Matrix3<f64> = m.fixed_view::<3, 3>(0, 0).into();
            if let Some(why) = rotation_problem(&r) {
                return Err(self.invalid(key, format!("(rigid transform): rotation part {why}")));
            }
        }
        Ok(m)
    }

    /// A 3×3 row-major matrix under `key`; a rotation by its name (`R`, `R_rect_…`, `R_0…`) must
    /// be one (orthonormal, determinant +1).
    pub fn mat3(&self, key: &str) -> Result<Matrix3<f64>> {
        let m = Matrix3::from_row_slice(&self.finite(key, 9)?);
        let is_rotation = key == "R" || key.starts_with("R_");
        if is_rotation && let Some(why) = rotation_problem(&m) {
            return Err(self.invalid(key, why));
        }
        Ok(m)
    }

    /// A translation (3 finite numbers) under `key`.
    pub fn vec3(&self, key: &str) -> Result<Vector3<f64>> {
        let t = self.finite(key, 3)?;
        Ok(Vector3::new(t[0], t[1], t[2]))
    }

    /// An image size `W H` under `key` (e.g. `S_rect_02`), as positive integers.
    pub fn size(&self, key: &str) -> Result<(usize, usize)> {
        let v = self.floats(key, 2)?;
        let line = self.entry(key).map(|e| e.line).unwrap_or(0);
        let to_dim = |x: f64| -> Result<usize> {
            if x.is_finite() && x >= 1.0 && x.fract() == 0.0 && x < 1e6 {
                Ok(x as usize)
            } else {
                Err(Error::parse(
                    &self.path,
                    line,
                    format!("`{key}`: {x} is not a valid image dimension"),
                ))
            }
        };
        let (w, h) = (to_dim(v[0])?, to_dim(v[1])?);
        if let Some(why) = image_size_problem(w, h) {
            return Err(self.invalid(key, format!("image size {why}")));
        }
        Ok((w, h))
    }

    /// Fails unless `S_rect_<cam>` (when the file has it) is the size of the images it describes.
    pub fn check_image_size(&self, key: &str, image: &Path, size: (usize, usize)) -> Result<()> {
        if self.entry(key).is_none() {
            return Ok(());
        }
        let s = self.size(key)?;
        if s != size {
            return Err(self.invalid(
                key,
                format!(
                    "says {}×{} but image {} is {}×{}",
                    s.0,
                    s.1,
                    image.display(),
                    size.0,
                    size.1
                ),
            ));
        }
        Ok(())
    }
}

/// The 0-based pixel intrinsics of a KITTI projection matrix (`P_rect_0c` of
/// `calib_cam_to_cam.txt`, `P2`/`P3` of an odometry `calib.txt`). KITTI's matrices project to
/// MATLAB's 1-based pixel coordinates (the devkit; `generate_depth_map` subtracts 1, spec §6.3)
/// while every tcdepth pixel coordinate is 0-based (spec §0), so the principal point moves by −1
/// here, the one place a KITTI matrix becomes intrinsics. (`tcdepth synth` writes its 0-based
/// rendering camera as `cx + 1, cy + 1` for the same reason.)
pub fn intrinsics_from_projection(p: &Matrix3x4<f64>) -> Intrinsics {
    Intrinsics {
        fx: p[(0, 0)],
        fy: p[(1, 1)],
        cx: p[(0, 2)] - 1.0,
        cy: p[(1, 2)] - 1.0,
    }
}

/// Reads a camera's pixel intrinsics from a file: a KITTI raw `calib_cam_to_cam.txt`
/// (`P_rect_02`), an odometry `calib.txt` (`P2`), or `fx fy cx cy` / a 3×3 K (a folder data set's
/// `intrinsics.txt`, [`crate::data::folder::parse_intrinsics`]).
///
/// # Errors
/// I/O and parse errors naming the file.
pub fn read_calib_intrinsics(path: &Path) -> Result<Intrinsics> {
    let text = std::fs::read_to_string(path).map_err(|e| Error::io(path, e))?;
    if let Ok(c) = CalibFile::parse(&text, path) {
        for key in ["P_rect_02", "P2"] {
            if c.entry(key).is_some() {
                let p = c.mat3x4(key)?;
                return Ok(intrinsics_from_projection(&p));
            }
        }
        if !c.entries.is_empty() {
            return Err(Error::Data(format!(
                "{}: a `key: values` calibration file without P_rect_02 or P2",
                path.display()
            )));
        }
    }
    crate::data::folder::parse_intrinsics(&text, path)
}

/// Formats numbers the way KITTI's files do (`%e`, space separated).
pub fn format_values(v: &[f64]) -> String {
    let mut s = String::new();
    for (i, x) in v.iter().enumerate() {
        if i > 0 {
            s.push(' ');
        }
        let _ = write!(s, "{x:.12e}");
    }
    s
}

/// The calibration of one raw-drive date folder, as generate_depth_map and the loaders need it.
#[derive(Clone, Debug, PartialEq)]
pub struct KittiRawCalib {
    /// `P_rect_00..03` (3×4).
    pub p_rect: [Matrix3x4<f64>; 4],
    /// `R_rect_00` (3×3).
    pub r_rect_00: Matrix3<f64>,
    /// Image size (W, H) from `S_rect_02` (always camera 2's entry, as Monodepth2 does).
    pub size_02: (usize, usize),
    /// velo → cam0 rigid transform from `R` and `T` of `calib_velo_to_cam.txt`.
    pub velo_to_cam: Matrix4<f64>,
}

impl KittiRawCalib {
    /// Reads `<calib_dir>/calib_cam_to_cam.txt` and `<calib_dir>/calib_velo_to_cam.txt`.
    pub fn read(calib_dir: &Path) -> Result<KittiRawCalib> {
        let c2c = CalibFile::read(&calib_dir.join("calib_cam_to_cam.txt"))?;
        let v2c = CalibFile::read(&calib_dir.join("calib_velo_to_cam.txt"))?;
        Self::from_files(&c2c, &v2c)
    }

    /// Builds the calibration from parsed files.
    pub fn from_files(c2c: &CalibFile, v2c: &CalibFile) -> Result<KittiRawCalib> {
        let p_rect = [
            c2c.mat3x4("P_rect_00")?,
            c2c.mat3x4("P_rect_01")?,
            c2c.mat3x4("P_rect_02")?,
            c2c.mat3x4("P_rect_03")?,
        ];
        let r = v2c.mat3("R")?;
        let t = v2c.vec3("T")?;
        Ok(KittiRawCalib {
            p_rect,
            r_rect_00: c2c.mat3("R_rect_00")?,
            size_02: c2c.size("S_rect_02")?,
            velo_to_cam: rigid(&r, &t),
        })
    }

    /// `P_rect_0c · R_rect_00 · T_velo2cam` (3×4), the projection of generate_depth_map.
    ///
    /// # Panics
    /// If `cam > 3`.
    pub fn velo_to_image(&self, cam: usize) -> Matrix3x4<f64> {
        assert!(cam < 4, "velo_to_image: camera {cam} (expected 0..3)");
        let mut r_rect = Matrix4::identity();
        r_rect
            .fixed_view_mut::<3, 3>(0, 0)
            .copy_from(&self.r_rect_00);
        self.p_rect[cam] * r_rect * self.velo_to_cam
    }
}

/// A 4×4 rigid transform from R and t.
pub fn rigid(r: &Matrix3<f64>, t: &Vector3<f64>) -> Matrix4<f64> {
    let mut m = Matrix4::identity();
    m.fixed_view_mut::<3, 3>(0, 0).copy_from(r);
    m.fixed_view_mut::<3, 1>(0, 3).copy_from(t);
    m
}

/// Writes a `calib_cam_to_cam.txt` in KITTI's layout (all four cameras share `size`, K and R;
/// `p_rect[c]` as given). Used by `tcdepth synth`.
pub fn write_cam_to_cam(
    path: &Path,
    size: (usize, usize),
    p_rect: &[Matrix3x4<f64>; 4],
) -> Result<()> {
    let mut s = String::from("calib_time: 01-Jan-2000 00:00:00\ncorner_dist: 9.950000e-02\n");
    let eye3 = [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0];
    for (c, p) in p_rect.iter().enumerate() {
        let k = [
            p[(0, 0)],
            0.0,
            p[(0, 2)],
            0.0,
            p[(1, 1)],
            p[(1, 2)],
            0.0,
            0.0,
            1.0,
        ];
        let tx = p[(0, 3)] / p[(0, 0)];
        let _ = writeln!(
            s,
            "S_{c:02}: {}",
            format_values(&[size.0 as f64, size.1 as f64])
        );
        let _ = writeln!(s, "K_{c:02}: {}", format_values(&k));
        let _ = writeln!(s, "D_{c:02}: {}", format_values(&[0.0; 5]));
        let _ = writeln!(s, "R_{c:02}: {}", format_values(&eye3));
        let _ = writeln!(s, "T_{c:02}: {}", format_values(&[tx, 0.0, 0.0]));
        let _ = writeln!(
            s,
            "S_rect_{c:02}: {}",
            format_values(&[size.0 as f64, size.1 as f64])
        );
        let _ = writeln!(s, "R_rect_{c:02}: {}", format_values(&eye3));
        let row: Vec<f64> = (0..3)
            .flat_map(|i| (0..4).map(move |j| (i, j)))
            .map(|(i, j)| p[(i, j)])
            .collect();
        let _ = writeln!(s, "P_rect_{c:02}: {}", format_values(&row));
    }
    std::fs::write(path, s).map_err(|e| Error::io(path, e))
}

/// Writes a `calib_velo_to_cam.txt` (R, T of velo → cam0).
pub fn write_velo_to_cam(path: &Path, velo_to_cam: &Matrix4<f64>) -> Result<()> {
    let r: Vec<f64> = (0..3)
        .flat_map(|i| (0..3).map(move |j| (i, j)))
        .map(|(i, j)| velo_to_cam[(i, j)])
        .collect();
    let t: Vec<f64> = (0..3).map(|i| velo_to_cam[(i, 3)]).collect();
    let s = format!(
        "calib_time: 01-Jan-2000 00:00:00\nR: {}\nT: {}\ndelta_f: 0.000000e+00 0.000000e+00\ndelta_c: 0.000000e+00 0.000000e+00\n",
        format_values(&r),
        format_values(&t)
    );
    std::fs::write(path, s).map_err(|e| Error::io(path, e))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parses_numbers_and_keeps_text() {
        let t = "calib_time: 09-Jan-2012 13:57:47\nS_rect_02: 1.242000e+03 3.750000e+02\n\nR: 1 0 0 0 1 0 0 0 1\n";
        let c = CalibFile::parse(t, Path::new("c.txt")).unwrap();
        assert_eq!(c.entry("calib_time").unwrap().values, None);
        assert_eq!(c.size("S_rect_02").unwrap(), (1242, 375));
        assert_eq!(c.mat3("R").unwrap(), Matrix3::identity());
        assert_eq!(c.entry("R").unwrap().line, 4);
    }

    #[test]
    fn invalid_matrices_and_sizes_are_refused_with_their_line() {
        let p = "P_rect_02: 700 0 600 0 0 700 180 0 0 0 1 0\n";
        let eye = "R_rect_00: 1 0 0 0 1 0 0 0 1\n";
        let ok = CalibFile::parse(
            &format!("{p}{eye}S_rect_02: 1242 375\n"),
            Path::new("c.txt"),
        )
        .unwrap();
        assert!(ok.mat3x4("P_rect_02").is_ok() && ok.mat3("R_rect_00").is_ok());
        for (text, key, want) in [
            (
                "P_rect_02: nan 0 600 0 0 700 180 0 0 0 1 0",
                "P_rect_02",
                "non-finite",
            ),
            (
                "P_rect_02: -700 0 600 0 0 700 180 0 0 0 1 0",
                "P_rect_02",
                "focal",
            ),
            ("P_rect_02: 0 0 0 0 0 0 0 0 0 0 0 0", "P_rect_02", "focal"),
            (
                "R_rect_00: 2 0 0 0 2 0 0 0 2",
                "R_rect_00",
                "not a rotation",
            ),
            ("R: 1 0 0 0 1 0 0 0 -1", "R", "reflection"),
            ("Tr: 2 0 0 0 0 2 0 0 0 0 2 0", "Tr", "rotation part"),
            (
                "S_rect_02: 999999 999999",
                "S_rect_02",
                "larger than accepted",
            ),
        ] {
            let c = CalibFile::parse(&format!("x: 1\n{text}\n"), Path::new("c.txt")).unwrap();
            let e = match key {
                "S_rect_02" => c.size(key).map(|_| ()),
                k if k.starts_with('P') || k == "Tr" => c.mat3x4(key).map(|_| ()),
                _ => c.mat3(key).map(|_| ()),
            }
            .unwrap_err()
            .to_string();
            assert!(e.contains("c.txt:2") && e.contains(want), "{text}: {e}");
        }
        let e = ok
            .check_image_size("S_rect_02", Path::new("i.png"), (640, 192))
            .unwrap_err()
            .to_string();
        assert!(e.contains("c.txt:3") && e.contains("i.png"), "{e}");
    }

    #[test]
    fn bad_values_name_file_line_and_value() {
        let t = "R: 1 0 0 0 1 0 0 0\nT: 0 x 0\nno colon here\n";
        let e = CalibFile::parse(t, Path::new("v.txt"))
            .unwrap_err()
            .to_string();
        assert!(e.contains("v.txt:3"), "{e}");
        let c = CalibFile::parse("R: 1 0 0 0 1 0 0 0\nT: 0 x 0\n", Path::new("v.txt")).unwrap();
        let e = c.mat3("R").unwrap_err().to_string();
        assert!(e.contains("v.txt:1") && e.contains("9 numbers"), "{e}");
        let e = c.floats("T", 3).unwrap_err().to_string();
        assert!(e.contains("v.txt:2") && e.contains("\"x\""), "{e}");
        let e = c.floats("P_rect_02", 12).unwrap_err().to_string();
        assert!(e.contains("P_rect_02"), "{e}");
    }

    #[test]
    fn intrinsics_from_calib_files() {
        let scratch = tempfile::tempdir().unwrap();
        let dir = scratch.path();
        let odo = dir.join("calib.txt");
        std::fs::write(
            &odo,
            "P0: 700 0 600 0 0 700 180 0 0 0 1 0\nP2: 718 0 607 45 0 718 185 0 0 0 1 0\n",
        )
        .unwrap();
        let k = read_calib_intrinsics(&odo).unwrap();
        // KITTI's matrices hold the 1-based principal point (intrinsics_from_projection)
        assert_eq!((k.fx, k.fy, k.cx, k.cy), (718.0, 718.0, 606.0, 184.0));
        let plain = dir.join("intrinsics.txt");
        std::fs::write(&plain, "500 510 320 240\n").unwrap();
        assert_eq!(read_calib_intrinsics(&plain).unwrap().fy, 510.0);
        let other = dir.join("other.txt");
        std::fs::write(&other, "foo: 1 2 3\n").unwrap();
        let e = read_calib_intrinsics(&other).unwrap_err().to_string();
        assert!(e.contains("other.txt") && e.contains("P_rect_02"), "{e}");
    }
}
