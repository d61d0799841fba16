//! ViSP's simulated "Castle" sequence (Debian `visp-images-data`, `mbt-depth/Castle-simu`) and its
//! conversion to an own-video folder (see [`crate::data::folder`]).
//!
//! Source formats: `Images/Image_NNNN.pgm` (grey); `Depth/Depth_NNNN.bin` = i32 height, i32 width
//! (little-endian), then H×W u16, metres = raw / 32768, 0 = none; `CameraPose/Camera_NNN.txt` = 4×4
//! cMo (object → colour camera); `Config/chateau.xml` `<camera><px><py><u0><v0>`. The depth camera
//! is the colour camera translated by (−0.05, 0, 0) (`dMc`), so the converter re-projects every
//! depth pixel into the colour camera (same z, u shifted by fx·0.05/z; nearest pixel, nearest depth
//! wins) to make depth and image pixel-aligned, as the folder format requires.

use std::path::Path;

use crate::camera::Intrinsics;
use crate::data::poses::{read_matrix4_text, rigid_inverse, write_kitti_poses};
use crate::error::{Error, Result};

/// Raw u16 → metres.
pub const VISP_DEPTH_SCALE: f64 = 32768.0;
/// Depth camera x position in the colour camera frame.
pub const VISP_DEPTH_CAM_X: f64 = -0.05;

/// A ViSP depth map: (width, height, raw u16 values).
pub fn read_visp_depth(path: &Path) -> Result<(usize, usize, Vec<u16>)> {
    let b = std::fs::read(path).map_err(|e| Error::io(path, e))?;
    if b.len() < 8 {
        return Err(Error::Data(format!(
            "{}: too short for a ViSP depth header",
            path.display()
        )));
    }
    let h = i32::from_le_bytes(b[0..4].try_into().unwrap());
    let w = i32::from_le_bytes(b[4..8].try_into().unwrap());
    if h <= 0 || w <= 0 || b.len() != 8 + 2 * (h as usize) * (w as usize) {
        return Err(Error::Data(format!(
            "{}: header says {w}×{h} but the file has {} bytes",
            path.display(),
            b.len()
        )));
    }
    let v = b[8..]
        .chunks_exact(2)
        .map(|c| u16::from_le_bytes([c[0], c[1]]))
        .collect();
    Ok((w as usize, h as usize, v))
}

/// Reads `<camera><px/><py/><u0/><v0/></camera>` from a ViSP config XML.
pub fn read_visp_intrinsics(path: &Path) -> Result<Intrinsics> {
    let t = std::fs::read_to_string(path).map_err(|e| Error::io(path, e))?;
    let cam = t
        .find("<camera>")
        .map(|i| &t[i..])
        .ok_or_else(|| Error::Data(format!("{}: no <camera> element", path.display())))?;
    let get = |tag: &str| -> Result<f64> {
        let open = format!("<{tag}>");
        let i = cam
            .find(&open)
            .ok_or_else(|| Error::Data(format!("{}: no <{tag}> in <camera>", path.display())))?;
        let rest = &cam[i + open.len()..];
        let v = rest.split('<').next().unwrap_or("").trim();
        let line = t[..t.len() - cam.len() + i].lines().count();
        v.parse()
            .map_err(|_| Error::parse(path, line, format!("<{tag}> {v:?} is not a number")))
    };
    Ok(Intrinsics {
        fx: get("px")?,
        fy: get("py")?,
        cx: get("u0")?,
        cy: get("v0")?,
    })
}

/// Converts frames `first..=last` (1-based, as in the file names) of a Castle-simu folder into an
/// own-video folder at `dst`: `images/` (the PGMs, copied), `intrinsics.txt`, `poses.txt`
/// (KITTI lines, camera → object = cMo⁻¹), `depth/*.png` (raw u16 re-projected into the colour
/// camera) with `depth/scale.txt` = 32768.
pub fn visp_castle_to_folder(src: &Path, dst: &Path, first: usize, last: usize) -> Result<usize> {
    let k = read_visp_intrinsics(&src.join("Config/chateau.xml"))?;
    for d in ["images", "depth"] {
        std::fs::create_dir_all(dst.join(d)).map_err(|e| Error::io(dst.join(d), e))?;
    }
    std::fs::write(
        dst.join("intrinsics.txt"),
        format!(
            "# from Config/chateau.xml\n{} {} {} {}\n",
            k.fx, k.fy, k.cx, k.cy
        ),
    )
    .map_err(|e| Error::io(dst.join("intrinsics.txt"), e))?;
    std::fs::write(dst.join("depth/scale.txt"), format!("{VISP_DEPTH_SCALE}\n"))
        .map_err(|e| Error::io(dst.join("depth/scale.txt"), e))?;
    let mut poses = Vec::new();
    for i in first..=last {
        let img = src.join(format!("Images/Image_{i:04}.pgm"));
        let out = dst.join(format!("images/frame_{i:04}.pgm"));
        std::fs::copy(&img, &out).map_err(|e| Error::io(&img, e))?;
        let cmo = read_matrix4_text(&src.join(format!("CameraPose/Camera_{i:03}.txt")))?;
        poses.push(rigid_inverse(&cmo));
        let (w, h, raw) = read_visp_depth(&src.join(format!("Depth/Depth_{i:04}.bin")))?;
        let mut out = vec![0u16; w * h];
        for v in 0..h {
            for u in 0..w {
                let r = raw[v * w + u];
                if r == 0 {
                    continue;
                }
                let z = r as f64 / VISP_DEPTH_SCALE;
                // X_c = X_d − VISP_DEPTH_CAM_X (pure x translation): u_c = u_d − fx·Δx / z.
                let uc = (u as f64 - k.fx * VISP_DEPTH_CAM_X / z).round();
                if uc < 0.0 || uc >= w as f64 {
                    continue;
                }
                let o = &mut out[v * w + uc as usize];
                if *o == 0 || r < *o {
                    *o = r;
                }
            }
        }
        let img: image::ImageBuffer<image::Luma<u16>, Vec<u16>> =
            image::ImageBuffer::from_raw(w as u32, h as u32, out).expect("size");
        let p = dst.join(format!("depth/frame_{i:04}.png"));
        img.save(&p).map_err(|e| Error::Image {
            path: p.clone(),
            reason: e.to_string(),
        })?;
    }
    write_kitti_poses(&dst.join("poses.txt"), &poses)?;
    Ok(last + 1 - first)
}
