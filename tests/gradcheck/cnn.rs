//! Gradient-check cases for the CNN layers: conv2d, batch norm, pooling, resizing.

use tcdepth::Var;
use tcdepth::autograd::gradcheck::{Case, Gen, Input};
use tcdepth::autograd::ops::conv::{self, Conv2dParams};
use tcdepth::autograd::ops::norm::{self, BnMode};
use tcdepth::autograd::ops::{pool, resize};
use tcdepth::tensor::{Tensor, numel};

use super::CaseGen;

pub fn cases() -> Vec<CaseGen> {
    vec![
        ("conv2d", conv2d),
        ("batch_norm_train", |g| batch_norm(g, BnMode::Train)),
        ("batch_norm_eval", |g| batch_norm(g, BnMode::Eval)),
        ("max_pool2d", max_pool2d),
        ("global_avg_pool", global_avg_pool),
        ("resize_bilinear", resize_bilinear),
        ("upsample_nearest2x", upsample_nearest2x),
    ]
}

fn conv2d(g: &mut Gen) -> Case {
    let k = [1, 3, 3, 7][g.size(0, 3)];
    let d = if k == 1 { 1 } else { [1, 2, 4][g.size(0, 2)] };
    let s = g.size(1, 2);
    let ext = d * (k - 1) + 1;
    let pad = g.size(0, d * (k - 1) / 2);
    let (n, c, o) = (g.size(1, 2), g.size(1, 4), g.size(1, 4));
    // Heights/widths: at least the kernel extent after padding; widths sometimes awkward.
    let min = ext.saturating_sub(2 * pad).max(1);
    let h = g.size(min, min + 6);
    let w = if k == 1 {
        g.inner()
    } else {
        g.size(min, min + 10)
            .max([min, 7, 8, 9, 15, 16, 17][g.size(0, 6)])
    };
    let bias = g.size(0, 1) == 1;
    let p = Conv2dParams::new(s, pad, d);
    let (xs, ws) = (vec![n, c, h, w], vec![o, c, k, k]);
    let mut inputs = vec![
        Input::var(&xs, g.uniform(numel(&xs), -1.0, 1.0)),
        Input::var(&ws, g.uniform(numel(&ws), -0.5, 0.5)),
    ];
    if bias {
        inputs.push(Input::var(&[o], g.uniform(o, -1.0, 1.0)));
    }
    let (xs2, ws2) = (xs.clone(), ws.clone());
    Case::new(
        "conv2d",
        format!("x {xs:?} w {ws:?} {p:?} bias {bias}"),
        inputs,
        Box::new(move |v: &[Var]| v[0].conv2d(v[1], v.get(2).copied(), p)),
        Box::new(move |x| conv::reference(&x[0], &xs2, &x[1], &ws2, x.get(2).map(|b| &b[..]), p)),
    )
}

fn batch_norm(g: &mut Gen, mode: BnMode) -> Case {
    let (n, c) = (g.size(1, 3), g.size(1, 4));
    let (h, w) = (g.size(1, 5), [1, 3, 7, 8, 9, 17][g.size(0, 5)]);
    let s = vec![n, c, h, w];
    let s = if n * h * w < 2 { vec![2, c, h, w] } else { s };
    let x = g.uniform(numel(&s), -2.0, 3.0);
    let gamma = g.uniform(c, 0.5, 1.5);
    let beta = g.uniform(c, -1.0, 1.0);
    let rm: Vec<f32> = g.uniform(c, -0.5, 0.5).iter().map(|&v| v as f32).collect();
    let rv: Vec<f32> = g.uniform(c, 0.5, 2.0).iter().map(|&v| v as f32).collect();
    let (rm_t, rv_t) = (
        Tensor::from_vec(&[c], rm.clone()),
        Tensor::from_vec(&[c], rv.clone()),
    );
    let eps = 1e-5f32;
    let dims = (s[0], c, s[2] * s[3]);
    Case::new(
        if mode == BnMode::Train {
            "batch_norm_train"
        } else {
            "batch_norm_eval"
        },
        format!("{s:?} {mode:?}"),
        vec![
            Input::var(&s, x),
            Input::var(&[c], gamma),
            Input::var(&[c], beta),
        ],
        Box::new(move |v: &[Var]| v[0].batch_norm(v[1], v[2], &rm_t, &rv_t, mode, eps).0),
        Box::new(move |x| {
            let rm64: Vec<f64> = rm.iter().map(|&v| v as f64).collect();
            let rv64: Vec<f64> = rv.iter().map(|&v| v as f64).collect();
            let running = match mode {
                BnMode::Train => None,
                BnMode::Eval => Some((&rm64[..], &rv64[..])),
            };
            norm::reference(&x[0], dims, &x[1], &x[2], running, eps as f64)
        }),
    )
}

fn max_pool2d(g: &mut Gen) -> Case {
    let (k, s, p) = [(3, 2, 1), (2, 2, 0), (3, 1, 1), (3, 2, 0), (5, 3, 2)][g.size(0, 4)];
    let (n, c) = (g.size(1, 2), g.size(1, 3));
    let h = g.size(k, k + 6);
    let w = [k, 7, 8, 9, 15, 16, 17][g.size(0, 6)].max(k);
    let xs = vec![n, c, h, w];
    // Distinct values: no ties inside a window.
    let x = g.distinct(numel(&xs), -3.0, 3.0, 1e-4);
    let xs2 = xs.clone();
    Case::new(
        "max_pool2d",
        format!("{xs:?} k{k} s{s} p{p}"),
        vec![Input::var(&xs, x)],
        Box::new(move |v: &[Var]| v[0].max_pool2d(k, s, p)),
        Box::new(move |x| pool::max_pool_reference(&x[0], &xs2, k, s, p)),
    )
}

fn global_avg_pool(g: &mut Gen) -> Case {
    let xs = vec![g.size(1, 3), g.size(1, 4), g.size(1, 5), g.inner()];
    let x = g.uniform(numel(&xs), -1.0, 1.0);
    let plane = xs[2] * xs[3];
    Case::new(
        "global_avg_pool",
        format!("{xs:?}"),
        vec![Input::var(&xs, x)],
        Box::new(|v: &[Var]| v[0].global_avg_pool()),
        Box::new(move |x| pool::global_avg_pool_reference(&x[0], plane)),
    )
}

fn resize_bilinear(g: &mut Gen) -> Case {
    let (n, c) = (g.size(1, 2), g.size(1, 3));
    let (h, w) = (g.size(1, 9), g.size(1, 17));
    let (oh, ow) = match g.size(0, 3) {
        0 => (2 * h, 2 * w),
        1 => (g.size(1, 12), g.inner().min(33)),
        2 => ((h / 2).max(1), (w / 3).max(1)),
        _ => (g.size(1, 20), g.size(1, 20)),
    };
    let ac = g.size(0, 1) == 1;
    let xs = vec![n, c, h, w];
    let x = g.uniform(numel(&xs), -1.0, 1.0);
    Case::new(
        "resize_bilinear",
        format!("{xs:?} → {oh}×{ow} align_corners {ac}"),
        vec![Input::var(&xs, x)],
        Box::new(move |v: &[Var]| v[0].resize_bilinear(oh, ow, ac)),
        Box::new(move |x| resize::resize_bilinear_reference(&x[0], n * c, (h, w), (oh, ow), ac)),
    )
}

fn upsample_nearest2x(g: &mut Gen) -> Case {
    let xs = vec![g.size(1, 2), g.size(1, 3), g.size(1, 6), g.inner().min(17)];
    let x = g.uniform(numel(&xs), -1.0, 1.0);
    let (planes, h, w) = (xs[0] * xs[1], xs[2], xs[3]);
    Case::new(
        "upsample_nearest2x",
        format!("{xs:?}"),
        vec![Input::var(&xs, x)],
        Box::new(|v: &[Var]| v[0].upsample_nearest2x()),
        Box::new(move |x| resize::upsample_nearest2x_reference(&x[0], planes, (h, w))),
    )
}
