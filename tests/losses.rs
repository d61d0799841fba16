//! Behaviour of the multi-scale objective on tiny synthetic inputs (the number-for-number checks
//! against the reference are in `tests/parity.rs`, the gradient checks in
//! `tests/gradcheck_losses.rs`).

use tcdepth::loss::{self, LossInputs, LossOptions, NUM_SCALES, SourcePose, TieNoise};
use tcdepth::tensor::Rng;
use tcdepth::{Tape, Tensor, Var};

const B: usize = 1;
const H: usize = 32;
const W: usize = 64;

fn image(seed: u64) -> Tensor {
    let mut d = Vec::with_capacity(B * 3 * H * W);
    for c in 0..3 {
        for y in 0..H {
            for x in 0..W {
                let v = 0.5
                    + 0.3
                        * ((0.37 * x as f64 + 0.21 * y as f64 + c as f64 + seed as f64).sin())
                        * ((0.11 * y as f64 - 0.05 * x as f64).cos());
                d.push(v as f32);
            }
        }
    }
    Tensor::from_vec(&[B, 3, H, W], d)
}

fn downscale(t: &Tensor, s: usize) -> Tensor {
    let tape = Tape::no_grad();
    tape.constant(t.clone())
        .resize_bilinear(H >> s, W >> s, false)
        .to_tensor()
}

fn intrinsics() -> (Tensor, Tensor) {
    let (fx, fy, cx, cy) = (
        0.58 * W as f32,
        1.92 * H as f32,
        0.5 * W as f32,
        0.5 * H as f32,
    );
    let k = vec![
        fx, 0.0, cx, 0.0, 0.0, fy, cy, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0,
    ];
    let inv = vec![
        1.0 / fx,
        0.0,
        -cx / fx,
        0.0,
        0.0,
        1.0 / fy,
        -cy / fy,
        0.0,
        0.0,
        0.0,
        1.0,
        0.0,
        0.0,
        0.0,
        0.0,
        1.0,
    ];
    (
        Tensor::from_vec(&[B, 4, 4], k),
        Tensor::from_vec(&[B, 4, 4], inv),
    )
}

fn eye(tape: &Tape) -> Var<'_> {
    let mut e = vec![0.0; 16];
    for i in 0..4 {
        e[i * 5] = 1.0;
    }
    tape.leaf(Tensor::from_vec(&[B, 4, 4], e))
}

struct World {
    colors: [Tensor; 3],
    pyramid: [Tensor; NUM_SCALES],
    k: Tensor,
    inv_k: Tensor,
    teacher: Tensor,
}

fn world(same_frames: bool) -> World {
    let c0 = image(0);
    let (c1, c2) = if same_frames {
        (c0.clone(), c0.clone())
    } else {
        (image(1), image(2))
    };
    let (k, inv_k) = intrinsics();
    World {
        pyramid: std::array::from_fn(|s| downscale(&c0, s)),
        colors: [c0, c1, c2],
        k,
        inv_k,
        teacher: Tensor::rand_uniform(&[B, 1, H, W], 0.02, 0.2, 9),
    }
}

fn run<'t>(
    tape: &'t Tape,
    w: &World,
    opt: &LossOptions,
    noise: TieNoise<'_>,
    ref_value: f32,
) -> loss::LossOutput<'t> {
    let disp = std::array::from_fn(|f| {
        std::array::from_fn(|s| {
            tape.leaf(Tensor::rand_uniform(
                &[B, 1, H >> s, W >> s],
                0.05,
                0.15,
                (f * 10 + s) as u64,
            ))
        })
    });
    let ref_disp =
        std::array::from_fn(|_| tape.leaf(Tensor::full(&[B, 1, H / 8, W / 8], ref_value)));
    let pose = SourcePose {
        target_to_source: eye(tape),
        source_to_target: eye(tape),
    };
    let inputs = LossInputs {
        color: [&w.colors[0], &w.colors[1], &w.colors[2]],
        target_pyramid: std::array::from_fn(|s| &w.pyramid[s]),
        k: &w.k,
        inv_k: &w.inv_k,
        disp,
        teacher_disp: Some(&w.teacher),
        ref_disp: Some(ref_disp),
        poses: [pose, pose],
    };
    loss::full_loss(&inputs, opt, noise)
}

#[test]
fn identity_pose_on_identical_frames_has_zero_photometric_loss() {
    let w = world(true);
    let tape = Tape::new();
    let out = run(&tape, &w, &LossOptions::default(), TieNoise::Off, 0.5);
    out.check_finite().unwrap();
    for sc in &out.scales {
        // Î_f = I_f = I_t up to the sampling grid's rounding: E_rep ≈ E_id = 0 (whichever pixels
        // the auto-mask keeps, their error is ~0).
        assert!(
            sc.photometric.item().abs() < 1e-5,
            "{}",
            sc.photometric.item()
        );
        assert!(sc.reprojection.to_tensor().abs_max() < 1e-4);
        assert!(sc.identity.abs_max() == 0.0);
        // The cycle image is the target itself, so about 70 % of the pixels survive (ties aside).
        for so in &sc.sources {
            assert!(so.color_pred.to_tensor().max_abs_diff(&w.colors[0]) < 1e-5);
            assert!(so.cycle_weighting.abs_max() < 1e-3);
        }
    }
    let names: Vec<String> = out.terms().into_iter().map(|(n, _)| n).collect();
    for s in 0..NUM_SCALES {
        for t in [
            "photometric",
            "consistency",
            "geometric",
            "smoothness",
            "loss",
        ] {
            assert!(names.contains(&format!("{t}/s{s}")), "{t}/s{s} missing");
        }
    }
    assert_eq!(names.last().unwrap(), "loss");
    // Backward reaches every disparity, the reference disparities and the poses.
    let g = tape.backward(out.total);
    assert!(
        g.get(out.scales[0].depth).is_none(),
        "intermediates keep no gradient"
    );
}

#[test]
fn motion_masking_off_drops_the_consistency_term() {
    let w = world(false);
    let tape = Tape::new();
    let opt = LossOptions {
        motion_masking: false,
        ..LossOptions::default()
    };
    let out = run(&tape, &w, &opt, TieNoise::Off, 0.5);
    assert!(
        out.scales
            .iter()
            .all(|s| s.consistency.is_none() && s.motion_mask.is_none())
    );
    assert!(
        !out.terms()
            .iter()
            .any(|(n, _)| n.starts_with("consistency"))
    );
    // The total is the mean of the per-scale totals plus the reference term.
    let mean: f32 = out.scales.iter().map(|s| s.total.item()).sum::<f32>() / NUM_SCALES as f32;
    let reference = out.reference.expect("reference term").item();
    assert!((out.total.item() - (mean + reference)).abs() < 1e-6);
}

#[test]
fn ablation_switches_change_the_geometric_and_reference_terms() {
    use tcdepth::loss::{GeometricMask, Switch};
    let w = world(false);
    let terms = |opt: &LossOptions| {
        let tape = Tape::new();
        let out = run(&tape, &w, opt, TieNoise::Off, 0.5);
        out.check_finite().unwrap();
        out.terms()
    };
    let value = |t: &[(String, f32)], name: &str| t.iter().find(|(n, _)| n == name).map(|p| p.1);
    let base = terms(&LossOptions::default());
    let off = terms(&LossOptions {
        geometric_loss: Switch::Off,
        ..LossOptions::default()
    });
    assert!(
        !off.iter().any(|(n, _)| n.starts_with("geometric")),
        "{off:?}"
    );
    for s in 0..NUM_SCALES {
        let key = format!("loss/s{s}");
        let g = value(&base, &format!("geometric/s{s}")).unwrap();
        let diff = value(&base, &key).unwrap() - value(&off, &key).unwrap();
        assert!((diff - g).abs() < 1e-6, "scale {s}: {diff} vs {g}");
    }
    // M_min takes the smaller source error everywhere and no cycle mask: a different value.
    let min = terms(&LossOptions {
        geometric_mask: GeometricMask::Min,
        ..LossOptions::default()
    });
    let (gc, gm) = (
        value(&base, "geometric/s0").unwrap(),
        value(&min, "geometric/s0").unwrap(),
    );
    assert!(gm > 0.0 && gm != gc, "cycle {gc} min {gm}");
}

#[test]
fn seeded_tie_noise_is_repeatable_and_changes_only_ties() {
    let w = world(true);
    let masks = |seed: u64| {
        let tape = Tape::new();
        let mut rng = Rng::new(seed);
        let out = run(
            &tape,
            &w,
            &LossOptions::default(),
            TieNoise::Seeded(&mut rng),
            0.5,
        );
        out.scales
            .iter()
            .map(|s| s.auto_mask.clone())
            .collect::<Vec<_>>()
    };
    let (a, b, c) = (masks(1), masks(1), masks(2));
    assert_eq!(a, b);
    // On identical frames every pixel is a tie; the noise decides about half of them each way.
    let ones: f32 = a[0].data().iter().sum();
    let n = a[0].numel() as f32;
    assert!(ones > 0.3 * n && ones < 0.7 * n, "{ones} of {n}");
    assert_ne!(a, c);
}

#[test]
fn a_non_finite_term_is_named() {
    let w = world(false);
    let tape = Tape::new();
    let out = run(&tape, &w, &LossOptions::default(), TieNoise::Off, f32::NAN);
    let e = out.check_finite().unwrap_err().to_string();
    assert!(e.contains("`reference`"), "{e}");
}
