//! Kernel-vs-scalar and semantic tests of grid_sample, padding and the geometry helpers
//! (spec §2.10, §3, Appendix B).

use tcdepth::autograd::ops::grid_sample::{self as gs, Padding};
use tcdepth::camera::{Intrinsics, KITTI_NORMALISED, matrix_to_tensor};
use tcdepth::geometry::{self, PoseRotation};
use tcdepth::tensor::kernels::grid_sample as k;
use tcdepth::tensor::kernels::simd::{Isa, with_isa};
use tcdepth::{Tape, Tensor};

fn dims(n: usize, c: usize, hi: usize, wi: usize, ho: usize, wo: usize) -> k::Dims {
    k::Dims {
        n,
        c,
        hi,
        wi,
        ho,
        wo,
    }
}

/// A grid reaching ±1.3 (both padding rules matter) with a few exact integers and bounds.
fn grid(d: &k::Dims, seed: u64) -> Vec<f32> {
    let mut g = Tensor::rand_uniform(&[d.n * d.ho * d.wo * 2], -1.3, 1.3, seed).into_vec();
    for (i, v) in g.iter_mut().enumerate().step_by(97) {
        *v = [-1.0, 1.0, 0.0, -0.5][i % 4];
    }
    g
}

#[test]
fn grid_sample_matches_reference_on_every_isa_and_thread_count() {
    let d = dims(2, 3, 37, 129, 41, 133);
    let img = Tensor::rand_uniform(&[d.n * d.c * d.hi * d.wi], -1.0, 1.0, 1).into_vec();
    let gr = grid(&d, 2);
    let gout = Tensor::rand_normal(&[d.n * d.c * d.ho * d.wo], 0.0, 1.0, 3).into_vec();
    for padding in [Padding::Zeros, Padding::Border] {
        for ac in [false, true] {
            let want: Vec<f64> = gs::reference(
                &d,
                &img.iter().map(|&v| v as f64).collect::<Vec<_>>(),
                &gr.iter().map(|&v| v as f64).collect::<Vec<_>>(),
                padding,
                ac,
            );
            let base = with_isa(Isa::Scalar, || k::forward(&d, &img, &gr, padding, ac));
            let err = base
                .iter()
                .zip(&want)
                .fold(0.0f64, |m, (&a, &b)| m.max((a as f64 - b).abs()));
            // f32 unnormalisation rounds the coordinate (~1e-5 px at W = 129) times image slopes ≤ 2
            assert!(
                err < 1e-4,
                "{padding:?} ac={ac}: forward vs reference {err}"
            );
            let mut gi0 = vec![0.0f32; img.len()];
            let mut gg0 = vec![0.0f32; gr.len()];
            with_isa(Isa::Scalar, || {
                k::backward(
                    &d,
                    &img,
                    &gr,
                    &gout,
                    padding,
                    ac,
                    Some(&mut gi0),
                    Some(&mut gg0),
                )
            });
            for isa in Isa::available() {
                for threads in [1, 2] {
                    let pool = rayon::ThreadPoolBuilder::new()
                        .num_threads(threads)
                        .build()
                        .unwrap();
                    pool.install(|| {
                        let f = with_isa(isa, || k::forward(&d, &img, &gr, padding, ac));
                        assert_eq!(f, base, "{isa:?}/{threads}: forward differs from scalar");
                        let mut gi = vec![0.0f32; img.len()];
                        let mut gg = vec![0.0f32; gr.len()];
                        with_isa(isa, || {
                            k::backward(
                                &d,
                                &img,
                                &gr,
                                &gout,
                                padding,
                                ac,
                                Some(&mut gi),
                                Some(&mut gg),
                            )
                        });
                        assert_eq!(gi, gi0, "{isa:?}/{threads}: image gradient differs");
                        assert_eq!(gg, gg0, "{isa:?}/{threads}: grid gradient differs");
                        // only one of the two gradients
                        let mut gg1 = vec![0.0f32; gr.len()];
                        with_isa(isa, || {
                            k::backward(&d, &img, &gr, &gout, padding, ac, None, Some(&mut gg1))
                        });
                        assert_eq!(gg1, gg0);
                    });
                }
            }
        }
    }
}

#[test]
fn big_image_gradient_split_is_deterministic() {
    // Above SPLIT_MIN the image gradient is accumulated in two pixel ranges.
    let d = dims(1, 3, 96, 320, 96, 320);
    let img = Tensor::rand_uniform(&[d.c * d.hi * d.wi], 0.0, 1.0, 4).into_vec();
    let gr = grid(&d, 5);
    let gout = Tensor::rand_normal(&[d.c * d.ho * d.wo], 0.0, 1.0, 6).into_vec();
    let run = |threads: usize| {
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .unwrap();
        pool.install(|| {
            let mut gi = vec![0.5f32; img.len()];
            k::backward(
                &d,
                &img,
                &gr,
                &gout,
                Padding::Zeros,
                true,
                Some(&mut gi),
                None,
            );
            gi
        })
    };
    let (a, b) = (run(1), run(2));
    assert_eq!(a, b);
    // accumulates onto the 0.5 already there: total equals Σ weights·gout + 0.5·len
    let mut fresh = vec![0.0f32; img.len()];
    k::backward(
        &d,
        &img,
        &gr,
        &gout,
        Padding::Zeros,
        true,
        Some(&mut fresh),
        None,
    );
    let s1: f64 = a.iter().map(|&v| v as f64).sum();
    let s0: f64 = fresh.iter().map(|&v| v as f64).sum::<f64>() + 0.5 * img.len() as f64;
    assert!((s1 - s0).abs() < 1e-2 * s0.abs().max(1.0), "{s1} vs {s0}");
}

#[test]
fn nan_and_out_of_range_follow_pytorch() {
    let d = dims(1, 1, 2, 2, 1, 4);
    let img = vec![1.0f32, 2.0, 3.0, 4.0];
    let gr = vec![
        f32::NAN,
        f32::NAN,
        0.0,
        f32::NAN,
        1e30,
        0.0,
        f32::INFINITY,
        0.0,
    ];
    let z = k::forward(&d, &img, &gr, Padding::Zeros, true);
    assert!(
        z[0].is_nan() && z[1].is_nan(),
        "zeros: NaN coordinate gives NaN ({z:?})"
    );
    assert_eq!(z[2], 0.0, "zeros: huge coordinate reads nothing");
    assert!(z[3].is_nan(), "zeros: infinite coordinate gives NaN");
    let b = k::forward(&d, &img, &gr, Padding::Border, true);
    assert_eq!(b[0], 1.0, "border: NaN → 0 → pixel (0, 0)");
    assert_eq!(b[1], 1.5, "border: x = centre, y NaN → row 0");
    assert_eq!(b[2], 3.0, "border: huge x → last column");
    assert_eq!(b[3], 3.0, "border: +∞ → last column");
}

#[test]
fn identity_grid_reproduces_the_image() {
    let (h, w) = (5, 7);
    let img = Tensor::rand_uniform(&[1, 2, h, w], 0.0, 1.0, 8);
    let mut g = Vec::new();
    for i in 0..h {
        for j in 0..w {
            g.push(2.0 * j as f32 / (w - 1) as f32 - 1.0);
            g.push(2.0 * i as f32 / (h - 1) as f32 - 1.0);
        }
    }
    let d = gs::dims(img.shape(), &[1, h, w, 2]);
    for pad in [Padding::Zeros, Padding::Border] {
        let out = k::forward(&d, img.data(), &g, pad, true);
        let err = out
            .iter()
            .zip(img.data())
            .fold(0.0f32, |m, (a, b)| m.max((a - b).abs()));
        assert!(err < 1e-6, "{pad:?}: {err}");
    }
}

#[test]
fn pose_transform_inverts_and_rotation_is_orthonormal() {
    // Appendix B.5: transformation(v, t, invert=True) · transformation(v, t, invert=False) = I.
    let tape = Tape::new();
    let aa = tape.leaf(Tensor::from_vec(
        &[2, 1, 3],
        vec![0.01, -0.02, 0.015, 0.5, -0.3, 0.7],
    ));
    let tr = tape.leaf(Tensor::from_vec(
        &[2, 1, 3],
        vec![0.1, 0.02, 0.8, -0.4, 0.3, 0.2],
    ));
    let fwd = geometry::transformation_from_parameters(aa, tr, false, PoseRotation::Reference);
    let inv = geometry::transformation_from_parameters(aa, tr, true, PoseRotation::Reference);
    let eye = geometry::compose(inv, fwd).to_tensor();
    let inv2 = geometry::rigid_inverse(fwd).to_tensor();
    for b in 0..2 {
        let m = geometry::tensor_to_matrix(&eye, b);
        assert!(
            (m - nalgebra::Matrix4::identity()).abs().max() < 1e-6,
            "{m}"
        );
        let a = geometry::tensor_to_matrix(&inv2, b);
        let c = geometry::tensor_to_matrix(&inv.to_tensor(), b);
        assert!((a - c).abs().max() < 1e-6);
        let f = geometry::tensor_to_matrix(&fwd.to_tensor(), b);
        let f64inv = tcdepth::camera::rigid_inverse(&f);
        assert!((f64inv - c).abs().max() < 1e-6);
        let r = f.fixed_view::<3, 3>(0, 0).into_owned();
        assert!(
            (r.transpose() * r - nalgebra::Matrix3::identity())
                .abs()
                .max()
                < 1e-6
        );
    }
    // zero pose → identity (Appendix B.4)
    let z = tape.leaf(Tensor::zeros(&[1, 1, 3]));
    let id =
        geometry::transformation_from_parameters(z, z, false, PoseRotation::Reference).to_tensor();
    assert_eq!(
        geometry::tensor_to_matrix(&id, 0),
        nalgebra::Matrix4::identity()
    );
}

#[test]
fn intrinsics_match_the_reference_loader() {
    let k = Intrinsics::from_normalised(&KITTI_NORMALISED, 640, 192);
    assert_eq!(k.fx as f32, 0.58f32 * 640.0);
    assert_eq!(k.cy, 96.0);
    // Appendix B.2: K at the 24×80 latent grid.
    let lat = Intrinsics::from_normalised(&KITTI_NORMALISED, 80, 24);
    assert!((lat.fx - 46.4).abs() < 1e-4 && (lat.fy - 46.08).abs() < 1e-4);
    assert_eq!((lat.cx, lat.cy), (40.0, 12.0));
    let p = Intrinsics::pyramid(&KITTI_NORMALISED, 640, 192, 4);
    assert_eq!(p.len(), 4);
    let k3 = p[3].k_tensor(2);
    assert_eq!(k3.shape(), &[2, 4, 4]);
    assert!((k3.at(&[1, 0, 0]) - 46.4).abs() < 1e-4);
    let prod = geometry::tensor_to_matrix(&p[1].k_tensor(1), 0)
        * geometry::tensor_to_matrix(&p[1].inv_k_tensor(1), 0);
    // f32 entries: residue ≈ c·eps_f32 with c ≈ 160
    assert!((prod - nalgebra::Matrix4::identity()).abs().max() < 1e-4);
    let exact = k.matrix() * k.inverse_matrix();
    assert!((exact - nalgebra::Matrix4::identity()).abs().max() < 1e-12);
}

#[test]
fn zero_pose_warp_is_identity_and_depth_is_kept() {
    // Appendix B.4: T = I ⇒ the warped image is the source itself and D_warp = D.
    let (h, w) = (12, 40);
    let kk = Intrinsics::from_normalised(&KITTI_NORMALISED, w, h);
    let tape = Tape::new();
    let img = tape.leaf(Tensor::rand_uniform(&[1, 3, h, w], 0.0, 1.0, 3));
    let depth = tape.leaf(Tensor::rand_uniform(&[1, 1, h, w], 1.0, 10.0, 4));
    let k = tape.constant(kk.k_tensor(1));
    let ik = tape.constant(kk.inv_k_tensor(1));
    let t = tape.constant(matrix_to_tensor(&nalgebra::Matrix4::identity(), 1));
    let out = geometry::warp(img, depth, k, ik, t, Padding::Border, true);
    assert!(out.to_tensor().max_abs_diff(&img.to_tensor()) < 1e-4);
    let dw = geometry::depth_warp(depth, ik, t);
    assert!(dw.to_tensor().max_abs_diff(&depth.to_tensor()) < 1e-5);
    let (scaled, d) = geometry::disp_to_depth(
        tape.leaf(Tensor::from_vec(&[2], vec![0.0, 1.0])),
        0.1,
        100.0,
    );
    assert!(
        (d.to_tensor().data()[0] - 100.0).abs() < 1e-3
            && (d.to_tensor().data()[1] - 0.1).abs() < 1e-6
    );
    assert!((scaled.to_tensor().data()[1] - 10.0).abs() < 1e-5);
}

/// The image gradient is the adjoint of the (image-linear) forward: `<backward(gout), u> =
/// <gout, forward(u)>`, at awkward sizes (partial blocks, 1/3/4/5 channels = scratch lane
/// groups of 1, 4 and 4 + 1), every padding/alignment, every ISA equal to scalar, and a scratch
/// buffer reused from a bigger call (the pool must hand it back all zeros).
#[test]
fn image_gradient_is_the_adjoint_at_awkward_sizes() {
    // A big call first, so later small calls get its (re-zeroed) scratch from the pool.
    let big = dims(1, 3, 96, 320, 96, 320);
    let gb = grid(&big, 7);
    let ib = Tensor::rand_uniform(&[3 * 96 * 320], 0.0, 1.0, 8).into_vec();
    let ob = Tensor::rand_normal(&[3 * 96 * 320], 0.0, 1.0, 9).into_vec();
    let mut gib = vec![0.0f32; ib.len()];
    k::backward(
        &big,
        &ib,
        &gb,
        &ob,
        Padding::Zeros,
        true,
        Some(&mut gib),
        None,
    );
    for (n, c, hi, wi, ho, wo) in [
        (1, 1, 7, 9, 5, 13),
        (2, 3, 17, 15, 9, 8),
        (1, 4, 1, 1, 3, 7),
        (2, 5, 16, 17, 15, 129),
        (1, 3, 8, 127, 1, 65),
    ] {
        let d = dims(n, c, hi, wi, ho, wo);
        let gr = grid(&d, 10 + c as u64);
        let img = Tensor::rand_uniform(&[n * c * hi * wi], -1.0, 1.0, 11).into_vec();
        let u = Tensor::rand_uniform(&[n * c * hi * wi], -1.0, 1.0, 12).into_vec();
        let gout = Tensor::rand_normal(&[n * c * ho * wo], 0.0, 1.0, 13).into_vec();
        for padding in [Padding::Zeros, Padding::Border] {
            for ac in [false, true] {
                let fu = with_isa(Isa::Scalar, || k::forward(&d, &u, &gr, padding, ac));
                let rhs: f64 = gout
                    .iter()
                    .zip(&fu)
                    .map(|(&a, &b)| a as f64 * b as f64)
                    .sum();
                let mut base = None;
                for isa in Isa::available() {
                    // Accumulates: start from a non-zero gradient.
                    let mut gi = vec![0.25f32; img.len()];
                    let mut gg = vec![0.0f32; gr.len()];
                    with_isa(isa, || {
                        k::backward(
                            &d,
                            &img,
                            &gr,
                            &gout,
                            padding,
                            ac,
                            Some(&mut gi),
                            Some(&mut gg),
                        )
                    });
                    let lhs: f64 = gi
                        .iter()
                        .zip(&u)
                        .map(|(&a, &b)| (a as f64 - 0.25) * b as f64)
                        .sum();
                    let scale = gout.iter().map(|v| v.abs() as f64).sum::<f64>();
                    assert!(
                        (lhs - rhs).abs() <= 1e-5 * scale,
                        "{d:?} {padding:?} ac={ac} {isa:?}: <gi, u> = {lhs}, <gout, f(u)> = {rhs}"
                    );
                    match &base {
                        None => base = Some((gi, gg)),
                        Some((g0, gg0)) => {
                            assert_eq!(&gi, g0, "{d:?} {padding:?} {isa:?}: image gradient");
                            assert_eq!(&gg, gg0, "{d:?} {padding:?} {isa:?}: grid gradient");
                        }
                    }
                }
            }
        }
    }
}

#[test]
fn smooth_rotation_matches_the_reference_and_turns_from_zero() {
    // Same matrix as the reference's Rodrigues at ordinary and tiny angles.
    let tape = Tape::new();
    for v in [[0.3f32, -0.2, 0.5], [1e-4, -2e-5, 3e-5], [0.0, 0.0, 0.0]] {
        let aa = tape.leaf(Tensor::from_vec(&[1, 1, 3], v.to_vec()));
        let a = geometry::rot_from_axisangle(aa).to_tensor();
        let b = geometry::rot_from_axisangle_smooth(aa).to_tensor();
        let d = a
            .data()
            .iter()
            .zip(b.data())
            .fold(0.0f32, |m, (x, y)| m.max((x - y).abs()));
        assert!(d < 1e-6, "{v:?}: smooth and reference differ by {d}");
    }
    // At exactly zero rotation: dR[i][j]/dv_k is the generator [e_k]× for the smooth form and
    // 0 for the reference's (which is why a zero-started pose network cannot learn to turn).
    let generators = [
        [[0.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]],
        [[0.0, 0.0, 1.0], [0.0, 0.0, 0.0], [-1.0, 0.0, 0.0]],
        [[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 0.0]],
    ];
    for (i, j) in [(0, 1), (0, 2), (1, 2), (1, 0), (2, 0), (2, 1)] {
        for (rotation, smooth) in [
            (PoseRotation::Smooth, true),
            (PoseRotation::Reference, false),
        ] {
            let tape = Tape::new();
            let aa = tape.leaf(Tensor::zeros(&[1, 1, 3]));
            let r = rotation.matrix(aa);
            let mut pick = Tensor::zeros(&[1, 4, 4]);
            pick.data_mut()[i * 4 + j] = 1.0;
            let y = (r * tape.constant(pick)).sum();
            let g = tape.backward(y);
            let got = g.get(aa).expect("gradient").data().to_vec();
            let want: Vec<f32> = (0..3)
                .map(|k| if smooth { generators[k][i][j] } else { 0.0 })
                .collect();
            assert_eq!(got, want, "{rotation:?}: dR[{i}][{j}]/dv at v = 0");
        }
    }
}
