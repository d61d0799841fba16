//! View synthesis on data nobody here made: the ViSP "Castle-simu" sequence (rendered frames with
//! true depth and camera poses; `tests/data/visp-castle-simu/PROVENANCE.geometry.md`).
//!
//! Warping the source frame into the target frame with the true depth and pose must reproduce the
//! target image far better than not warping, and warping the source depth with `depth_warp` must
//! match the target depth. This exercises back-projection, projection, pose composition and
//! inversion, depth warping and `grid_sample` together.
//!
//! Conventions (data README): `CameraPose/Camera_NNN.txt` is `cMo` (object → colour camera);
//! the depth camera is the colour camera translated by (−0.05, 0, 0): `dMo = dMc·cMo`,
//! `dMc = translation(−0.05, 0, 0)`; both cameras have fx = fy = 700, cx = 320, cy = 240
//! (`Config/chateau*.xml`). `Depth/Depth_NNNN.bin`: i32 height, i32 width, then H·W u16,
//! metres = raw / 32768, 0 = no depth.

use std::path::{Path, PathBuf};

use nalgebra::Matrix4;
use tcdepth::camera::{Intrinsics, matrix_to_tensor};
use tcdepth::geometry::{self, Padding};
use tcdepth::tensor::image_io::load_gray;
use tcdepth::{Error, Result, Tape, Tensor};

/// (target, source) frame pair used by the test.
const TARGET: usize = 10;
const SOURCE: usize = 1;

fn data_dir() -> PathBuf {
    std::env::var_os("TCDEPTH_CASTLE_DIR")
        .map(PathBuf::from)
        .unwrap_or_else(|| {
            Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/data/visp-castle-simu")
        })
}

fn load_depth(path: &Path) -> Result<Tensor> {
    let b = std::fs::read(path).map_err(|e| Error::io(path, e))?;
    if b.len() < 8 {
        return Err(Error::Data(format!("{}: too short", path.display())));
    }
    let h = i32::from_le_bytes([b[0], b[1], b[2], b[3]]);
    let w = i32::from_le_bytes([b[4], b[5], b[6], b[7]]);
    if h <= 0 || w <= 0 || b.len() != 8 + 2 * (h as usize) * (w as usize) {
        return Err(Error::Data(format!(
            "{}: header {h}×{w} does not match {} bytes",
            path.display(),
            b.len()
        )));
    }
    let d = b[8..]
        .chunks_exact(2)
        .map(|c| u16::from_le_bytes([c[0], c[1]]) as f32 / 32768.0)
        .collect();
    Ok(Tensor::from_vec(&[1, 1, h as usize, w as usize], d))
}

fn load_pose(path: &Path) -> Result<Matrix4<f64>> {
    let text = std::fs::read_to_string(path).map_err(|e| Error::io(path, e))?;
    let mut v = Vec::new();
    for (ln, line) in text.lines().enumerate() {
        for tok in line.split_whitespace() {
            v.push(
                tok.parse::<f64>()
                    .map_err(|e| Error::parse(path, ln + 1, format!("{tok}: {e}")))?,
            );
        }
    }
    if v.len() != 16 {
        return Err(Error::parse(
            path,
            1,
            format!("{} numbers, expected 16", v.len()),
        ));
    }
    Ok(Matrix4::from_row_slice(&v))
}

fn translation(x: f64, y: f64, z: f64) -> Matrix4<f64> {
    let mut m = Matrix4::identity();
    m[(0, 3)] = x;
    m[(1, 3)] = y;
    m[(2, 3)] = z;
    m
}

struct Frame {
    image: Tensor,
    depth: Tensor,
    c_m_o: Matrix4<f64>,
}

fn frame(dir: &Path, i: usize) -> Result<Frame> {
    let image = load_gray(&dir.join(format!("Images/Image_{i:04}.pgm")))?;
    let s = image.shape().to_vec();
    Ok(Frame {
        image: image.reshape(&[1, 1, s[1], s[2]]),
        depth: load_depth(&dir.join(format!("Depth/Depth_{i:04}.bin")))?,
        c_m_o: load_pose(&dir.join(format!("CameraPose/Camera_{i:03}.txt")))?,
    })
}

/// Mean |a − b| over the pixels where `mask` is 1.
fn masked_l1(a: &Tensor, b: &Tensor, mask: &[bool]) -> f64 {
    let (mut s, mut n) = (0.0f64, 0usize);
    for ((&x, &y), &m) in a.data().iter().zip(b.data()).zip(mask) {
        if m {
            s += (x - y).abs() as f64;
            n += 1;
        }
    }
    s / n.max(1) as f64
}

fn in_view(grid: &Tensor, i: usize) -> bool {
    let (x, y) = (grid.data()[2 * i], grid.data()[2 * i + 1]);
    x.abs() <= 1.0 && y.abs() <= 1.0
}

#[test]
fn true_depth_and_pose_warp_reproduces_the_target() -> Result<()> {
    let dir = data_dir();
    let (tgt, src) = (frame(&dir, TARGET)?, frame(&dir, SOURCE)?);
    let s = tgt.depth.shape().to_vec();
    let (h, w) = (s[2], s[3]);
    assert_eq!(tgt.image.shape(), &[1, 1, h, w]);
    let cam = Intrinsics::new(700.0, 700.0, 320.0, 240.0);
    let d_m_c = translation(-0.05, 0.0, 0.0);
    let c_m_d = tcdepth::camera::rigid_inverse(&d_m_c);
    // Points of the target depth camera → target / source colour cameras.
    let d_m_o_tgt = d_m_c * tgt.c_m_o;
    let to_src = src.c_m_o * tcdepth::camera::rigid_inverse(&d_m_o_tgt);

    let tape = Tape::new();
    let depth = tape.leaf(tgt.depth.clone());
    let k = tape.constant(cam.k_tensor(1));
    let inv_k = tape.constant(cam.inv_k_tensor(1));
    let t_tgt = tape.constant(matrix_to_tensor(&c_m_d, 1));
    let t_src = tape.leaf(matrix_to_tensor(&to_src, 1));
    let pts = geometry::backproject(depth, inv_k);
    let grid_tgt = geometry::project(pts, k, t_tgt, h, w);
    let grid_src = geometry::project(pts, k, t_src, h, w);
    let img_tgt = tape.constant(tgt.image.clone());
    let img_src = tape.constant(src.image.clone());
    // The photometric call site of the reference: border padding, align_corners = true.
    let target = img_tgt.grid_sample(grid_tgt, Padding::Border, true);
    let warped = img_src.grid_sample(grid_src, Padding::Border, true);
    let unwarped = img_src.grid_sample(grid_tgt, Padding::Border, true);

    let (gt, gsrc) = (grid_tgt.to_tensor(), grid_src.to_tensor());
    let valid: Vec<bool> = (0..h * w)
        .map(|i| tgt.depth.data()[i] > 0.0 && in_view(&gt, i) && in_view(&gsrc, i))
        .collect();
    let n_valid = valid.iter().filter(|&&v| v).count();
    assert!(n_valid > h * w / 20, "only {n_valid} valid pixels");
    let e_warp = masked_l1(&target.to_tensor(), &warped.to_tensor(), &valid);
    let e_none = masked_l1(&target.to_tensor(), &unwarped.to_tensor(), &valid);
    let ratio = e_none / e_warp;
    println!(
        "castle {SOURCE}→{TARGET}: L1 without warping {e_none:.5}, with true depth+pose {e_warp:.5}, ratio {ratio:.2} over {n_valid} px"
    );
    assert!(
        ratio > 4.0,
        "warping with the true depth and pose should cut the error far more: {e_none:.5} → {e_warp:.5} (ratio {ratio:.2})"
    );

    // Gradients reach the depth and the pose through the whole chain.
    let mask = Tensor::from_vec(
        &[1, 1, h, w],
        valid.iter().map(|&v| v as u8 as f32).collect(),
    );
    let loss = (warped - target).abs().mask_mul(&mask).sum();
    let grads = tape.backward(loss);
    let gd = grads.get(depth).expect("depth gradient");
    let gtp = grads.get(t_src).expect("pose gradient");
    assert!(gd.all_finite() && gd.abs_max() > 0.0);
    assert!(gtp.all_finite() && gtp.abs_max() > 0.0);
    Ok(())
}

#[test]
fn depth_warp_matches_the_other_depth_map() -> Result<()> {
    // Warp the source depth into the target depth camera and compare with the target depth
    // sampled at the projections (README: ~0.02 % median relative error).
    let dir = data_dir();
    let (tgt, src) = (frame(&dir, TARGET)?, frame(&dir, SOURCE)?);
    let s = src.depth.shape().to_vec();
    let (h, w) = (s[2], s[3]);
    let cam = Intrinsics::new(700.0, 700.0, 320.0, 240.0);
    let d_m_c = translation(-0.05, 0.0, 0.0);
    let t = (d_m_c * tgt.c_m_o) * tcdepth::camera::rigid_inverse(&(d_m_c * src.c_m_o));
    let tape = Tape::no_grad();
    let depth = tape.leaf(src.depth.clone());
    let k = tape.constant(cam.k_tensor(1));
    let inv_k = tape.constant(cam.inv_k_tensor(1));
    let tv = tape.constant(matrix_to_tensor(&t, 1));
    let warped = geometry::depth_warp(depth, inv_k, tv).to_tensor();
    let grid = geometry::project(geometry::backproject(depth, inv_k), k, tv, h, w);
    // Nearest-neighbour look-up avoids mixing in the zero background at silhouettes.
    let g = grid.to_tensor();
    let mut rel = Vec::new();
    for i in 0..h * w {
        if src.depth.data()[i] <= 0.0 || !in_view(&g, i) {
            continue;
        }
        let x = ((g.data()[2 * i] + 1.0) / 2.0 * (w - 1) as f32).round() as usize;
        let y = ((g.data()[2 * i + 1] + 1.0) / 2.0 * (h - 1) as f32).round() as usize;
        let d = tgt.depth.data()[y * w + x];
        if d > 0.0 {
            rel.push(((warped.data()[i] - d) / d).abs());
        }
    }
    rel.sort_by(f32::total_cmp);
    let med = rel[rel.len() / 2];
    println!(
        "castle depth {SOURCE}→{TARGET}: median relative error {med:.2e} over {} px",
        rel.len()
    );
    assert!(rel.len() > h * w / 20);
    assert!(med < 5e-3, "median relative depth error {med}");
    Ok(())
}
