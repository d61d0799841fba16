//! Gradient-check cases for the attention ops (fused softmax attention, spatial aggregation).
//!
//! Sizes straddle the SIMD lane width (16) and, with 129/130, a block edge of the kernels (which
//! split more than 128 keys into two or more strips).

use tcdepth::Var;
use tcdepth::autograd::gradcheck::{Case, Gen, Input};
use tcdepth::autograd::ops::attention as att;
use tcdepth::tensor::numel;

use super::CaseGen;

pub fn cases() -> Vec<CaseGen> {
    vec![
        ("attention", attention),
        ("spatial_aggregate", spatial_aggregate),
    ]
}

const ROWS: [usize; 8] = [1, 7, 16, 17, 33, 8, 129, 130];

fn attention(g: &mut Gen) -> Case {
    let b = g.size(1, 2);
    let nq = ROWS[g.size(0, ROWS.len() - 1)];
    // Key counts ≥ 7 keep the softmax from being nearly one-hot at these scales.
    let nk = ROWS[g.size(1, ROWS.len() - 1)];
    let (d, dv) = (g.size(1, 9), g.size(1, 9));
    let scale = g.rng().uniform(0.3, 1.2) as f32;
    // Shared key/query (the temporal layer's f_key) in a third of the cases.
    let shared = nq == nk && g.size(0, 2) == 0;
    let (qs, ks, vs) = (vec![b, nq, d], vec![b, nk, d], vec![b, nk, dv]);
    let mut inputs = vec![Input::var(&qs, g.uniform(numel(&qs), -1.5, 1.5))];
    if !shared {
        inputs.push(Input::var(&ks, g.uniform(numel(&ks), -1.5, 1.5)));
    }
    inputs.push(Input::var(&vs, g.uniform(numel(&vs), -1.0, 1.0)));
    Case::new(
        "attention",
        format!("q {qs:?} k {ks:?} v {vs:?} scale {scale} shared {shared}"),
        inputs,
        Box::new(move |v: &[Var]| {
            if shared {
                v[0].attention(v[0], v[1], scale)
            } else {
                v[0].attention(v[1], v[2], scale)
            }
        }),
        Box::new(move |x| {
            let (k, v) = if shared {
                (&x[0], &x[1])
            } else {
                (&x[1], &x[2])
            };
            att::attention_reference(&x[0], k, v, b, nq, nk, d, dv, scale as f64)
        }),
    )
}

fn spatial_aggregate(g: &mut Gen) -> Case {
    let b = g.size(1, 2);
    let n = [7, 16, 17, 33, 129][g.size(0, 4)];
    let c = g.size(1, 9);
    let sigma = if g.size(0, 1) == 0 {
        0.25
    } else {
        g.rng().uniform(0.1, 1.0) as f32
    };
    // Distances of random 3-D points (the constant input), as the layer sees them.
    let pts = g.uniform(b * 3 * n, -1.0, 1.0);
    let dist = att::pairwise_distance_reference(&pts, b, 3, n);
    let (vs, ds) = (vec![b, c, n], vec![b, n, n]);
    Case::new(
        "spatial_aggregate",
        format!("v {vs:?} dist {ds:?} sigma {sigma}"),
        vec![
            Input::var(&vs, g.uniform(numel(&vs), -1.0, 1.0)),
            Input::constant(&ds, dist),
        ],
        Box::new(move |v: &[Var]| v[0].spatial_aggregate(v[1], sigma)),
        Box::new(move |x| att::spatial_aggregate_reference(&x[0], &x[1], b, c, n, sigma as f64)),
    )
}
