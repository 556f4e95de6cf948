//! The tape: reverse-mode automatic differentiation as a plain, ordered record.
//!
//! Every value a computation makes gets a slot and a [`Var`] (its index). Leaves are
//! inputs and parameters; every op appends one [`Node`] naming its inputs, its outputs
//! and what it saved for backward (its [`Op`]). `backward` walks the nodes in reverse
//! and hands each its outputs' gradients; the op's backward, written next to its forward
//! in `src/ops/`, calls its kernel, which accumulates into its inputs' gradients (or,
//! for the first gradient an input receives, may write it: `input_grads_stored`).
//! At the end the gradients of parameter leaves are added into the [`ParamStore`].
//! Buffers the tape is done with go to its [`BufferPool`] (src/pool.rs), which ops
//! whose kernels write every element take their outputs from (`output_buffer`).
//!
//! In inference mode nothing is recorded and no op saves anything; a model may also
//! `release` a value it has finished with, so activations do not pile up.
//!
//! This file holds the values, the record and the seam dist implements
//! (`SharedBatchNorm`, whose buffers are in seam.rs); the reverse walk is backward.rs,
//! the op contract and `Var` op.rs, the modes and the fusion table mode.rs, the
//! instrumentation recorder.rs, a frozen forward's decisions branches.rs, and the
//! printed tape (one line per leaf and per op, every shape) display.rs.

mod backward;
pub mod branches;
mod display;
mod mode;
mod op;
mod recorder;
pub mod seam;

pub use mode::{Fused, Mode};
pub use op::{split_store, BackwardCtx, Node, Op, Reads, Var};
use recorder::Recorder;

use crate::params::{ParamId, ParamStore};
use crate::pool::BufferPool;
use crate::tensor::{Shape, Tensor};
use ria_kernels::{Float, Par};
use seam::BatchNormState;
use std::collections::HashMap;
use std::sync::Arc;

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Origin {
    Input,
    Param(ParamId),
    /// Output of the node with this index.
    Op(usize),
    /// Output of an op on an inference tape (no node).
    Computed,
}

/// What the tape knows of one value.
struct Value<T> {
    slot: Slot<T>,
    shape: Shape,
    requires_grad: bool,
    origin: Origin,
    /// Whether some recorded op's backward reads it (see `Op::reads`).
    read_by_backward: bool,
}

enum Slot<T> {
    Owned(Tensor<T>),
    /// A parameter leaf: the value is read from the store, never copied.
    Param(ParamId),
    /// Freed by `release` in inference mode.
    Released,
}

/// A computation recorded for reverse-mode differentiation, or run for inference.
///
/// ```
/// use ria::params::ParamStore;
/// use ria::tape::Tape;
/// use ria::tensor::Tensor;
///
/// let mut store = ParamStore::<f64>::new();
/// let mut tape = Tape::new(&mut store);
/// let x = tape.input_with_grad(Tensor::from_vec([3], vec![1.0, -2.0, 3.0]));
/// let squares = tape.mul(x, x);
/// let loss = tape.mean(squares, 0); // L = (x₀² + x₁² + x₂²) / 3
/// println!("{tape}"); // every leaf and op, with its shapes
/// let grads = tape.backward(loss);
/// let dx = &grads.get(x).expect("x asked for a gradient").data;
/// for (g, want) in dx.iter().zip([2.0 / 3.0, -4.0 / 3.0, 2.0]) {
///     assert!((g - want).abs() < 1e-15, "∂L/∂x = 2x/3: {g} against {want}");
/// }
/// ```
pub struct Tape<'s, T: Float> {
    store: &'s mut ParamStore<T>,
    recording: bool,
    par: Par,
    values: Vec<Value<T>>,
    nodes: Vec<Node<T>>,
    param_vars: HashMap<ParamId, Var>,
    /// What is kept for those who look inside (traces, tags, op counts).
    recorder: Recorder<T>,
    /// With data-parallel training and `--sync-batchnorm`: the batch norm that takes its
    /// statistics over every rank's batch (ops/batchnorm.rs defines it, dist implements it).
    shared_batchnorm: Option<Arc<dyn SharedBatchNorm<T>>>,
    /// Buffers the tape is done with, for outputs that are written in full (src/pool.rs).
    pool: BufferPool<T>,
    /// The kinks' decisions, recorded or replayed (`Mode::Frozen`).
    pub(crate) branches: Option<branches::Branches>,
}

/// The gradient of the backward's output with respect to every leaf of the tape, inputs
/// and parameters (None where it does not depend on that leaf, or the leaf needs no
/// gradient). Computed values' gradients are dropped as soon as backward has used them.
pub struct Gradients<T> {
    grads: Vec<Option<Tensor<T>>>,
}

impl<T: Float> Gradients<T> {
    pub fn get(&self, v: Var) -> Option<&Tensor<T>> {
        self.grads.get(v.0).and_then(|g| g.as_ref())
    }
}

impl<'s, T: Float> Tape<'s, T> {
    /// A tape that records ops for a backward pass.
    pub fn new(store: &'s mut ParamStore<T>) -> Self {
        Self::with_mode(store, true)
    }

    /// A tape that records nothing and saves no activations: for evaluation.
    pub fn inference(store: &'s mut ParamStore<T>) -> Self {
        Self::with_mode(store, false)
    }

    /// An inference tape whose kinks record their decisions into `branches`, or, given
    /// `Branches::replay`, take the recorded ones (`Mode::Frozen`); `into_branches`
    /// gives them back.
    pub fn frozen(store: &'s mut ParamStore<T>, branches: branches::Branches) -> Self {
        let mut tape = Self::with_mode(store, false);
        tape.branches = Some(branches);
        tape
    }
    /// The decisions a frozen tape recorded (empty on any other tape).
    pub fn into_branches(mut self) -> branches::Branches {
        self.branches.take().unwrap_or_default()
    }

    fn with_mode(store: &'s mut ParamStore<T>, recording: bool) -> Self {
        Tape {
            store,
            recording,
            par: Par::rayon(0),
            values: Vec::new(),
            nodes: Vec::new(),
            param_vars: HashMap::new(),
            recorder: Recorder::default(),
            shared_batchnorm: None,
            branches: None,
            pool: if recording { BufferPool::new() } else { BufferPool::for_inference() },
        }
    }

    /// Takes its buffers from `pool` (a training loop's, kept from the last step, or an
    /// inference loop's, `BufferPool::for_inference`, kept from the last forward).
    pub fn set_pool(&mut self, pool: BufferPool<T>) {
        assert_eq!(
            pool.is_inference(),
            !self.recording,
            "set_pool: a training pool on an inference tape, or the reverse"
        );
        self.pool = pool;
    }

    /// Ends the tape, giving every value it holds to its pool, and returns the pool
    /// with its round ended (BufferPool::end_backward, end_round).
    pub fn into_pool(mut self) -> BufferPool<T> {
        self.pool.end_backward();
        for value in std::mem::take(&mut self.values) {
            if let Slot::Owned(t) = value.slot {
                self.pool.give(t.data);
            }
        }
        let mut pool = std::mem::take(&mut self.pool);
        pool.end_round();
        pool
    }

    /// A tensor of `shape` whose values are unspecified (a pooled buffer, left over
    /// from an earlier value): for an op's output that its kernel writes in full.
    pub fn output_buffer(&mut self, shape: impl Into<Shape>) -> Tensor<T> {
        let shape = shape.into();
        let data = self.pool.take(shape.numel());
        Tensor { shape, data }
    }

    /// A buffer of `len` values for a kernel's scratch, from the pool: its values are
    /// whatever an earlier use left (NaN with a poisoned pool), so only for kernels that
    /// read nothing of it they have not written. Give it back with `give_scratch`.
    pub fn scratch(&mut self, len: usize) -> Vec<T> {
        self.pool.take(len)
    }
    pub fn give_scratch(&mut self, buf: Vec<T>) {
        self.pool.give(buf);
    }

    /// Training-mode batch norm on this tape takes its statistics from `shared` (over
    /// every rank's batch: dist's `SyncBatchNorm`); over one replica it is the tape's own.
    pub fn sync_batchnorm(&mut self, shared: Arc<dyn SharedBatchNorm<T>>) {
        assert!(self.recording, "sync_batchnorm: synchronized batch norm is for training tapes");
        self.shared_batchnorm = (shared.replicas() > 1).then_some(shared);
    }
    pub fn shared_batchnorm(&self) -> Option<Arc<dyn SharedBatchNorm<T>>> {
        self.shared_batchnorm.clone()
    }

    pub fn is_recording(&self) -> bool {
        self.recording
    }
    /// The parallelism handed to faer's matrix products outside our own parallel loops.
    pub fn par(&self) -> Par {
        self.par
    }
    pub fn store(&self) -> &ParamStore<T> {
        self.store
    }
    /// The store, for ops that update buffers (batchnorm's running statistics).
    pub fn store_mut(&mut self) -> &mut ParamStore<T> {
        self.store
    }
    pub fn nodes(&self) -> &[Node<T>] {
        &self.nodes
    }
    pub fn len(&self) -> usize {
        self.values.len()
    }
    pub fn is_empty(&self) -> bool {
        self.values.is_empty()
    }

    /// A data leaf that needs no gradient (an image batch, a target).
    pub fn input(&mut self, value: Tensor<T>) -> Var {
        self.push_leaf(value, false)
    }

    /// A data leaf whose gradient backward should compute (gradient checks use this).
    pub fn input_with_grad(&mut self, value: Tensor<T>) -> Var {
        let rg = self.recording;
        self.push_leaf(value, rg)
    }

    /// The one place a value joins the tape.
    fn push_value(&mut self, slot: Slot<T>, requires_grad: bool, origin: Origin) -> Var {
        let shape = match &slot {
            Slot::Owned(t) => t.shape.clone(),
            Slot::Param(id) => self.store.shape(*id).clone(),
            Slot::Released => unreachable!("a value joins the tape held"),
        };
        self.values.push(Value { slot, shape, requires_grad, origin, read_by_backward: false });
        Var(self.values.len() - 1)
    }

    fn push_leaf(&mut self, value: Tensor<T>, requires_grad: bool) -> Var {
        self.push_value(Slot::Owned(value), requires_grad, Origin::Input)
    }

    /// A parameter or buffer leaf, read from the store without a copy. Asking twice
    /// for the same entry gives the same Var, so its gradient accumulates in one place.
    pub fn param(&mut self, id: ParamId) -> Var {
        if let Some(&v) = self.param_vars.get(&id) {
            return v;
        }
        let entry = self.store.entry(id);
        let requires_grad = self.recording && entry.requires_grad && entry.grad.is_some();
        let v = self.push_value(Slot::Param(id), requires_grad, Origin::Param(id));
        self.param_vars.insert(id, v);
        v
    }

    /// A parameter by name; panics if the model never registered it (a construction bug).
    pub fn param_named(&mut self, name: &str) -> Var {
        let id = self.store.id(name).unwrap_or_else(|| panic!("no parameter named {name}"));
        self.param(id)
    }

    pub fn value(&self, v: Var) -> &Tensor<T> {
        match &self.values[v.0].slot {
            Slot::Owned(t) => t,
            Slot::Param(id) => self.store.value(*id),
            Slot::Released => panic!("{v} was released and read again"),
        }
    }
    pub fn data(&self, v: Var) -> &[T] {
        &self.value(v).data
    }
    /// The parameter v reads, if it is one (not a computed value).
    pub fn param_id(&self, v: Var) -> Option<ParamId> {
        match self.values[v.0].slot {
            Slot::Param(id) => Some(id),
            _ => None,
        }
    }
    /// The values of v, or [] if it was released.
    fn data_if_held(&self, v: Var) -> &[T] {
        match &self.values[v.0].slot {
            Slot::Released => &[],
            _ => self.data(v),
        }
    }
    pub fn shape(&self, v: Var) -> &Shape {
        &self.values[v.0].shape
    }
    /// How many numbers the tape itself holds (inputs and computed values, not the
    /// parameters it reads from the store, not what ops saved for backward).
    pub fn held_values(&self) -> usize {
        self.values.iter().map(|v| if let Slot::Owned(t) = &v.slot { t.numel() } else { 0 }).sum()
    }
    pub fn requires_grad(&self, v: Var) -> bool {
        self.values[v.0].requires_grad
    }

    /// From now on, `tag` keeps a copy of every value it names (`ria trace`).
    pub fn start_trace(&mut self) {
        self.recorder.start_trace();
    }
    /// From now on, `tag` records every module path with the value it output (`ria summary`).
    pub fn start_tagging(&mut self) {
        self.recorder.start_tagging();
    }
    /// Counts from now on how often each op runs (recorded or not: an inference tape's
    /// ops too, the in-place ones included), for `ops_run`.
    pub fn count_ops(&mut self) {
        self.recorder.count_ops();
    }

    /// Names a value as a module path (`encoder.layer1.0`, `decoder.step3.alpha`). When
    /// tracing, a copy is kept under that name; otherwise this costs nothing. A module that
    /// runs several times (the decoder's layers, once per word) is named `path`, `path#1`,
    /// `path#2`, … in the order of its runs.
    pub fn tag(&mut self, v: Var, name: impl FnOnce() -> String) {
        if !self.recorder.names_values() {
            return;
        }
        let copy = self.recorder.traces().then(|| self.value(v).clone());
        self.recorder.keep(name(), v, copy);
    }
    /// The module paths tagged since `start_tagging`, in order.
    pub fn tags(&self) -> &[(String, Var)] {
        self.recorder.tags()
    }
    /// The named values kept since `start_trace`, in the order they were made.
    pub fn take_trace(&mut self) -> Vec<(String, Tensor<T>)> {
        self.recorder.take_trace()
    }
    /// Each op's name and how often it ran since `count_ops`.
    pub fn ops_run(&self) -> Vec<(&'static str, usize)> {
        self.recorder.ops_run()
    }

    /// The node that computed a value, if it was recorded.
    pub fn node_of(&self, v: Var) -> Option<&Node<T>> {
        match self.values[v.0].origin {
            Origin::Op(i) => Some(&self.nodes[i]),
            _ => None,
        }
    }

    /// The tape's mode: recording or not, names kept or not, batch norm synchronized.
    pub fn mode(&self) -> Mode {
        if self.branches.is_some() {
            return Mode::Frozen;
        }
        match (self.recording, self.names_values(), self.shared_batchnorm.is_some()) {
            (true, true, _) => Mode::TrainTraced,
            (true, false, true) => Mode::TrainSynced,
            (true, false, false) => Mode::Train,
            (false, true, _) => Mode::Traced,
            (false, false, _) => Mode::Inference,
        }
    }

    /// Whether `op` runs in this tape's mode.
    pub fn fuses(&self, op: Fused) -> bool {
        op.modes().contains(&self.mode())
    }

    /// Whether the tape keeps named intermediate values (a trace or tags: `ria trace`,
    /// `ria summary`), so layers record their ops one by one, each output there to name.
    pub fn names_values(&self) -> bool {
        self.recorder.names_values()
    }

    /// A value a fused inference op computed (`Fused::ConvBatchNormEval`), as a new
    /// value; `name` is the op's (`ops_run`). No backward can see it: panics on a
    /// recording tape (a caller bug).
    pub fn computed(&mut self, name: &'static str, t: Tensor<T>) -> Var {
        assert!(!self.recording, "{name}: a fused inference op on a recording tape");
        self.recorder.count(name);
        self.push_value(Slot::Owned(t), false, Origin::Computed)
    }

    /// Takes a computed value's buffer for an op that overwrites it (`activation_consuming`),
    /// when nothing can read the value again: no recorded backward reads it, and no trace
    /// or tags keep it. The value is released; None (and nothing changes) otherwise.
    pub fn take_for_overwrite(&mut self, v: Var) -> Option<Tensor<T>> {
        let computed = matches!(self.values[v.0].origin, Origin::Computed | Origin::Op(_));
        if !self.fuses(Fused::Overwrite) || !computed || self.values[v.0].read_by_backward {
            return None;
        }
        match std::mem::replace(&mut self.values[v.0].slot, Slot::Released) {
            Slot::Owned(t) => Some(t),
            other => {
                self.values[v.0].slot = other;
                None
            }
        }
    }

    /// Frees a value the caller has finished with: in inference mode any computed value;
    /// on a recording tape a computed value that no recorded op's backward reads (a
    /// batchnorm's output that only a ReLU consumes: the ReLU's backward reads its own
    /// output). Later ops may still record it as an input, as long as they do not read
    /// it either; reading it is a bug and panics.
    pub fn release(&mut self, v: Var) {
        let computed = match self.values[v.0].origin {
            Origin::Computed => true,
            Origin::Op(_) => !self.values[v.0].read_by_backward,
            _ => false,
        };
        if computed {
            if let Slot::Owned(t) = std::mem::replace(&mut self.values[v.0].slot, Slot::Released) {
                self.pool.give(t.data);
            }
        }
    }

    /// Appends the outputs of an op and, when recording, the node that can send
    /// gradients back through it (its outputs need a gradient when any input does).
    /// Ops in `src/ops/` call this.
    pub fn record(&mut self, op: impl Op<T> + 'static, inputs: &[Var], outputs: Vec<Tensor<T>>) -> Vec<Var> {
        self.recorder.count(op.name());
        let needs_grad = self.recording && inputs.iter().any(|&v| self.values[v.0].requires_grad);
        let recording = self.recording;
        let node_index = self.nodes.len();
        let vars: Vec<Var> = outputs
            .into_iter()
            .map(|t| {
                let origin = if recording { Origin::Op(node_index) } else { Origin::Computed };
                self.push_value(Slot::Owned(t), needs_grad, origin)
            })
            .collect();
        if recording {
            let reads = op.reads();
            for &v in inputs {
                self.values[v.0].read_by_backward |= reads.inputs;
            }
            for &v in &vars {
                self.values[v.0].read_by_backward |= reads.outputs;
            }
            self.nodes.push(Node { inputs: inputs.to_vec(), outputs: vars.clone(), op: Box::new(op) });
        }
        vars
    }

    /// `record` for an op with one output.
    pub fn record1(&mut self, op: impl Op<T> + 'static, inputs: &[Var], output: Tensor<T>) -> Var {
        self.record(op, inputs, vec![output])[0]
    }

    fn leaf_label(&self, v: Var) -> String {
        match self.values[v.0].origin {
            Origin::Param(id) => format!("param {}", self.store.name(id)),
            _ => {
                if self.values[v.0].requires_grad {
                    "input (grad)".to_string()
                } else {
                    "input".to_string()
                }
            }
        }
    }
}

/// A training batch norm whose statistics are not this batch's alone: data-parallel
/// training's synchronized batch norm, over all ranks' batches (src/dist/batchnorm.rs).
/// This layer defines the seam so that the engine knows nothing of ranks: a tape handed
/// one (`Tape::sync_batchnorm`) is in `Mode::TrainSynced` and calls it for every
/// training-mode batch norm, which then records its own op.
pub trait SharedBatchNorm<T: Float> {
    /// How many replicas' batches the statistics are over.
    fn replicas(&self) -> usize;
    /// y = bn(x) recorded on `tape`, the running statistics moved in its store.
    fn forward(&self, tape: &mut Tape<'_, T>, x: Var, gamma: Var, beta: Var, state: &BatchNormState) -> Var;
}
