//! Layers: small structs of [`ParamId`]s registered in a [`ParamStore`] under the reference
//! checkpoint's names, with a `forward(&Ctx, x)`.
//!
//! A [`Ctx`] carries what every forward needs: the tape, the (read-only) store and the BatchNorm
//! mode. Training-mode BatchNorm records its batch statistics in the context; after the forward,
//! [`Ctx::into_updates`] hands them back as [`RunningStatUpdates`], applied to the store with
//! [`RunningStatUpdates::apply`] (outside the tape, in call order, like PyTorch's in-place update).
//!
//! Naming: a layer built with name `n` owns `n.weight`, `n.bias`, … exactly as PyTorch's
//! `named_parameters()` / `named_buffers()` would call them (`num_batches_tracked` is not kept).

use std::cell::RefCell;
use std::rc::Rc;

use crate::autograd::collective::Collective;
use crate::autograd::{Tape, Var};
use crate::nn::compat::{BnBatchStats, BnMode, Conv2dParams, update_running_stats};
use crate::nn::{ParamId, ParamStore};
use crate::tensor::Tensor;
use crate::tensor::rng::fnv1a64;

/// BatchNorm ε (PyTorch default, §0).
pub const BN_EPS: f32 = 1e-5;
/// BatchNorm running-statistics momentum (PyTorch default, §0).
pub const BN_MOMENTUM: f32 = 0.1;

/// `prefix` joined with `name`: `"a.b" + "c" = "a.b.c"`; an empty prefix or one ending in `/`
/// (a component, `encoder/`) takes no dot.
pub fn join(prefix: &str, name: &str) -> String {
    if prefix.is_empty() || prefix.ends_with('/') {
        format!("{prefix}{name}")
    } else {
        format!("{prefix}.{name}")
    }
}

/// Where new parameters go: the store, a name prefix and the seed of their initial values.
///
/// Initial values are PyTorch's defaults (§2.13): conv weight and bias `U(±1/√fan_in)`, BatchNorm
/// γ = 1, β = 0, running mean 0, variance 1. Every tensor's draw is seeded by `seed` and the
/// hash of its full name, so a model's initial weights do not depend on construction order.
pub struct Builder<'s> {
    /// The store that receives the tensors.
    pub store: &'s mut ParamStore,
    /// Seed of the initial values.
    pub seed: u64,
}

impl<'s> Builder<'s> {
    /// A builder over `store`.
    pub fn new(store: &'s mut ParamStore, seed: u64) -> Self {
        Builder { store, seed }
    }

    fn seed_for(&self, name: &str) -> u64 {
        fnv1a64(name) ^ self.seed.wrapping_mul(0x9e37_79b9_7f4a_7c15)
    }

    /// A trainable tensor drawn from `U(-b, b)`.
    pub fn uniform(&mut self, name: &str, shape: &[usize], b: f32) -> ParamId {
        let t = Tensor::rand_uniform(shape, -b, b, self.seed_for(name));
        self.store.add(name, t, true)
    }

    /// A parameter with a given value.
    pub fn param(&mut self, name: &str, value: Tensor, trainable: bool) -> ParamId {
        self.store.add(name, value, trainable)
    }

    /// A buffer with a given value.
    pub fn buffer(&mut self, name: &str, value: Tensor) -> ParamId {
        self.store.add_buffer(name, value)
    }
}

/// Running-statistics updates collected during one forward pass.
#[derive(Default)]
pub struct RunningStatUpdates {
    items: Vec<(ParamId, ParamId, BnBatchStats)>,
}

impl RunningStatUpdates {
    /// Number of BatchNorm calls that produced statistics.
    pub fn len(&self) -> usize {
        self.items.len()
    }

    /// True if no training-mode BatchNorm ran.
    pub fn is_empty(&self) -> bool {
        self.items.is_empty()
    }

    /// Applies every update in call order (momentum [`BN_MOMENTUM`], unbiased variance).
    pub fn apply(self, store: &mut ParamStore) {
        for (rm, rv, s) in self.items {
            let mut m = store.get(rm).clone();
            let mut v = store.get(rv).clone();
            update_running_stats(&mut m, &mut v, &s, BN_MOMENTUM);
            *store.get_mut(rm) = m;
            *store.get_mut(rv) = v;
        }
    }
}

/// The context of one forward pass.
pub struct Ctx<'t, 's> {
    /// The tape the ops are recorded on (a `Tape::no_grad()` for inference).
    pub tape: &'t Tape,
    /// The parameters.
    pub store: &'s ParamStore,
    /// BatchNorm mode of every BatchNorm in this pass.
    pub bn: BnMode,
    /// Train-mode BatchNorm statistics over every rank's shard (`--sync-bn`); `None`: this
    /// process's batch.
    bn_sync: Option<Rc<dyn Collective>>,
    updates: RefCell<RunningStatUpdates>,
}

impl<'t, 's> Ctx<'t, 's> {
    /// A context.
    pub fn new(tape: &'t Tape, store: &'s ParamStore, bn: BnMode) -> Self {
        Ctx {
            tape,
            store,
            bn,
            bn_sync: None,
            updates: RefCell::new(RunningStatUpdates::default()),
        }
    }

    /// This context with train-mode BatchNorm computing its statistics over the batch of every
    /// rank of `sync` (`SyncBatchNorm`); `None` keeps them per process.
    pub fn with_bn_sync(mut self, sync: Option<Rc<dyn Collective>>) -> Self {
        self.bn_sync = sync;
        self
    }

    /// Parameter `id` as a leaf on the tape.
    pub fn p(&self, id: ParamId) -> Var<'t> {
        self.tape.param(self.store, id)
    }

    /// The running-statistics updates recorded so far (empty in eval mode).
    pub fn into_updates(self) -> RunningStatUpdates {
        self.updates.into_inner()
    }
}

/// `nn.Conv2d` (square kernel).
#[derive(Clone, Debug)]
pub struct Conv2d {
    /// `<name>.weight`, `[out, in, k, k]`.
    pub weight: ParamId,
    /// `<name>.bias`, `[out]`.
    pub bias: Option<ParamId>,
    /// Stride, padding, dilation.
    pub params: Conv2dParams,
}

impl Conv2d {
    /// Registers `<name>.weight` (and `<name>.bias` when `bias`).
    #[allow(clippy::too_many_arguments)]
    pub fn new(
        b: &mut Builder,
        name: &str,
        cin: usize,
        cout: usize,
        k: usize,
        params: Conv2dParams,
        bias: bool,
    ) -> Self {
        let bound = 1.0 / ((cin * k * k) as f32).sqrt();
        let weight = b.uniform(&join(name, "weight"), &[cout, cin, k, k], bound);
        let bias = bias.then(|| b.uniform(&join(name, "bias"), &[cout], bound));
        Conv2d {
            weight,
            bias,
            params,
        }
    }

    /// `F.conv2d(x, weight, bias, stride, padding, dilation)`.
    pub fn forward<'t>(&self, c: &Ctx<'t, '_>, x: Var<'t>) -> Var<'t> {
        x.conv2d(c.p(self.weight), self.bias.map(|b| c.p(b)), self.params)
    }
}

/// `nn.BatchNorm2d` (ε 1e-5, momentum 0.1, affine).
#[derive(Clone, Debug)]
pub struct BatchNorm2d {
    /// γ, `<name>.weight`.
    pub weight: ParamId,
    /// β, `<name>.bias`.
    pub bias: ParamId,
    /// `<name>.running_mean` (buffer).
    pub running_mean: ParamId,
    /// `<name>.running_var` (buffer).
    pub running_var: ParamId,
}

impl BatchNorm2d {
    /// Registers the four tensors of `nn.BatchNorm2d(c)` under `name`.
    pub fn new(b: &mut Builder, name: &str, c: usize) -> Self {
        BatchNorm2d {
            weight: b.param(&join(name, "weight"), Tensor::ones(&[c]), true),
            bias: b.param(&join(name, "bias"), Tensor::zeros(&[c]), true),
            running_mean: b.buffer(&join(name, "running_mean"), Tensor::zeros(&[c])),
            running_var: b.buffer(&join(name, "running_var"), Tensor::ones(&[c])),
        }
    }

    /// Normalises with batch (train) or running (eval) statistics; in train mode the batch
    /// statistics are queued in `c` for the running-statistics update.
    pub fn forward<'t>(&self, c: &Ctx<'t, '_>, x: Var<'t>) -> Var<'t> {
        let (y, stats) = x.batch_norm_synced(
            c.p(self.weight),
            c.p(self.bias),
            c.store.get(self.running_mean),
            c.store.get(self.running_var),
            c.bn,
            BN_EPS,
            c.bn_sync.clone(),
        );
        if let Some(s) = stats {
            c.updates
                .borrow_mut()
                .items
                .push((self.running_mean, self.running_var, s));
        }
        y
    }
}

/// Monodepth2 `Conv3x3`: reflection pad 1 → 3×3 conv (bias). Owns `<name>.conv.{weight,bias}`.
#[derive(Clone, Debug)]
pub struct Conv3x3 {
    /// The convolution, `<name>.conv`.
    pub conv: Conv2d,
}

impl Conv3x3 {
    /// Registers `<name>.conv.*`.
    pub fn new(b: &mut Builder, name: &str, cin: usize, cout: usize) -> Self {
        Conv3x3 {
            conv: Conv2d::new(
                b,
                &join(name, "conv"),
                cin,
                cout,
                3,
                Conv2dParams::new(1, 0, 1),
                true,
            ),
        }
    }

    /// `conv(reflection_pad(x, 1))`.
    pub fn forward<'t>(&self, c: &Ctx<'t, '_>, x: Var<'t>) -> Var<'t> {
        self.conv.forward(c, x.reflection_pad2d(1))
    }
}

/// Monodepth2 `ConvBlock`: [`Conv3x3`] → ELU. Owns `<name>.conv.conv.{weight,bias}`.
#[derive(Clone, Debug)]
pub struct ConvBlock {
    /// `<name>.conv`.
    pub conv: Conv3x3,
}

impl ConvBlock {
    /// Registers `<name>.conv.conv.*`.
    pub fn new(b: &mut Builder, name: &str, cin: usize, cout: usize) -> Self {
        ConvBlock {
            conv: Conv3x3::new(b, &join(name, "conv"), cin, cout),
        }
    }

    /// `elu(conv3x3(x))`.
    pub fn forward<'t>(&self, c: &Ctx<'t, '_>, x: Var<'t>) -> Var<'t> {
        self.conv.forward(c, x).elu()
    }
}

/// `(x − 0.45) / 0.225` on every channel: the input normalisation of every encoder (§0).
pub fn normalize_input(x: Var<'_>) -> Var<'_> {
    x.affine(1.0 / 0.225, -0.45 / 0.225)
}

/// Channel count scaled by a width multiplier: `max(1, round(c · width))`.
pub fn scaled(c: usize, width: f64) -> usize {
    ((c as f64 * width).round() as usize).max(1)
}
