//! Gradient-check cases for the engine-core ops (elementwise, binary, reductions, shape, matmul,
//! softmax, selection).

use tcdepth::Var;
use tcdepth::autograd::gradcheck::{Case, Gen, Input};
use tcdepth::autograd::ops::{binary, elementwise, matmul, reduce, softmax};
use tcdepth::tensor::kernels::elementwise::{Binary, Unary};
use tcdepth::tensor::{Tensor, broadcast_index_map, broadcast_shape, numel, strides};

use super::CaseGen;

pub fn cases() -> Vec<CaseGen> {
    vec![
        ("neg", |g| unary(g, Unary::Neg)),
        ("abs", |g| unary(g, Unary::Abs)),
        ("relu", |g| unary(g, Unary::Relu)),
        ("elu", |g| unary(g, Unary::Elu)),
        ("sigmoid", |g| unary(g, Unary::Sigmoid)),
        ("tanh", |g| unary(g, Unary::Tanh)),
        ("exp", |g| unary(g, Unary::Exp)),
        ("log", |g| unary(g, Unary::Log)),
        ("sqrt", |g| unary(g, Unary::Sqrt)),
        ("affine", affine),
        ("pow", pow),
        ("clamp", clamp),
        ("add", |g| binary_case(g, Binary::Add)),
        ("sub", |g| binary_case(g, Binary::Sub)),
        ("mul", |g| binary_case(g, Binary::Mul)),
        ("div", |g| binary_case(g, Binary::Div)),
        ("minimum", |g| binary_case(g, Binary::Min)),
        ("maximum", |g| binary_case(g, Binary::Max)),
        ("sum", |g| sum_all(g, false)),
        ("mean", |g| sum_all(g, true)),
        ("sum_axes", |g| sum_axes(g, false)),
        ("mean_axes", |g| sum_axes(g, true)),
        ("min_axis", |g| extremum(g, false)),
        ("max_axis", |g| extremum(g, true)),
        ("reshape", reshape),
        ("permute", permute),
        ("concat", concat),
        ("slice", slice),
        ("index_select", index_select),
        ("broadcast_to", broadcast_to),
        ("matmul", |g| matmul_case(g, false)),
        ("bmm", |g| matmul_case(g, true)),
        ("softmax", softmax_case),
        ("where", where_case),
        ("mask_mul", mask_mul),
    ]
}

/// A random shape of rank 1–3 whose last axis is awkward and whose size stays small.
fn shape(g: &mut Gen) -> Vec<usize> {
    let inner = g.inner();
    match g.size(1, 3) {
        1 => vec![inner],
        2 => vec![g.size(1, 4), inner],
        _ => vec![g.size(1, 3), g.size(1, 3), inner],
    }
}

fn bcast(x: &[f64], from: &[usize], to: &[usize]) -> Vec<f64> {
    broadcast_index_map(from, to)
        .iter()
        .map(|&i| x[i])
        .collect()
}

fn unary(g: &mut Gen, u: Unary) -> Case {
    let s = shape(g);
    let n = numel(&s);
    let data = match u {
        Unary::Log | Unary::Sqrt => g.uniform(n, 0.2, 3.0),
        Unary::Exp => g.uniform(n, -3.0, 3.0),
        _ => g.away_from(n, -3.0, 3.0, &[0.0], 1e-3),
    };
    Case::new(
        elementwise::unary_name(u),
        format!("{s:?}"),
        vec![Input::var(&s, data)],
        Box::new(move |v: &[Var]| match u {
            Unary::Neg => v[0].neg(),
            Unary::Abs => v[0].abs(),
            Unary::Relu => v[0].relu(),
            Unary::Elu => v[0].elu(),
            Unary::Sigmoid => v[0].sigmoid(),
            Unary::Tanh => v[0].tanh(),
            Unary::Exp => v[0].exp(),
            Unary::Log => v[0].log(),
            Unary::Sqrt => v[0].sqrt(),
        }),
        Box::new(move |x| {
            x[0].iter()
                .map(|&a| elementwise::unary_reference(u, a))
                .collect()
        }),
    )
}

fn affine(g: &mut Gen) -> Case {
    let s = shape(g);
    let (a, b) = (
        g.rng().uniform(-2.0, 2.0) as f32,
        g.rng().uniform(-1.0, 1.0) as f32,
    );
    let data = g.uniform(numel(&s), -2.0, 2.0);
    Case::new(
        "affine",
        format!("{s:?} a={a} b={b}"),
        vec![Input::var(&s, data)],
        Box::new(move |v: &[Var]| v[0].affine(a, b)),
        Box::new(move |x| {
            x[0].iter()
                .map(|&v| elementwise::affine_reference(v, a as f64, b as f64))
                .collect()
        }),
    )
}

fn pow(g: &mut Gen) -> Case {
    let s = shape(g);
    let p = [2.0f32, 0.5, 1.7, -1.3, 3.0][g.size(0, 4)];
    let data = g.uniform(numel(&s), 0.3, 2.0);
    Case::new(
        "pow",
        format!("{s:?} p={p}"),
        vec![Input::var(&s, data)],
        Box::new(move |v: &[Var]| v[0].pow(p)),
        Box::new(move |x| {
            x[0].iter()
                .map(|&v| elementwise::pow_reference(v, p as f64))
                .collect()
        }),
    )
}

fn clamp(g: &mut Gen) -> Case {
    let s = shape(g);
    let (lo, hi) = (-0.5f32, 0.75f32);
    let data = g.away_from(numel(&s), -2.0, 2.0, &[lo as f64, hi as f64], 1e-3);
    Case::new(
        "clamp",
        format!("{s:?} [{lo}, {hi}]"),
        vec![Input::var(&s, data)],
        Box::new(move |v: &[Var]| v[0].clamp(lo, hi)),
        Box::new(move |x| {
            x[0].iter()
                .map(|&v| elementwise::clamp_reference(v, lo as f64, hi as f64))
                .collect()
        }),
    )
}

/// A shape that broadcasts with `s`: some axes set to 1, maybe some leading axes dropped.
fn broadcastable(g: &mut Gen, s: &[usize]) -> Vec<usize> {
    let mut t: Vec<usize> = s
        .iter()
        .map(|&d| if g.size(0, 2) == 0 { 1 } else { d })
        .collect();
    let drop = g.size(0, t.len() - 1);
    t.drain(..drop);
    t
}

fn binary_case(g: &mut Gen, op: Binary) -> Case {
    let s = shape(g);
    let (sa, sb) = if g.size(0, 1) == 0 {
        (s.clone(), broadcastable(g, &s))
    } else {
        (broadcastable(g, &s), s.clone())
    };
    let out = broadcast_shape(&sa, &sb).unwrap();
    let (na, nb) = (numel(&sa), numel(&sb));
    let (a, b) = match op {
        Binary::Div => (
            g.uniform(na, -2.0, 2.0),
            g.away_from(nb, -2.0, 2.0, &[0.0], 0.5),
        ),
        // distinct values keep min/max away from ties
        Binary::Min | Binary::Max => {
            let all = g.distinct(na + nb, -3.0, 3.0, 1e-4);
            (all[..na].to_vec(), all[na..].to_vec())
        }
        _ => (g.uniform(na, -2.0, 2.0), g.uniform(nb, -2.0, 2.0)),
    };
    let (sa2, sb2, out2) = (sa.clone(), sb.clone(), out.clone());
    Case::new(
        binary::binary_name(op),
        format!("{sa:?} ∘ {sb:?}"),
        vec![Input::var(&sa, a), Input::var(&sb, b)],
        Box::new(move |v: &[Var]| match op {
            Binary::Add => v[0] + v[1],
            Binary::Sub => v[0] - v[1],
            Binary::Mul => v[0] * v[1],
            Binary::Div => v[0] / v[1],
            Binary::Min => v[0].minimum(v[1]),
            Binary::Max => v[0].maximum(v[1]),
        }),
        Box::new(move |x| {
            let a = bcast(&x[0], &sa2, &out2);
            let b = bcast(&x[1], &sb2, &out2);
            a.iter()
                .zip(&b)
                .map(|(&p, &q)| binary::binary_reference(op, p, q))
                .collect()
        }),
    )
}

fn sum_all(g: &mut Gen, mean: bool) -> Case {
    let s = shape(g);
    let data = g.uniform(numel(&s), -1.0, 1.0);
    Case::new(
        if mean { "mean" } else { "sum" },
        format!("{s:?}"),
        vec![Input::var(&s, data)],
        Box::new(move |v: &[Var]| if mean { v[0].mean() } else { v[0].sum() }),
        Box::new(move |x| {
            let s: f64 = x[0].iter().sum();
            vec![if mean { s / x[0].len() as f64 } else { s }]
        }),
    )
}

fn sum_axes(g: &mut Gen, mean: bool) -> Case {
    let s = vec![g.size(1, 3), g.size(1, 4), g.inner()];
    let mut axes: Vec<usize> = (0..3).filter(|_| g.size(0, 1) == 1).collect();
    if axes.is_empty() {
        axes.push(g.size(0, 2));
    }
    let keepdim = g.size(0, 1) == 1;
    let data = g.uniform(numel(&s), -1.0, 1.0);
    let (s2, ax2) = (s.clone(), axes.clone());
    Case::new(
        if mean { "mean_axes" } else { "sum_axes" },
        format!("{s:?} axes {axes:?} keepdim {keepdim}"),
        vec![Input::var(&s, data)],
        Box::new(move |v: &[Var]| {
            if mean {
                v[0].mean_axes(&axes, keepdim)
            } else {
                v[0].sum_axes(&axes, keepdim)
            }
        }),
        Box::new(move |x| reduce::sum_axes_reference(&x[0], &s2, &ax2, mean)),
    )
}

fn extremum(g: &mut Gen, max: bool) -> Case {
    let s = vec![g.size(1, 3), g.size(1, 5), g.inner().min(17)];
    let axis = g.size(0, 2);
    let keepdim = g.size(0, 1) == 1;
    let data = g.distinct(numel(&s), -3.0, 3.0, 1e-3);
    let s2 = s.clone();
    Case::new(
        if max { "max_axis" } else { "min_axis" },
        format!("{s:?} axis {axis}"),
        vec![Input::var(&s, data)],
        Box::new(move |v: &[Var]| {
            if max {
                v[0].max_axis(axis, keepdim).0
            } else {
                v[0].min_axis(axis, keepdim).0
            }
        }),
        Box::new(move |x| reduce::extremum_axis_reference(&x[0], &s2, axis, max)),
    )
}

fn reshape(g: &mut Gen) -> Case {
    let s = vec![g.size(1, 3), g.size(1, 4), g.inner()];
    let data = g.uniform(numel(&s), -1.0, 1.0);
    let to = vec![s[2], s[0] * s[1]];
    Case::new(
        "reshape",
        format!("{s:?} → {to:?}"),
        vec![Input::var(&s, data)],
        Box::new(move |v: &[Var]| v[0].reshape(&to) * v[0].reshape(&to)),
        Box::new(|x| x[0].iter().map(|a| a * a).collect()),
    )
}

fn permute_ref(x: &[f64], s: &[usize], perm: &[usize]) -> Vec<f64> {
    let out: Vec<usize> = perm.iter().map(|&p| s[p]).collect();
    let st = strides(s);
    let ost = strides(&out);
    let mut y = vec![0.0; x.len()];
    for (i, yv) in y.iter_mut().enumerate() {
        let mut src = 0;
        for ax in 0..out.len() {
            src += ((i / ost[ax]) % out[ax]) * st[perm[ax]];
        }
        *yv = x[src];
    }
    y
}

fn permute(g: &mut Gen) -> Case {
    let s = vec![g.size(1, 3), g.size(1, 4), g.inner(), g.size(1, 2)];
    let mut perm = vec![0, 1, 2, 3];
    for i in (1..4).rev() {
        let j = g.size(0, i);
        perm.swap(i, j);
    }
    let data = g.uniform(numel(&s), -1.0, 1.0);
    let (s2, p2) = (s.clone(), perm.clone());
    Case::new(
        "permute",
        format!("{s:?} perm {perm:?}"),
        vec![Input::var(&s, data)],
        Box::new(move |v: &[Var]| v[0].permute(&perm)),
        Box::new(move |x| permute_ref(&x[0], &s2, &p2)),
    )
}

fn concat(g: &mut Gen) -> Case {
    let axis = g.size(0, 2);
    let base = vec![g.size(1, 3), g.size(1, 3), g.inner()];
    let k = g.size(2, 3);
    let shapes: Vec<Vec<usize>> = (0..k)
        .map(|_| {
            let mut s = base.clone();
            s[axis] = g.size(1, 4);
            s
        })
        .collect();
    let inputs: Vec<Input> = shapes
        .iter()
        .map(|s| Input::var(s, g.uniform(numel(s), -1.0, 1.0)))
        .collect();
    let sh2 = shapes.clone();
    Case::new(
        "concat",
        format!("{shapes:?} axis {axis}"),
        inputs,
        Box::new(move |v: &[Var]| Var::concat(v, axis)),
        Box::new(move |x| {
            let ts: Vec<Tensor> = x
                .iter()
                .zip(&sh2)
                .map(|(d, s)| Tensor::from_vec(s, d.iter().map(|&v| v as f32).collect()))
                .collect();
            // Data movement only: concatenate the f64 data by index, using the f32 tensor to get
            // the layout (each element's source), then read the f64 values.
            let idx: Vec<Tensor> = ts
                .iter()
                .enumerate()
                .map(|(j, t)| {
                    Tensor::from_vec(
                        t.shape(),
                        (0..t.numel()).map(|i| (j * 100000 + i) as f32).collect(),
                    )
                })
                .collect();
            let refs: Vec<&Tensor> = idx.iter().collect();
            Tensor::concat(&refs, axis)
                .data()
                .iter()
                .map(|&c| {
                    let c = c as usize;
                    x[c / 100000][c % 100000]
                })
                .collect()
        }),
    )
}

fn slice(g: &mut Gen) -> Case {
    let s = vec![g.size(1, 3), g.size(2, 6), g.inner()];
    let axis = g.size(0, 2);
    let n = s[axis];
    let start = g.size(0, n - 1);
    let end = g.size(start + 1, n);
    let data = g.uniform(numel(&s), -1.0, 1.0);
    let s2 = s.clone();
    Case::new(
        "slice",
        format!("{s:?} axis {axis} {start}..{end}"),
        vec![Input::var(&s, data)],
        Box::new(move |v: &[Var]| v[0].slice(axis, start, end)),
        Box::new(move |x| {
            let st = strides(&s2);
            (0..x[0].len())
                .filter(|i| {
                    let c = (i / st[axis]) % s2[axis];
                    c >= start && c < end
                })
                .map(|i| x[0][i])
                .collect()
        }),
    )
}

fn index_select(g: &mut Gen) -> Case {
    let s = vec![g.size(1, 3), g.size(2, 5), g.inner()];
    let axis = g.size(0, 2);
    let m = g.size(1, 6);
    let idx: Vec<usize> = (0..m).map(|_| g.size(0, s[axis] - 1)).collect();
    let data = g.uniform(numel(&s), -1.0, 1.0);
    let (s2, i2) = (s.clone(), idx.clone());
    Case::new(
        "index_select",
        format!("{s:?} axis {axis} idx {idx:?}"),
        vec![Input::var(&s, data)],
        Box::new(move |v: &[Var]| v[0].index_select(axis, &idx)),
        Box::new(move |x| {
            let outer: usize = s2[..axis].iter().product();
            let inner: usize = s2[axis + 1..].iter().product();
            let n = s2[axis];
            let mut y = Vec::new();
            for o in 0..outer {
                for &i in &i2 {
                    for k in 0..inner {
                        y.push(x[0][(o * n + i) * inner + k]);
                    }
                }
            }
            y
        }),
    )
}

fn broadcast_to(g: &mut Gen) -> Case {
    let to = shape(g);
    let from = broadcastable(g, &to);
    let data = g.uniform(numel(&from), -1.0, 1.0);
    let (f2, t2) = (from.clone(), to.clone());
    Case::new(
        "broadcast_to",
        format!("{from:?} → {to:?}"),
        vec![Input::var(&from, data)],
        Box::new(move |v: &[Var]| v[0].broadcast_to(&to)),
        Box::new(move |x| bcast(&x[0], &f2, &t2)),
    )
}

fn matmul_case(g: &mut Gen, batched: bool) -> Case {
    let (m, k, n) = (g.size(1, 9), g.inner(), g.size(1, 17));
    let (ta, tb) = (g.size(0, 1) == 1, g.size(0, 1) == 1);
    let b = if batched { g.size(1, 3) } else { 1 };
    let ash = if ta { (k, m) } else { (m, k) };
    let bsh = if tb { (n, k) } else { (k, n) };
    let (sa, sb) = if batched {
        (vec![b, ash.0, ash.1], vec![b, bsh.0, bsh.1])
    } else {
        (vec![ash.0, ash.1], vec![bsh.0, bsh.1])
    };
    let inputs = vec![
        Input::var(&sa, g.uniform(numel(&sa), -1.0, 1.0)),
        Input::var(&sb, g.uniform(numel(&sb), -1.0, 1.0)),
    ];
    Case::new(
        if batched { "bmm" } else { "matmul" },
        format!(
            "{sa:?}{} · {sb:?}{}",
            if ta { "ᵀ" } else { "" },
            if tb { "ᵀ" } else { "" }
        ),
        inputs,
        Box::new(move |v: &[Var]| {
            if batched {
                v[0].bmm_t(v[1], ta, tb)
            } else {
                v[0].matmul_t(v[1], ta, tb)
            }
        }),
        Box::new(move |x| {
            let (na, nb) = (ash.0 * ash.1, bsh.0 * bsh.1);
            (0..b)
                .flat_map(|i| {
                    matmul::matmul_reference(
                        &x[0][i * na..(i + 1) * na],
                        ash,
                        &x[1][i * nb..(i + 1) * nb],
                        bsh,
                        ta,
                        tb,
                    )
                })
                .collect()
        }),
    )
}

fn softmax_case(g: &mut Gen) -> Case {
    let s = vec![g.size(1, 3), g.size(1, 4), g.inner()];
    let axis = g.size(0, 2);
    let data = g.uniform(numel(&s), -3.0, 3.0);
    let s2 = s.clone();
    Case::new(
        "softmax",
        format!("{s:?} axis {axis}"),
        vec![Input::var(&s, data)],
        Box::new(move |v: &[Var]| v[0].softmax(axis)),
        Box::new(move |x| {
            let outer: usize = s2[..axis].iter().product();
            let inner: usize = s2[axis + 1..].iter().product();
            softmax::softmax_reference(&x[0], outer, s2[axis], inner)
        }),
    )
}

fn where_case(g: &mut Gen) -> Case {
    let s = shape(g);
    let n = numel(&s);
    let cond: Vec<f32> = (0..n).map(|_| (g.size(0, 1)) as f32).collect();
    let c2 = cond.clone();
    let ct = Tensor::from_vec(&s, cond);
    Case::new(
        "where",
        format!("{s:?}"),
        vec![
            Input::var(&s, g.uniform(n, -1.0, 1.0)),
            Input::var(&s, g.uniform(n, -1.0, 1.0)),
        ],
        Box::new(move |v: &[Var]| Var::where_(&ct, v[0], v[1])),
        Box::new(move |x| {
            (0..c2.len())
                .map(|i| if c2[i] != 0.0 { x[0][i] } else { x[1][i] })
                .collect()
        }),
    )
}

fn mask_mul(g: &mut Gen) -> Case {
    let s = shape(g);
    let ms = broadcastable(g, &s);
    let mask: Vec<f32> = (0..numel(&ms)).map(|_| g.size(0, 1) as f32).collect();
    let mt = Tensor::from_vec(&ms, mask.clone());
    let m64: Vec<f64> = mask.iter().map(|&v| v as f64).collect();
    let (s2, ms2) = (s.clone(), ms.clone());
    Case::new(
        "mask_mul",
        format!("{s:?} mask {ms:?}"),
        vec![Input::var(&s, g.uniform(numel(&s), -1.0, 1.0))],
        Box::new(move |v: &[Var]| v[0].mask_mul(&mt)),
        Box::new(move |x| {
            let m = bcast(&m64, &ms2, &s2);
            x[0].iter().zip(&m).map(|(a, b)| a * b).collect()
        }),
    )
}
