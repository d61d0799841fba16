//! The fused SSIM op equals the composite of checked primitives (`ssim_composite`) in value and
//! in gradient, on every SIMD path and thread count.

use tcdepth::autograd::ops::ssim::ssim_composite;
use tcdepth::tensor::kernels::simd::{Isa, with_isa};
use tcdepth::tensor::kernels::ssim as k;
use tcdepth::{Tape, Tensor};

fn inputs(shape: &[usize], seed: u64) -> (Tensor, Tensor, Tensor) {
    let x = Tensor::rand_uniform(shape, 0.0, 1.0, seed);
    // y correlated with x so SSIM covers its whole range, not only ~0
    let noise = Tensor::rand_uniform(shape, -0.3, 0.3, seed + 1);
    let y = Tensor::from_vec(
        shape,
        x.data()
            .iter()
            .zip(noise.data())
            .map(|(a, n)| (a + n).clamp(0.0, 1.0))
            .collect(),
    );
    let g = Tensor::rand_normal(shape, 0.0, 1.0, seed + 2);
    (x, y, g)
}

fn run(x: &Tensor, y: &Tensor, g: &Tensor, fused: bool) -> (Tensor, Tensor, Tensor) {
    let tape = Tape::new();
    let (xv, yv) = (tape.leaf(x.clone()), tape.leaf(y.clone()));
    let out = if fused {
        xv.ssim(yv)
    } else {
        ssim_composite(xv, yv)
    };
    let grads = tape.backward_with(out, g.clone());
    (
        out.to_tensor(),
        grads.get(xv).unwrap().clone(),
        grads.get(yv).unwrap().clone(),
    )
}

fn rel(a: &Tensor, b: &Tensor) -> f32 {
    a.max_abs_diff(b) / b.abs_max().max(1e-12)
}

#[test]
fn fused_equals_composite_value_and_gradient() {
    for (i, shape) in [
        [1, 3, 48, 160],
        [2, 1, 5, 7],
        [1, 2, 2, 2],
        [1, 1, 3, 17],
        [1, 3, 17, 129],
        // smallest heights with two row bands in the backward, odd widths
        [1, 1, 8, 9],
        [1, 2, 9, 33],
    ]
    .iter()
    .enumerate()
    {
        let (x, y, g) = inputs(shape, 10 + i as u64);
        let (of, gxf, gyf) = run(&x, &y, &g, true);
        let (oc, gxc, gyc) = run(&x, &y, &g, false);
        // Same f32 operations in the same order: equal to rounding of the final division.
        assert!(
            rel(&of, &oc) < 1e-6,
            "{shape:?}: value rel err {}",
            rel(&of, &oc)
        );
        assert!(
            rel(&gxf, &gxc) < 2e-5,
            "{shape:?}: dx rel err {}",
            rel(&gxf, &gxc)
        );
        assert!(
            rel(&gyf, &gyc) < 2e-5,
            "{shape:?}: dy rel err {}",
            rel(&gyf, &gyc)
        );
    }
}

#[test]
fn isa_paths_and_thread_counts_agree_bitwise() {
    let shape = [1, 3, 40, 133];
    let (x, y, g) = inputs(&shape, 99);
    let (h, w) = (shape[2], shape[3]);
    let mut gb = (vec![0.0f32; x.numel()], vec![0.0f32; x.numel()]);
    let base = with_isa(Isa::Scalar, || {
        k::backward(
            x.data(),
            y.data(),
            g.data(),
            h,
            w,
            Some(&mut gb.0),
            Some(&mut gb.1),
        );
        k::forward(x.data(), y.data(), h, w)
    });
    for isa in Isa::available() {
        for threads in [1, 2] {
            let pool = rayon::ThreadPoolBuilder::new()
                .num_threads(threads)
                .build()
                .unwrap();
            // The override inside `install`: its closure runs on a worker of the pool.
            let (f, gx, gy) = pool.install(|| {
                with_isa(isa, || {
                    let f = k::forward(x.data(), y.data(), h, w);
                    let mut gx = vec![0.0f32; x.numel()];
                    let mut gy = vec![0.0f32; x.numel()];
                    k::backward(
                        x.data(),
                        y.data(),
                        g.data(),
                        h,
                        w,
                        Some(&mut gx),
                        Some(&mut gy),
                    );
                    (f, gx, gy)
                })
            });
            assert_eq!(f, base, "{isa:?} / {threads} threads forward");
            assert_eq!(gx, gb.0, "{isa:?} / {threads} threads dx");
            assert_eq!(gy, gb.1, "{isa:?} / {threads} threads dy");
        }
    }
}

#[test]
fn identical_images_give_zero() {
    let x = Tensor::rand_uniform(&[1, 3, 8, 9], 0.0, 1.0, 5);
    let tape = Tape::no_grad();
    let v = tape.leaf(x.clone());
    let s = v.ssim(v).to_tensor();
    assert!(s.abs_max() < 1e-6, "ssim(x, x) = {}", s.abs_max());
}
