//! Adam exactly as `torch.optim.Adam` computes it on the CPU (single-tensor path, `foreach` and
//! `fused` off, `amsgrad = False`, `maximize = False`, no weight decay).
//!
//! For step t = 1, 2, … and each parameter θ with gradient g (all tensor arithmetic in f32, the
//! scalars computed in f64 and rounded once to f32, as PyTorch passes Python floats to its kernels):
//!
//! ```text
//! m ← m + (1 − β₁)·(g − m)                       (exp_avg.lerp_(g, 1 − β₁))
//! v ← v·β₂ + (1 − β₂)·g·g                        (exp_avg_sq.mul_(β₂).addcmul_(g, g, 1 − β₂))
//! step_size = lr / (1 − β₁ᵗ)                     (f64)
//! denom = √v / √(1 − β₂ᵗ) + ε
//! θ ← θ + (−step_size)·m / denom                 (addcdiv_)
//! ```
//!
//! `lerp_` with weight w < 0.5 evaluates `m + w·(g − m)`; weight ≥ 0.5 uses `g − (g − m)·(1 − w)`
//! (PyTorch's formula; only reachable with β₁ ≤ 0.5).

use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use crate::autograd::Grads;
use crate::error::{Error, Result};
use crate::nn::{ParamId, ParamStore};
use crate::tensor::Tensor;
use crate::tensor::kernels::{CHUNK, PAR_MIN_ELEMS};

/// One chunk of a parameter with its two moments and its gradient, as `zip` nests them.
type Chunks<'a> = (((&'a mut [f32], &'a mut [f32]), &'a mut [f32]), &'a [f32]);

/// Adam's hyper-parameters (reference: lr 1e-4, β = (0.9, 0.999), ε = 1e-8).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct AdamConfig {
    /// Learning rate (changed per epoch by the schedule, see [`Adam::set_lr`]).
    pub lr: f64,
    /// β₁: decay of the first moment.
    pub beta1: f64,
    /// β₂: decay of the second moment.
    pub beta2: f64,
    /// ε added to the denominator.
    pub eps: f64,
}

impl Default for AdamConfig {
    fn default() -> Self {
        AdamConfig {
            lr: 1e-4,
            beta1: 0.9,
            beta2: 0.999,
            eps: 1e-8,
        }
    }
}

/// The optimiser state for checkpoints: the step count and, per trainable parameter (by its
/// `ParamStore` name, in store order), the first and second moments.
#[derive(Clone, Debug, PartialEq)]
pub struct AdamState {
    /// Number of steps taken (PyTorch's per-parameter `step`; all parameters step together here).
    pub step: u64,
    /// `(name, exp_avg, exp_avg_sq)` for every parameter that has been stepped at least once.
    pub moments: Vec<(String, Tensor, Tensor)>,
}

/// Adam over the trainable parameters of a [`ParamStore`].
#[derive(Clone, Debug)]
pub struct Adam {
    config: AdamConfig,
    step: u64,
    /// Moments by parameter index (`None` until the first step).
    moments: Vec<Option<(Tensor, Tensor)>>,
}

impl Adam {
    /// A fresh optimiser (step 0, zero moments created lazily, like PyTorch).
    pub fn new(config: AdamConfig) -> Self {
        Adam {
            config,
            step: 0,
            moments: Vec::new(),
        }
    }

    /// The hyper-parameters.
    pub fn config(&self) -> &AdamConfig {
        &self.config
    }

    /// Sets the learning rate (call once per epoch with [`MultiStepLr::lr`](super::MultiStepLr::lr)).
    pub fn set_lr(&mut self, lr: f64) {
        self.config.lr = lr;
    }

    /// The current learning rate.
    pub fn lr(&self) -> f64 {
        self.config.lr
    }

    /// Steps taken so far.
    pub fn step_count(&self) -> u64 {
        self.step
    }

    /// One update of every trainable parameter of `store` from `grads`.
    ///
    /// Nothing is changed unless every check passes first:
    ///
    /// # Errors
    /// * [`Error::MissingGradient`] naming a trainable parameter that received no gradient;
    /// * [`Error::Numeric`] naming a parameter whose gradient has a NaN/Inf or the wrong shape.
    pub fn step(&mut self, store: &mut ParamStore, grads: &Grads) -> Result<()> {
        let list = grads.for_params(store)?;
        for (id, g) in &list {
            if g.shape() != store.get(*id).shape() {
                return Err(Error::Numeric(format!(
                    "gradient of `{}` has shape {:?}, parameter {:?}",
                    store.name(*id),
                    g.shape(),
                    store.get(*id).shape()
                )));
            }
            if !g.all_finite() {
                let bad = g.data().iter().filter(|v| !v.is_finite()).count();
                return Err(Error::Numeric(format!(
                    "gradient of `{}` has {bad} non-finite value(s); step refused",
                    store.name(*id)
                )));
            }
        }
        self.apply(store, &list);
        Ok(())
    }

    fn apply(&mut self, store: &mut ParamStore, grads: &[(ParamId, &Tensor)]) {
        self.step += 1;
        let c = &self.config;
        let t = self.step as f64;
        let w1 = 1.0 - c.beta1; // lerp weight
        let bc1 = 1.0 - c.beta1.powf(t);
        let bc2 = 1.0 - c.beta2.powf(t);
        let step_size = c.lr / bc1;
        let bc2_sqrt = bc2.powf(0.5); // Python `bias_correction2 ** 0.5`
        let (w1f, b2f, one_m_b2f) = (w1 as f32, c.beta2 as f32, (1.0 - c.beta2) as f32);
        let (neg_step, bc2s, epsf) = ((-step_size) as f32, bc2_sqrt as f32, c.eps as f32);
        if self.moments.len() < store.len() {
            self.moments.resize(store.len(), None);
        }
        for (id, g) in grads {
            let shape = store.get(*id).shape().to_vec();
            let (m, v) = self.moments[id.index()]
                .get_or_insert_with(|| (Tensor::zeros(&shape), Tensor::zeros(&shape)));
            let p = store.get_mut(*id);
            let (pd, md, vd, gd) = (p.data_mut(), m.data_mut(), v.data_mut(), g.data());
            let update = |(((p, m), v), g): Chunks<'_>| {
                for i in 0..p.len() {
                    let gi = g[i];
                    m[i] = if w1f < 0.5 {
                        m[i] + w1f * (gi - m[i])
                    } else {
                        gi - (gi - m[i]) * (1.0 - w1f)
                    };
                    v[i] = v[i] * b2f + one_m_b2f * gi * gi;
                    let denom = v[i].sqrt() / bc2s + epsf;
                    p[i] += neg_step * m[i] / denom;
                }
            };
            // Every element is updated on its own, so splitting the parameter changes no byte.
            if pd.len() >= PAR_MIN_ELEMS {
                pd.par_chunks_mut(CHUNK)
                    .zip(md.par_chunks_mut(CHUNK))
                    .zip(vd.par_chunks_mut(CHUNK))
                    .zip(gd.par_chunks(CHUNK))
                    .for_each(update);
            } else {
                update((((pd, md), vd), gd));
            }
        }
    }

    /// The state for a checkpoint (moments named by the store's names).
    pub fn state(&self, store: &ParamStore) -> AdamState {
        let moments = store
            .ids()
            .filter_map(|id| {
                self.moments
                    .get(id.index())
                    .and_then(|m| m.as_ref())
                    .map(|(m, v)| (store.name(id).to_string(), m.clone(), v.clone()))
            })
            .collect();
        AdamState {
            step: self.step,
            moments,
        }
    }

    /// An optimiser resumed from a checkpointed state.
    ///
    /// # Errors
    /// [`Error::Weights`] if a moment names a parameter `store` does not have, a frozen parameter,
    /// or has the wrong shape.
    pub fn from_state(config: AdamConfig, state: &AdamState, store: &ParamStore) -> Result<Self> {
        let mut moments = vec![None; store.len()];
        for (name, m, v) in &state.moments {
            let id = store.find(name).ok_or_else(|| {
                Error::Weights(format!("optimiser state for unknown parameter `{name}`"))
            })?;
            if !store.is_trainable(id) {
                return Err(Error::Weights(format!(
                    "optimiser state for frozen parameter `{name}`"
                )));
            }
            let shape = store.get(id).shape();
            if m.shape() != shape || v.shape() != shape {
                return Err(Error::Weights(format!(
                    "optimiser state for `{name}` has shapes {:?}/{:?}, parameter {:?}",
                    m.shape(),
                    v.shape(),
                    shape
                )));
            }
            moments[id.index()] = Some((m.clone(), v.clone()));
        }
        Ok(Adam {
            config,
            step: state.step,
            moments,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::autograd::Tape;

    fn grads_of(store: &ParamStore, g: &[(ParamId, Vec<f32>)]) -> Grads {
        // ⟨p, c⟩ has gradient c.
        let tape = Tape::new();
        let mut total = None;
        for (id, c) in g {
            let p = tape.param(store, *id);
            let c = tape.constant(Tensor::from_vec(p.shape().as_slice(), c.clone()));
            let s = (p * c).sum();
            total = Some(match total {
                None => s,
                Some(t) => t + s,
            });
        }
        tape.backward(total.unwrap())
    }

    /// Two steps by hand in f64 (the f32 path agrees to rounding).
    #[test]
    fn matches_hand_computed_steps() {
        let mut store = ParamStore::new();
        let w = store.add("w", Tensor::from_vec(&[3], vec![1.0, -2.0, 0.5]), true);
        let mut opt = Adam::new(AdamConfig {
            lr: 0.1,
            ..AdamConfig::default()
        });
        let g1 = [0.5f64, -1.0, 2e-3];
        let g2 = [-0.25f64, 3.0, 0.0];
        let mut p = [1.0f64, -2.0, 0.5];
        let (mut m, mut v) = ([0.0f64; 3], [0.0f64; 3]);
        for (t, g) in [g1, g2].iter().enumerate() {
            let t = (t + 1) as i32;
            let gs = grads_of(&store, &[(w, g.iter().map(|&x| x as f32).collect())]);
            opt.step(&mut store, &gs).unwrap();
            for i in 0..3 {
                m[i] = 0.9 * m[i] + 0.1 * g[i];
                v[i] = 0.999 * v[i] + 0.001 * g[i] * g[i];
                let mh = m[i] / (1.0 - 0.9f64.powi(t));
                let vh = v[i] / (1.0 - 0.999f64.powi(t));
                p[i] -= 0.1 * mh / (vh.sqrt() + 1e-8);
            }
            for (i, want) in p.iter().enumerate() {
                let got = store.get(w).data()[i] as f64;
                assert!(
                    (got - want).abs() < 1e-6,
                    "step {t} elem {i}: {got} vs {want}"
                );
            }
        }
        // First step moves each coordinate by ≈ lr·sign(g) (bias correction).
        assert_eq!(opt.step_count(), 2);
        // A zero gradient at step 2 still moves element 2 through its first moment.
        assert!(store.get(w).data()[2] < 0.5 - 0.1);
    }

    #[test]
    fn exact_first_step_in_f32() {
        // Step 1: m = 0.1 g, v = 0.001 g², step_size = lr / 0.1, √(1 − β₂) rounding as PyTorch.
        let mut store = ParamStore::new();
        let w = store.add("w", Tensor::from_vec(&[1], vec![0.0]), true);
        let mut opt = Adam::new(AdamConfig::default());
        let g = grads_of(&store, &[(w, vec![2.0])]);
        opt.step(&mut store, &g).unwrap();
        let m = 0.0f32 + 0.1f32 * 2.0;
        let v = 0.0f32 * 0.999f32 + 0.001f32 * 2.0 * 2.0;
        let denom = v.sqrt() / ((1.0f64 - 0.999).sqrt() as f32) + 1e-8f32;
        let expect = 0.0f32 + (-(1e-4f64 / (1.0 - 0.9)) as f32) * m / denom;
        assert_eq!(store.get(w).data()[0], expect);
        assert!((expect + 1e-4).abs() < 1e-9);
    }

    #[test]
    fn refuses_missing_and_non_finite_gradients() {
        let mut store = ParamStore::new();
        let a = store.add("enc.a", Tensor::ones(&[2]), true);
        let b = store.add("enc.b", Tensor::ones(&[2]), true);
        let mut opt = Adam::new(AdamConfig::default());
        let g = grads_of(&store, &[(a, vec![1.0, 1.0])]);
        let e = opt.step(&mut store, &g).unwrap_err().to_string();
        assert!(e.contains("enc.b"), "{e}");
        let g = grads_of(&store, &[(a, vec![1.0, 1.0]), (b, vec![f32::NAN, 0.0])]);
        let e = opt.step(&mut store, &g).unwrap_err().to_string();
        assert!(e.contains("enc.b") && e.contains("non-finite"), "{e}");
        // Nothing moved, no step counted.
        assert_eq!(store.get(a).data(), &[1.0, 1.0]);
        assert_eq!(opt.step_count(), 0);
        // Frozen parameters are skipped.
        store.set_trainable(b, false);
        let g = grads_of(&store, &[(a, vec![1.0, 1.0])]);
        opt.step(&mut store, &g).unwrap();
        assert_eq!(store.get(b).data(), &[1.0, 1.0]);
        assert!(store.get(a).data()[0] < 1.0);
    }

    #[test]
    fn state_round_trip_continues_identically() {
        let mut store = ParamStore::new();
        let a = store.add("a", Tensor::from_vec(&[2], vec![0.3, -0.7]), true);
        let mut opt = Adam::new(AdamConfig::default());
        let gs = |s: &ParamStore, k: f32| grads_of(s, &[(a, vec![k, -2.0 * k])]);
        for k in 0..3 {
            let g = gs(&store, k as f32 + 0.5);
            opt.step(&mut store, &g).unwrap();
        }
        let state = opt.state(&store);
        assert_eq!(state.step, 3);
        assert_eq!(state.moments.len(), 1);
        let mut store2 = store.clone();
        let mut opt2 = Adam::from_state(AdamConfig::default(), &state, &store2).unwrap();
        let (g1, g2) = (gs(&store, 9.0), gs(&store2, 9.0));
        opt.step(&mut store, &g1).unwrap();
        opt2.step(&mut store2, &g2).unwrap();
        assert_eq!(store.get(a), store2.get(a));
        let bad = AdamState {
            step: 1,
            moments: vec![("zz".into(), Tensor::zeros(&[2]), Tensor::zeros(&[2]))],
        };
        assert!(Adam::from_state(AdamConfig::default(), &bad, &store).is_err());
    }
}
