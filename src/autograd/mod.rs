//! Reverse-mode automatic differentiation on a tape.
//!
//! * [`Tape`]: append-only list of nodes in execution order. Every node holds its value; nodes made
//!   by ops also hold the op and their input ids. [`Tape::backward`] is one reverse `for` loop.
//! * [`Var`]: a `Copy` handle (tape reference + node id) with methods for every op.
//! * [`Op`]: forward + a **required** backward. Backward receives `grad_in[j] = None` for inputs that
//!   need no gradient (skip that work) and must **accumulate** (`+=`) into the others: the engine owns,
//!   zero-initialises and frees every gradient buffer; an op never allocates one.
//! * [`Tape::no_grad`]: the same ops without recording backward information; outputs are
//!   bit-identical to the recorded path because the forward code is the same.
//! * Parameters enter through [`Tape::param`] from a [`ParamStore`]; each
//!   parameter is one leaf per tape however often it is used, so shared weights accumulate.
//!   [`Grads::for_params`] fails with [`Error::MissingGradient`] for a trainable parameter that got
//!   no gradient.
//!
//! Values are read through [`Var::value`], which borrows the tape: drop the borrow before recording
//! another op on the same tape (a held borrow makes the next op panic with a `RefCell` message).

pub mod collective;
pub mod gradcheck;
pub mod ops;
pub mod params;
pub mod profile;

use std::cell::{Ref, RefCell};
use std::collections::BTreeMap;

use crate::autograd::params::{ParamId, ParamStore};
use crate::error::{Error, Result};
use crate::tensor::Tensor;

/// A differentiable operation: forward and its vector–Jacobian product.
pub trait Op {
    /// The op's name as listed in [`ops::OPS`].
    fn name(&self) -> &'static str;

    /// Computes the output. May save what backward needs (indices, statistics) in `self`.
    fn forward(&mut self, inputs: &[&Tensor]) -> Tensor;

    /// Adds `grad_out · ∂output/∂inputs[j]` into `grad_in[j]` for every `j` that is `Some`.
    /// Must accumulate (`+=`): the buffer may already hold other contributions.
    fn backward(
        &self,
        inputs: &[&Tensor],
        output: &Tensor,
        grad_out: &Tensor,
        grad_in: &mut [Option<&mut Tensor>],
    );

    /// Whether [`Op::backward`] reads the output's values (not only its shape). An op that says
    /// `false` lets [`Tape::release_unneeded`] free its output; the default is the safe `true`.
    fn backward_reads_output(&self) -> bool {
        true
    }

    /// Whether [`Op::backward`] reads the values of input `j` (not only its shape); as
    /// [`Op::backward_reads_output`].
    fn backward_reads_input(&self, _j: usize) -> bool {
        true
    }
}

struct Node {
    value: Tensor,
    op: Option<Box<dyn Op>>,
    inputs: Vec<usize>,
    requires_grad: bool,
    /// The value's data was freed ([`Tape::release_unneeded`]); only its shape is left.
    released: bool,
}

/// See [`Tape::set_input_hook`]: called with an op's name and its first input before the op runs.
pub type InputHook = Box<dyn FnMut(&str, &mut Tensor)>;

/// The tape: every value computed in one forward pass, in order.
pub struct Tape {
    nodes: RefCell<Vec<Node>>,
    params: RefCell<BTreeMap<usize, usize>>, // ParamId index → node id
    recording: bool,
    input_hook: RefCell<Option<InputHook>>,
}

impl Default for Tape {
    fn default() -> Self {
        Tape::new()
    }
}

/// A handle to a value on a [`Tape`].
#[derive(Clone, Copy)]
pub struct Var<'t> {
    tape: &'t Tape,
    id: usize,
}

impl std::fmt::Debug for Var<'_> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "Var#{} {:?}", self.id, self.shape())
    }
}

impl Tape {
    /// A recording tape.
    pub fn new() -> Self {
        Tape {
            nodes: RefCell::new(Vec::new()),
            params: RefCell::new(BTreeMap::new()),
            recording: true,
            input_hook: RefCell::new(None),
        }
    }

    /// A tape that runs ops without recording backward information (inference).
    pub fn no_grad() -> Self {
        Tape {
            recording: false,
            ..Tape::new()
        }
    }

    /// Installs `hook`, called before every later op with the op's name and its first input,
    /// which it may change in place (the stored value, seen by every consumer and by backward).
    ///
    /// For comparison harnesses only: parity with another implementation replays that
    /// implementation's branch decisions at kinks (a ReLU input or max-pool tie within rounding)
    /// by nudging those elements by a rounding-sized amount. Training never installs one.
    pub fn set_input_hook(&self, hook: InputHook) {
        *self.input_hook.borrow_mut() = Some(hook);
    }

    /// True for a recording tape.
    pub fn is_recording(&self) -> bool {
        self.recording
    }

    /// Number of nodes.
    pub fn len(&self) -> usize {
        self.nodes.borrow().len()
    }

    /// True if no value has been recorded.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    fn push(
        &self,
        value: Tensor,
        op: Option<Box<dyn Op>>,
        inputs: Vec<usize>,
        requires_grad: bool,
    ) -> Var<'_> {
        let mut nodes = self.nodes.borrow_mut();
        nodes.push(Node {
            value,
            op,
            inputs,
            requires_grad,
            released: false,
        });
        Var {
            tape: self,
            id: nodes.len() - 1,
        }
    }

    /// A leaf that gradients flow to (an input of a gradient check, say).
    pub fn leaf(&self, value: Tensor) -> Var<'_> {
        let rg = self.recording;
        self.push(value, None, vec![], rg)
    }

    /// A constant: no gradient flows to it.
    pub fn constant(&self, value: Tensor) -> Var<'_> {
        self.push(value, None, vec![], false)
    }

    /// The parameter `id` of `store` as a leaf (requires a gradient when trainable). Repeated calls
    /// return the same leaf, so a shared parameter accumulates one gradient.
    pub fn param(&self, store: &ParamStore, id: ParamId) -> Var<'_> {
        if let Some(&node) = self.params.borrow().get(&id.index()) {
            return Var {
                tape: self,
                id: node,
            };
        }
        let rg = self.recording && store.is_trainable(id);
        let v = self.push(store.get(id).clone(), None, vec![], rg);
        self.params.borrow_mut().insert(id.index(), v.id);
        v
    }

    /// Records `op` applied to `inputs` and returns its output.
    ///
    /// # Panics
    /// If an input belongs to another tape, or if the op panics on its shapes.
    #[track_caller]
    pub fn apply(&self, mut op: Box<dyn Op>, inputs: &[Var<'_>]) -> Var<'_> {
        for v in inputs {
            assert!(
                std::ptr::eq(v.tape, self),
                "{}: input Var#{} belongs to another tape",
                op.name(),
                v.id
            );
            assert!(
                !self.nodes.borrow()[v.id].released,
                "{}: input Var#{} {:?} was released by Tape::release_unneeded (keep it to use it later)",
                op.name(),
                v.id,
                self.nodes.borrow()[v.id].value.shape()
            );
        }
        if let Some(first) = inputs.first()
            && let Some(hook) = self.input_hook.borrow_mut().as_mut()
        {
            hook(op.name(), &mut self.nodes.borrow_mut()[first.id].value);
        }
        let (value, rg) = {
            let nodes = self.nodes.borrow();
            let ins: Vec<&Tensor> = inputs.iter().map(|v| &nodes[v.id].value).collect();
            let timer = profile::start();
            let value = op.forward(&ins);
            timer.finish(op.name(), profile::Pass::Forward, &ins);
            let rg = self.recording && inputs.iter().any(|v| nodes[v.id].requires_grad);
            (value, rg)
        };
        if rg {
            self.push(value, Some(op), inputs.iter().map(|v| v.id).collect(), true)
        } else {
            self.push(value, None, vec![], false)
        }
    }

    /// Gradients of the scalar `loss` with respect to every leaf and parameter.
    ///
    /// # Panics
    /// If `loss` is not a one-element tensor on this tape.
    #[track_caller]
    pub fn backward(&self, loss: Var<'_>) -> Grads {
        self.backward_with(loss, scalar_seed(loss))
    }

    /// Gradients of `<output, seed>` (a vector–Jacobian product with cotangent `seed`).
    ///
    /// # Panics
    /// If `seed`'s shape differs from `output`'s or `output` is on another tape.
    #[track_caller]
    pub fn backward_with(&self, output: Var<'_>, seed: Tensor) -> Grads {
        self.backward_observed(output, seed, &mut |_, _| {}, false)
    }

    /// [`Tape::backward`] that calls `ready(id, gradient)` for each parameter as soon as its
    /// gradient is final, while the rest of the backward pass still runs: a parameter's leaf
    /// precedes every node that reads it, so when the reverse loop reaches the leaf nothing can
    /// add to it any more. Parameters come in reverse order of their first use (the same order
    /// on every run of the same graph). Data-parallel training starts the all-reduce of the
    /// finished gradients here (DDP's bucket hooks).
    ///
    /// # Panics
    /// As [`Tape::backward`].
    #[track_caller]
    pub fn backward_hooked(&self, loss: Var<'_>, ready: &mut dyn FnMut(ParamId, &Tensor)) -> Grads {
        self.backward_observed(loss, scalar_seed(loss), ready, false)
    }

    /// [`Tape::backward_hooked`] as the tape's last use: each value (and each op's saved state)
    /// is freed as soon as the reverse loop has passed its node, when nothing can read it any
    /// more, so the gradients being built replace the forward values instead of adding to them.
    /// The gradients are the same bytes; afterwards every value on the tape is released (see
    /// [`Tape::release_unneeded`]).
    ///
    /// # Panics
    /// As [`Tape::backward`].
    #[track_caller]
    pub fn backward_releasing(
        &self,
        loss: Var<'_>,
        ready: &mut dyn FnMut(ParamId, &Tensor),
    ) -> Grads {
        self.backward_observed(loss, scalar_seed(loss), ready, true)
    }

    /// Frees the data of every value recorded so far that neither backward nor the caller will
    /// read, and returns how many bytes that was.
    ///
    /// A value is kept when it is in `keep`, is a leaf that receives a gradient, or is read by
    /// the backward of the op that made it or of an op recorded so far that consumes it
    /// ([`Op::backward_reads_output`], [`Op::backward_reads_input`]). By calling this the caller
    /// promises that of the values recorded so far it uses only those in `keep` again: a
    /// released value keeps its shape ([`Var::shape`]), but reading it ([`Var::value`]) or
    /// passing it to an op panics. A released non-trainable parameter leaf is forgotten, so a
    /// later [`Tape::param`] records it afresh. Gradients are unchanged: what backward reads
    /// stays. The point is the peak memory of a training step: a model's forward keeps about a
    /// third of its intermediate values alive only as inputs of ops whose backward needs just
    /// their shapes (BENCHMARKS.md, "Memory").
    ///
    /// # Panics
    /// If a `keep` value belongs to another tape.
    #[track_caller]
    pub fn release_unneeded(&self, keep: &[Var<'_>]) -> usize {
        self.release_unneeded_since(0, keep)
    }

    /// [`Tape::release_unneeded`] for the values recorded from node `first` on (`first` =
    /// [`Tape::len`] at the start of a module's forward): a module frees its own intermediate
    /// values, `keep` being what it returns, without touching its caller's.
    ///
    /// # Panics
    /// As [`Tape::release_unneeded`].
    #[track_caller]
    pub fn release_unneeded_since(&self, first: usize, keep: &[Var<'_>]) -> usize {
        let mut nodes = self.nodes.borrow_mut();
        let mut need = vec![false; nodes.len()];
        for v in keep {
            assert!(
                std::ptr::eq(v.tape, self),
                "release_unneeded: kept Var#{} belongs to another tape",
                v.id
            );
            need[v.id] = true;
        }
        for (i, node) in nodes.iter().enumerate() {
            match &node.op {
                None => need[i] |= node.requires_grad,
                Some(op) => {
                    need[i] |= op.backward_reads_output();
                    for (j, &k) in node.inputs.iter().enumerate() {
                        need[k] |= op.backward_reads_input(j);
                    }
                }
            }
        }
        let mut freed = 0usize;
        let from = first.min(nodes.len());
        for (node, _) in nodes[from..]
            .iter_mut()
            .zip(&need[from..])
            .filter(|(_, n)| !**n)
        {
            if !node.released {
                freed = freed.saturating_add(node.value.numel() * std::mem::size_of::<f32>());
                node.value = Tensor::hollow(node.value.shape());
                node.released = true;
            }
        }
        self.params.borrow_mut().retain(|_, n| !nodes[*n].released);
        freed
    }

    #[track_caller]
    fn backward_observed(
        &self,
        output: Var<'_>,
        seed: Tensor,
        ready: &mut dyn FnMut(ParamId, &Tensor),
        release: bool,
    ) -> Grads {
        let param_of: BTreeMap<usize, usize> =
            self.params.borrow().iter().map(|(&p, &n)| (n, p)).collect();
        assert!(
            std::ptr::eq(output.tape, self),
            "backward: output belongs to another tape"
        );
        let mut nodes = self.nodes.borrow_mut();
        let has_op: Vec<bool> = nodes.iter().map(|n| n.op.is_some()).collect();
        assert_eq!(
            nodes[output.id].value.shape(),
            seed.shape(),
            "backward: seed shape {:?} differs from output shape {:?}",
            seed.shape(),
            nodes[output.id].value.shape()
        );
        let mut grads: Vec<Option<Tensor>> = (0..=output.id).map(|_| None).collect();
        if nodes[output.id].requires_grad {
            grads[output.id] = Some(seed);
        }
        for i in (0..=output.id).rev() {
            'node: {
                let node = &nodes[i];
                let Some(op) = node.op.as_ref() else {
                    if let (Some(&p), Some(g)) = (param_of.get(&i), grads[i].as_ref()) {
                        ready(ParamId::from_index(p), g);
                    }
                    break 'node;
                };
                let Some(g) = grads[i].take() else {
                    break 'node;
                };
                // One engine-owned buffer per input slot: the first slot of an input takes that input's
                // running gradient; a repeated input (x·x) gets a fresh zero buffer added afterwards.
                let mut bufs: Vec<Option<Tensor>> = Vec::with_capacity(node.inputs.len());
                let mut first = vec![false; node.inputs.len()];
                for (j, &k) in node.inputs.iter().enumerate() {
                    if !nodes[k].requires_grad {
                        bufs.push(None);
                    } else if node.inputs[..j].contains(&k) {
                        bufs.push(Some(Tensor::zeros(nodes[k].value.shape())));
                    } else {
                        first[j] = true;
                        bufs.push(Some(
                            grads[k]
                                .take()
                                .unwrap_or_else(|| Tensor::zeros(nodes[k].value.shape())),
                        ));
                    }
                }
                {
                    let ins: Vec<&Tensor> = node.inputs.iter().map(|&k| &nodes[k].value).collect();
                    let mut slots: Vec<Option<&mut Tensor>> =
                        bufs.iter_mut().map(|b| b.as_mut()).collect();
                    let timer = profile::start();
                    op.backward(&ins, &node.value, &g, &mut slots);
                    timer.finish(op.name(), profile::Pass::Backward, &ins);
                }
                for (j, b) in bufs.into_iter().enumerate() {
                    let Some(b) = b else { continue };
                    let k = node.inputs[j];
                    if first[j] {
                        grads[k] = Some(b);
                    } else {
                        grads[k].as_mut().expect("first slot filled").add_assign(&b);
                    }
                }
            }
            if release {
                // Nodes before `i` never read node `i`, and its own backward has run.
                let n = &mut nodes[i];
                n.value = Tensor::hollow(n.value.shape());
                n.released = true;
                n.op = None;
            }
        }
        // Keep only leaf gradients (intermediate ones were consumed above).
        for (i, g) in grads.iter_mut().enumerate() {
            if has_op[i] {
                *g = None;
            }
        }
        Grads {
            grads,
            params: self.params.borrow().clone(),
        }
    }

    /// Names of the ops recorded on this tape, in order (for coverage checks).
    pub fn op_names(&self) -> Vec<&'static str> {
        self.nodes
            .borrow()
            .iter()
            .filter_map(|n| n.op.as_ref().map(|o| o.name()))
            .collect()
    }
}

/// The seed 1 of a scalar loss's backward.
///
/// # Panics
/// If `loss` has more than one element.
#[track_caller]
fn scalar_seed(loss: Var<'_>) -> Tensor {
    let shape = loss.shape();
    assert_eq!(
        shape.iter().product::<usize>(),
        1,
        "backward: loss has shape {shape:?}, expected a scalar"
    );
    Tensor::ones(&shape)
}

impl<'t> Var<'t> {
    /// The tape this value lives on.
    pub fn tape(&self) -> &'t Tape {
        self.tape
    }

    /// The node id.
    pub fn id(&self) -> usize {
        self.id
    }

    /// Borrows the value. Drop the borrow before recording another op on this tape.
    ///
    /// # Panics
    /// If the value was released ([`Tape::release_unneeded`], [`Tape::backward_releasing`]).
    #[track_caller]
    pub fn value(&self) -> Ref<'t, Tensor> {
        let nodes = self.tape.nodes.borrow();
        let n = &nodes[self.id];
        assert!(
            !n.released,
            "Var#{} {:?}: the value was released by Tape::release_unneeded or \
             Tape::backward_releasing (keep it to read it later)",
            self.id,
            n.value.shape()
        );
        Ref::map(nodes, |n| &n[self.id].value)
    }

    /// A copy of the value.
    pub fn to_tensor(&self) -> Tensor {
        self.value().clone()
    }

    /// The shape.
    pub fn shape(&self) -> Vec<usize> {
        self.tape.nodes.borrow()[self.id].value.shape().to_vec()
    }

    /// The single value of a one-element tensor.
    ///
    /// # Panics
    /// If the value has more than one element.
    pub fn item(&self) -> f32 {
        self.value().item()
    }

    /// True if gradients flow through this value.
    pub fn requires_grad(&self) -> bool {
        self.tape.nodes.borrow()[self.id].requires_grad
    }

    /// The same value cut off from the graph (`tensor.detach()`): a constant on the same tape.
    pub fn detach(&self) -> Var<'t> {
        let v = self.to_tensor();
        self.tape.constant(v)
    }

    /// Records `op` with `self` as its first input followed by `others`.
    #[track_caller]
    pub fn apply(&self, op: Box<dyn Op>, others: &[Var<'t>]) -> Var<'t> {
        let mut ins = Vec::with_capacity(1 + others.len());
        ins.push(*self);
        ins.extend_from_slice(others);
        self.tape.apply(op, &ins)
    }
}

/// Gradients from one backward pass.
pub struct Grads {
    grads: Vec<Option<Tensor>>,
    params: BTreeMap<usize, usize>,
}

impl Grads {
    /// The gradient of a leaf (`None` if no gradient reached it).
    pub fn get(&self, v: Var<'_>) -> Option<&Tensor> {
        self.grads.get(v.id).and_then(|g| g.as_ref())
    }

    /// The gradient of parameter `id` (`None` if it was not used or got no gradient).
    pub fn param(&self, id: ParamId) -> Option<&Tensor> {
        self.params
            .get(&id.index())
            .and_then(|&n| self.grads.get(n))
            .and_then(|g| g.as_ref())
    }

    /// The gradient of parameter `id`, to overwrite (e.g. with the average over data-parallel
    /// ranks); `None` as [`Grads::param`].
    pub fn param_mut(&mut self, id: ParamId) -> Option<&mut Tensor> {
        self.params
            .get(&id.index())
            .and_then(|&n| self.grads.get_mut(n))
            .and_then(|g| g.as_mut())
    }

    /// The gradient of every trainable parameter of `store`, in the store's order.
    ///
    /// # Errors
    /// [`Error::MissingGradient`] naming the first trainable parameter that received no gradient.
    pub fn for_params(&self, store: &ParamStore) -> Result<Vec<(ParamId, &Tensor)>> {
        let mut out = Vec::new();
        for id in store.ids() {
            if !store.is_trainable(id) {
                continue;
            }
            match self.param(id) {
                Some(g) => out.push((id, g)),
                None => return Err(Error::MissingGradient(store.name(id).to_string())),
            }
        }
        Ok(out)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn shared_parameter_accumulates_and_missing_gradient_is_reported() {
        let mut store = ParamStore::new();
        let w = store.add("w", Tensor::from_vec(&[2], vec![1.0, 2.0]), true);
        let unused = store.add("unused", Tensor::zeros(&[1]), true);
        let tape = Tape::new();
        let a = tape.param(&store, w);
        let b = tape.param(&store, w);
        assert_eq!(a.id(), b.id());
        let y = (a * b).sum();
        let g = tape.backward(y);
        assert_eq!(g.param(w).unwrap().data(), &[2.0, 4.0]);
        let e = g.for_params(&store).unwrap_err().to_string();
        assert!(e.contains("unused"), "{e}");
        store.set_trainable(unused, false);
        assert_eq!(g.for_params(&store).unwrap().len(), 1);
    }

    #[test]
    fn hook_sees_each_final_parameter_gradient_once_in_reverse_first_use_order() {
        let mut store = ParamStore::new();
        let a = store.add("a", Tensor::from_vec(&[2], vec![1.0, 2.0]), true);
        let b = store.add("b", Tensor::from_vec(&[2], vec![3.0, -1.0]), true);
        let tape = Tape::new();
        let (va, vb) = (tape.param(&store, a), tape.param(&store, b));
        // `a` is read again after `b`'s first use: its gradient is complete only at its leaf.
        let y = ((va * vb).sum() + (va * va).sum()).exp().scale(1e-2);
        let mut seen = Vec::new();
        let g = tape.backward_hooked(y, &mut |id, t| seen.push((id.index(), t.clone())));
        let plain = tape.backward(y);
        assert_eq!(
            seen.iter().map(|s| s.0).collect::<Vec<_>>(),
            [b.index(), a.index()]
        );
        assert_eq!(&seen[0].1, plain.param(b).unwrap());
        assert_eq!(&seen[1].1, plain.param(a).unwrap());
        assert_eq!(g.param(a), plain.param(a));
    }

    /// conv → batch norm → ReLU → reshape → concat → pad → add, the kinds of op whose values a
    /// network's forward releases.
    fn small_net<'t>(tape: &'t Tape, store: &ParamStore, ids: [ParamId; 3], x: &Tensor) -> Var<'t> {
        let x = tape.constant(x.clone());
        let (w, g, b) = (
            tape.param(store, ids[0]),
            tape.param(store, ids[1]),
            tape.param(store, ids[2]),
        );
        let y = x.conv2d(
            w,
            None,
            crate::autograd::ops::conv::Conv2dParams::new(1, 1, 1),
        );
        let (y, _) = y.batch_norm_synced(
            g,
            b,
            &Tensor::zeros(&[4]),
            &Tensor::ones(&[4]),
            ops::norm::BnMode::Train,
            1e-5,
            None,
        );
        let r = y.relu();
        let t = r.reshape(&[1, 4, 6, 5]);
        let c = Var::concat(&[t, t.affine(2.0, 1.0)], 1).reflection_pad2d(1);
        (c.slice(1, 0, 4) + c.slice(1, 4, 8)).sigmoid().sum()
    }

    #[test]
    fn released_values_leave_the_gradients_unchanged_and_cannot_be_read() {
        let mut store = ParamStore::new();
        let ids = [
            store.add("w", Tensor::rand_uniform(&[4, 2, 3, 3], -0.5, 0.5, 1), true),
            store.add("g", Tensor::rand_uniform(&[4], 0.5, 1.5, 2), true),
            store.add("b", Tensor::rand_uniform(&[4], -0.5, 0.5, 3), true),
        ];
        let x = Tensor::rand_uniform(&[1, 2, 5, 6], -1.0, 1.0, 4);
        let plain = Tape::new();
        let loss = small_net(&plain, &store, ids, &x);
        let want = plain.backward(loss);

        let tape = Tape::new();
        let before = tape.constant(Tensor::ones(&[3]));
        let first = tape.len();
        let loss = small_net(&tape, &store, ids, &x);
        let freed = tape.release_unneeded_since(first, &[loss]);
        // The batch norm output (ReLU reads its output), the reshape, the concat's second input
        // and the concat, the add and the pad are read by no backward.
        assert!(freed > 0, "nothing released");
        assert_eq!(
            before.value().data(),
            &[1.0; 3],
            "a value before `first` was released"
        );
        let mut seen = 0;
        let got = tape.backward_releasing(loss, &mut |_, _| seen += 1);
        assert_eq!(seen, 3);
        for id in ids {
            assert_eq!(
                got.param(id).unwrap(),
                want.param(id).unwrap(),
                "{}",
                store.name(id)
            );
        }
        let read = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| loss.item()));
        let msg = read.unwrap_err();
        let msg = msg.downcast_ref::<String>().unwrap();
        assert!(msg.contains("released"), "{msg}");
        assert_eq!(loss.shape(), Vec::<usize>::new());
    }

    #[test]
    fn releasing_keeps_what_is_kept_and_a_released_input_cannot_be_used() {
        let tape = Tape::new();
        let a = tape.constant(Tensor::from_vec(&[2], vec![1.0, 2.0]));
        let b = a.reshape(&[2, 1]);
        let c = b.reshape(&[1, 2]);
        assert_eq!(tape.release_unneeded(&[c]), 16);
        assert_eq!(c.value().data(), &[1.0, 2.0]);
        let r = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| b.exp()));
        let msg = r.unwrap_err();
        let msg = msg.downcast_ref::<String>().unwrap();
        assert!(msg.contains("released") && msg.contains("exp"), "{msg}");
    }

    #[test]
    fn no_grad_gives_identical_values() {
        let x = Tensor::rand_uniform(&[3, 5], -1.0, 1.0, 3);
        let f = |t: &Tape| {
            let v = t.leaf(x.clone());
            (v.exp() * v.sigmoid() - v.elu()).softmax(1).to_tensor()
        };
        let rec = f(&Tape::new());
        let ng = f(&Tape::no_grad());
        assert_eq!(rec, ng);
    }
}
