//! Finite-difference gradient checks (used by `tests/gradcheck.rs` and module tests).
//!
//! A [`Case`] pairs an f32 computation on the tape with an f64 reference of the same function.
//! [`check`] then verifies, for random input directions `u` and a random output cotangent `v`:
//!
//! 1. the f32 forward agrees with the f64 reference (values);
//! 2. `Σᵢ ⟨backward(v)ᵢ, uᵢ⟩` agrees with the f64 central difference
//!    `(⟨ref(x + εu), v⟩ − ⟨ref(x − εu), v⟩) / 2ε` (ε = 1e-6), relative tolerance `rtol`;
//! 3. `f(x) + f(x)` with the same leaves gives exactly twice the gradient (catches a backward that
//!    overwrites instead of accumulating);
//! 4. the no-grad tape gives bit-identical outputs;
//! 5. every op recorded is listed in [`OPS`], and the case's own op was recorded.
//!
//! Cost: a handful of forwards and two backwards, whatever the input size.

use crate::autograd::ops::OPS;
use crate::autograd::{Tape, Var};
use crate::tensor::{Rng, Tensor, numel};

/// One input of a case.
pub struct Input {
    /// Shape.
    pub shape: Vec<usize>,
    /// Values (f64, rounded to f32 for the tape; the reference sees the rounded values too).
    pub data: Vec<f64>,
    /// Whether gradients are checked for this input (otherwise it is a constant).
    pub differentiable: bool,
}

impl Input {
    /// A differentiable input.
    pub fn var(shape: &[usize], data: Vec<f64>) -> Self {
        assert_eq!(
            numel(shape),
            data.len(),
            "gradcheck Input: shape/data mismatch"
        );
        Input {
            shape: shape.to_vec(),
            data: data.into_iter().map(|v| v as f32 as f64).collect(),
            differentiable: true,
        }
    }
    /// A constant input.
    pub fn constant(shape: &[usize], data: Vec<f64>) -> Self {
        Input {
            differentiable: false,
            ..Input::var(shape, data)
        }
    }
}

/// The f32 computation on the tape.
pub type Build = Box<dyn for<'t> Fn(&[Var<'t>]) -> Var<'t>>;
/// The f64 reference: input data (in order, all inputs) → output data (row-major).
pub type Reference = Box<dyn Fn(&[Vec<f64>]) -> Vec<f64>>;

/// A gradient-check case.
pub struct Case {
    /// The op under test (must be in [`OPS`] and recorded by `build`).
    pub op: &'static str,
    /// Human-readable description (shapes, options) for failure messages.
    pub label: String,
    /// Inputs.
    pub inputs: Vec<Input>,
    /// f32 tape computation.
    pub build: Build,
    /// f64 reference.
    pub reference: Reference,
    /// Relative tolerance of the directional-derivative comparison.
    pub rtol: f64,
    /// Tolerance of the value comparison, relative to the reference's largest magnitude.
    pub vtol: f64,
}

impl Case {
    /// A case with default tolerances (rtol 2e-3, vtol 1e-4).
    pub fn new(
        op: &'static str,
        label: impl Into<String>,
        inputs: Vec<Input>,
        build: Build,
        reference: Reference,
    ) -> Self {
        Case {
            op,
            label: label.into(),
            inputs,
            build,
            reference,
            rtol: 2e-3,
            vtol: 1e-4,
        }
    }
    /// Overrides the gradient tolerance.
    pub fn rtol(mut self, rtol: f64) -> Self {
        self.rtol = rtol;
        self
    }
    /// Overrides the value tolerance.
    pub fn vtol(mut self, vtol: f64) -> Self {
        self.vtol = vtol;
        self
    }
}

fn leaves<'t>(tape: &'t Tape, inputs: &[Input]) -> Vec<Var<'t>> {
    inputs
        .iter()
        .map(|i| {
            let t = Tensor::from_vec(&i.shape, i.data.iter().map(|&v| v as f32).collect());
            if i.differentiable {
                tape.leaf(t)
            } else {
                tape.constant(t)
            }
        })
        .collect()
}

fn dot(a: &[f64], b: &[f64]) -> f64 {
    a.iter().zip(b).map(|(x, y)| x * y).sum()
}

/// What a passing check measured.
#[derive(Debug)]
pub struct Report {
    /// `Σ⟨grad, u⟩` from the tape.
    pub analytic: f64,
    /// The f64 central difference.
    pub numeric: f64,
}

/// Runs every check of the module docs; `Err` says which one failed and by how much.
pub fn check(case: &Case, seed: u64) -> Result<Report, String> {
    let ctx = format!("{} [{}] seed {seed}", case.op, case.label);
    let x64: Vec<Vec<f64>> = case.inputs.iter().map(|i| i.data.clone()).collect();
    let ref_out = (case.reference)(&x64);

    // 1. values
    let tape = Tape::new();
    let vars = leaves(&tape, &case.inputs);
    let y = (case.build)(&vars);
    let y_val = y.to_tensor();
    if y_val.numel() != ref_out.len() {
        return Err(format!(
            "{ctx}: output has {} elements ({:?}), reference {}",
            y_val.numel(),
            y_val.shape(),
            ref_out.len()
        ));
    }
    let scale = ref_out.iter().fold(0.0f64, |m, v| m.max(v.abs())).max(1e-6);
    let verr = y_val
        .data()
        .iter()
        .zip(&ref_out)
        .fold(0.0f64, |m, (&a, &b)| m.max((a as f64 - b).abs()));
    if verr > case.vtol * scale || !verr.is_finite() {
        return Err(format!(
            "{ctx}: forward differs from reference by {verr:.3e} (scale {scale:.3e})"
        ));
    }
    // 5. op coverage
    let names = tape.op_names();
    if let Some(n) = names.iter().find(|n| !OPS.contains(n)) {
        return Err(format!("{ctx}: op `{n}` is recorded but not listed in OPS"));
    }
    if !names.contains(&case.op) {
        return Err(format!(
            "{ctx}: the case never records `{}` (recorded: {names:?})",
            case.op
        ));
    }

    // 2. directional derivative
    let mut rng = Rng::new(seed ^ 0xa5a5_5a5a);
    let v: Vec<f64> = (0..ref_out.len())
        .map(|_| rng.normal() as f32 as f64)
        .collect();
    let u: Vec<Vec<f64>> = case
        .inputs
        .iter()
        .map(|i| {
            if i.differentiable {
                (0..i.data.len()).map(|_| rng.normal()).collect()
            } else {
                vec![0.0; i.data.len()]
            }
        })
        .collect();
    let v_t = Tensor::from_vec(y_val.shape(), v.iter().map(|&x| x as f32).collect());
    let grads = tape.backward_with(y, v_t.clone());
    let mut analytic = 0.0;
    let mut abs_scale = 0.0;
    let mut g1: Vec<Option<Tensor>> = Vec::new();
    for ((inp, var), ui) in case.inputs.iter().zip(&vars).zip(&u) {
        if !inp.differentiable {
            g1.push(None);
            continue;
        }
        let g = grads
            .get(*var)
            .cloned()
            .unwrap_or_else(|| Tensor::zeros(&inp.shape));
        if !g.all_finite() {
            return Err(format!("{ctx}: gradient has non-finite values"));
        }
        let gd: Vec<f64> = g.data().iter().map(|&x| x as f64).collect();
        analytic += dot(&gd, ui);
        abs_scale += gd.iter().zip(ui).map(|(a, b)| (a * b).abs()).sum::<f64>();
        g1.push(Some(g));
    }
    let eps = 1e-6;
    let shifted = |s: f64| -> Vec<Vec<f64>> {
        x64.iter()
            .zip(&u)
            .map(|(x, ui)| x.iter().zip(ui).map(|(a, b)| a + s * b).collect())
            .collect()
    };
    let fp = (case.reference)(&shifted(eps));
    let fm = (case.reference)(&shifted(-eps));
    let numeric = (dot(&fp, &v) - dot(&fm, &v)) / (2.0 * eps);
    let err = (analytic - numeric).abs();
    let tol = case.rtol * numeric.abs().max(0.05 * abs_scale) + 1e-9;
    if err > tol || err.is_nan() {
        return Err(format!(
            "{ctx}: VJP {analytic:.6e} vs finite difference {numeric:.6e} (error {err:.3e} > tol {tol:.3e})"
        ));
    }

    // 3. reuse: f(x) + f(x)
    let tape2 = Tape::new();
    let vars2 = leaves(&tape2, &case.inputs);
    let y2 = (case.build)(&vars2) + (case.build)(&vars2);
    let grads2 = tape2.backward_with(y2, v_t);
    for (k, (g, var)) in g1.iter().zip(&vars2).enumerate() {
        let Some(g) = g else { continue };
        let g2 = grads2
            .get(*var)
            .cloned()
            .unwrap_or_else(|| Tensor::zeros(g.shape()));
        let gs = g.abs_max().max(1e-12) as f64;
        let worst = g.data().iter().zip(g2.data()).fold(0.0f64, |m, (&a, &b)| {
            m.max((2.0 * a as f64 - b as f64).abs())
        });
        // Not exact: a broadcast or matmul gradient sums many terms, and the second f(x) adds to
        // partial sums of the first. An overwrite bug loses a whole f(x) (error = 100 % of g).
        if worst > 1e-3 * gs {
            return Err(format!(
                "{ctx}: f(x)+f(x) gradient of input {k} is not twice f(x)'s (max error {worst:.3e}, scale {gs:.3e}) — does a backward overwrite instead of accumulate?"
            ));
        }
    }

    // 4. no_grad identical
    let tape3 = Tape::no_grad();
    let vars3 = leaves(&tape3, &case.inputs);
    let y3 = (case.build)(&vars3).to_tensor();
    if y3 != y_val {
        return Err(format!(
            "{ctx}: no_grad output differs from the recorded output"
        ));
    }
    Ok(Report { analytic, numeric })
}

/// Random shapes and values for gradient-check cases.
pub struct Gen {
    rng: Rng,
}

/// Inner-axis sizes around SIMD lane and tile widths.
pub const AWKWARD: [usize; 10] = [1, 7, 8, 9, 15, 16, 17, 127, 128, 129];

impl Gen {
    /// A generator for `seed`.
    pub fn new(seed: u64) -> Self {
        Gen {
            rng: Rng::new(seed),
        }
    }
    /// The underlying RNG.
    pub fn rng(&mut self) -> &mut Rng {
        &mut self.rng
    }
    /// One of [`AWKWARD`].
    pub fn inner(&mut self) -> usize {
        AWKWARD[self.rng.below(AWKWARD.len())]
    }
    /// A size in `lo..=hi`.
    pub fn size(&mut self, lo: usize, hi: usize) -> usize {
        lo + self.rng.below(hi - lo + 1)
    }
    /// Uniform values in `[lo, hi)`.
    pub fn uniform(&mut self, n: usize, lo: f64, hi: f64) -> Vec<f64> {
        (0..n).map(|_| self.rng.uniform(lo, hi)).collect()
    }
    /// Uniform values in `[lo, hi)` at least `margin` away from every kink.
    pub fn away_from(
        &mut self,
        n: usize,
        lo: f64,
        hi: f64,
        kinks: &[f64],
        margin: f64,
    ) -> Vec<f64> {
        (0..n)
            .map(|_| {
                loop {
                    let v = self.rng.uniform(lo, hi);
                    if kinks.iter().all(|k| (v - k).abs() >= margin) {
                        break v;
                    }
                }
            })
            .collect()
    }
    /// `n` values in `[lo, hi)`, pairwise at least `gap` apart (for min/max/argmax cases; make sure
    /// `n · gap` is well below `hi − lo`).
    pub fn distinct(&mut self, n: usize, lo: f64, hi: f64, gap: f64) -> Vec<f64> {
        let mut out: Vec<f64> = Vec::with_capacity(n);
        while out.len() < n {
            let v = self.rng.uniform(lo, hi);
            if out.iter().all(|w| (v - w).abs() >= gap) {
                out.push(v);
            }
        }
        out
    }
}
