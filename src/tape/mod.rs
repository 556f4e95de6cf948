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
//! `Display` prints one line per leaf and per op with every shape, so an auditor can
//! read exactly what ran.

pub mod branches;

use crate::ops::batchnorm::SharedBatchNorm;
use crate::params::{ParamId, ParamStore};
use crate::pool::BufferPool;
use crate::tensor::{Shape, Tensor};
use ria_kernels::{Float, GradStore, Par};
use std::collections::HashMap;
use std::fmt;
use std::sync::Arc;

/// A value on the tape: the index of its slot.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub struct Var(pub usize);

impl fmt::Display for Var {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "%{}", self.0)
    }
}

/// What a tape is for. The mode alone decides which fused ops run (`Fused::modes`).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Mode {
    /// Recording for backward; batch norm's statistics are this batch's.
    Train,
    /// Recording, batch norm's statistics every rank's (`Tape::sync_batchnorm`).
    TrainSynced,
    /// Recording, every layer's output kept under its name (`ria summary`'s tags).
    TrainTraced,
    /// Nothing recorded or kept: values may be overwritten once read.
    Inference,
    /// Nothing recorded, every named value kept (`ria trace`, the precision check).
    Traced,
    /// Nothing recorded; every ReLU, ReLU6 and max-pool takes the piece a recorded
    /// forward took (`Tape::frozen`, ops/frozen.rs): `ria gradcheck --weights`.
    Frozen,
}

impl Mode {
    pub const ALL: [Mode; 6] =
        [Mode::Train, Mode::TrainSynced, Mode::TrainTraced, Mode::Inference, Mode::Traced, Mode::Frozen];
}

/// The fused ops, each with the modes it serves: the one place that decides whether
/// a layer runs one fused op or the plain ops it stands for. Every fused op gives the
/// plain ops' bits (tests/it/models.rs), so the choice changes speed and memory only.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Fused {
    /// Inference batch norm and its ReLU/ReLU6 as one pass over the convolution's output,
    /// in place (`Tape::batchnorm2d_eval_act`): the value before it is never seen.
    BatchNormEvalAct,
    /// Training batch norm and its ReLU/ReLU6 as one op (`Tape::batchnorm2d_act`). Not
    /// synchronized (that op is dist's) and not traced (its output would not be named).
    BatchNormTrainAct,
    /// An op that writes over an input nothing reads again (`activation_consuming`,
    /// `add_relu_consuming`); `take_for_overwrite` also checks that no backward reads it.
    Overwrite,
    /// Winograd's filter transforms made once and kept in the store (`ops/conv.rs`):
    /// only where the weights cannot move.
    ReusedFilters,
    /// A residual sum and its ReLU as one op (`Tape::add_relu_consuming`).
    AddRelu,
}

impl Fused {
    pub const ALL: [Fused; 5] =
        [Fused::BatchNormEvalAct, Fused::BatchNormTrainAct, Fused::Overwrite, Fused::ReusedFilters, Fused::AddRelu];

    /// The modes this fused op serves.
    pub fn modes(self) -> &'static [Mode] {
        match self {
            Fused::BatchNormEvalAct => &[Mode::Inference],
            Fused::BatchNormTrainAct => &[Mode::Train, Mode::Inference],
            Fused::Overwrite => &[Mode::Train, Mode::TrainSynced, Mode::Inference],
            Fused::ReusedFilters => &[Mode::Inference, Mode::Traced, Mode::Frozen],
            Fused::AddRelu => &[Mode::Train, Mode::TrainSynced, Mode::TrainTraced, Mode::Inference, Mode::Traced],
        }
    }
}

/// What an op keeps for its backward pass, and that pass.
pub trait Op<T: Float> {
    /// The op's name as the tape prints it.
    fn name(&self) -> &'static str;
    /// Its settings as the tape prints them ("stride 2×2, pad 3×3"), if any.
    fn attributes(&self) -> String {
        String::new()
    }
    /// Multiply-adds of the forward (convolutions, products), for `ria summary`.
    fn macs(&self) -> u64 {
        0
    }
    /// Accumulates the inputs' gradients from the outputs' gradients.
    fn backward(&self, ctx: &mut BackwardCtx<'_, T>);
    /// Which values backward reads (all, by default). A value that no recorded op
    /// reads can be freed by `Tape::release` on a recording tape too.
    fn reads(&self) -> Reads {
        Reads::ALL
    }
}

/// What an op's backward reads: its inputs' values, its outputs' values, both or
/// neither (an op that reads a released value would see an empty slice).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Reads {
    pub inputs: bool,
    pub outputs: bool,
}

impl Reads {
    pub const ALL: Reads = Reads { inputs: true, outputs: true };
    pub const INPUTS: Reads = Reads { inputs: true, outputs: false };
    pub const OUTPUTS: Reads = Reads { inputs: false, outputs: true };
    /// Backward uses only the gradients and what the op saved itself.
    pub const NOTHING: Reads = Reads { inputs: false, outputs: false };
}

/// What an op's backward sees: its inputs' and outputs' values, its outputs'
/// gradients (None where nothing flowed back), and its inputs' gradient buffers
/// (None where an input needs no gradient).
pub struct BackwardCtx<'a, T> {
    inputs: Vec<&'a [T]>,
    outputs: Vec<&'a [T]>,
    output_grads: Vec<Option<&'a [T]>>,
    input_grads: &'a mut [Option<Tensor<T>>],
    /// Which input gradients have no buffer yet (no gradient has reached that input):
    /// made on first use, zeroed or (input_grads_stored) from the pool.
    fresh: &'a mut [bool],
    pool: &'a mut BufferPool<T>,
    par: Par,
}

impl<'a, T: Float> BackwardCtx<'a, T> {
    /// The parallelism for matrix products (as the forward had it).
    pub fn par(&self) -> Par {
        self.par
    }
    pub fn input(&self, k: usize) -> &'a [T] {
        self.inputs[k]
    }
    pub fn output(&self, k: usize) -> &'a [T] {
        self.outputs[k]
    }
    pub fn output_grad(&self, k: usize) -> Option<&'a [T]> {
        self.output_grads[k]
    }
    /// The gradient buffers of all inputs, in input order (disjoint borrows), to
    /// accumulate into.
    pub fn input_grads(&mut self) -> Vec<Option<&mut [T]>> {
        self.input_grads_stored(&[]).into_iter().map(|g| g.map(|(buf, _)| buf)).collect()
    }
    /// The gradient buffer of one input, to accumulate into.
    pub fn input_grad(&mut self, k: usize) -> Option<&mut [T]> {
        self.materialize(k, false);
        self.input_grads[k].as_mut().map(|t| t.data.as_mut_slice())
    }
    /// The gradient buffers of all inputs with how to store into each: `Write` (every
    /// element, over unspecified values) where input k is the first to receive a
    /// gradient and `write[k]` says the op's kernel can write it; `Add` otherwise.
    pub fn input_grads_stored(&mut self, write: &[bool]) -> Vec<Option<(&mut [T], GradStore)>> {
        let stores: Vec<GradStore> = (0..self.input_grads.len())
            .map(|k| {
                let w = self.fresh[k] && write.get(k).copied().unwrap_or(false);
                self.materialize(k, w);
                if w {
                    GradStore::Write
                } else {
                    GradStore::Add
                }
            })
            .collect();
        self.input_grads.iter_mut().zip(stores).map(|(g, s)| g.as_mut().map(|t| (t.data.as_mut_slice(), s))).collect()
    }
    /// Gives input k a buffer if it has none yet: from the pool when it is to be
    /// written, zeroed when it is to be added to.
    fn materialize(&mut self, k: usize, write: bool) {
        if !self.fresh[k] {
            return;
        }
        self.fresh[k] = false;
        if let Some(t) = self.input_grads[k].as_mut() {
            let n = t.shape.numel();
            t.data = if write { self.pool.take(n) } else { self.pool.take_zeroed(n) };
        }
    }
}

/// One op application.
pub struct Node<T: Float> {
    pub inputs: Vec<Var>,
    pub outputs: Vec<Var>,
    pub op: Box<dyn Op<T>>,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Origin {
    Input,
    Param(ParamId),
    /// Output of the node with this index.
    Op(usize),
    /// Output of an op on an inference tape (no node).
    Computed,
}

enum Slot<T> {
    Owned(Tensor<T>),
    /// A parameter leaf: the value is read from the store, never copied.
    Param(ParamId),
    /// Freed by `release` in inference mode.
    Released,
}

pub struct Tape<'s, T: Float> {
    store: &'s mut ParamStore<T>,
    recording: bool,
    par: Par,
    slots: Vec<Slot<T>>,
    shapes: Vec<Shape>,
    requires_grad: Vec<bool>,
    origins: Vec<Origin>,
    /// Whether some recorded op's backward reads each value (see `Op::reads`).
    read_by_backward: Vec<bool>,
    nodes: Vec<Node<T>>,
    param_vars: HashMap<ParamId, Var>,
    /// Named copies of intermediate values, kept when tracing is on (`ria trace`).
    trace: Option<Vec<(String, Tensor<T>)>>,
    /// Module paths and the values they output, kept when tagging is on (`ria summary`).
    tags: Option<Vec<(String, Var)>>,
    /// How often each name was tagged, so repeats get distinct names.
    tag_counts: HashMap<String, usize>,
    /// With data-parallel training and `--sync-batchnorm`: the batch norm that takes its
    /// statistics over every rank's batch (ops/batchnorm.rs defines it, dist implements it).
    shared_batchnorm: Option<Arc<dyn SharedBatchNorm<T>>>,
    /// Buffers the tape is done with, for outputs that are written in full (src/pool.rs).
    pool: BufferPool<T>,
    /// How often each op ran, recorded or not, when counting is on (`count_ops`).
    ops_run: Option<std::collections::BTreeMap<&'static str, usize>>,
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
            slots: Vec::new(),
            shapes: Vec::new(),
            requires_grad: Vec::new(),
            origins: Vec::new(),
            read_by_backward: Vec::new(),
            nodes: Vec::new(),
            param_vars: HashMap::new(),
            trace: None,
            tags: None,
            tag_counts: HashMap::new(),
            shared_batchnorm: None,
            ops_run: None,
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
        for slot in std::mem::take(&mut self.slots) {
            if let Slot::Owned(t) = slot {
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
        self.slots.len()
    }
    pub fn is_empty(&self) -> bool {
        self.slots.is_empty()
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

    fn push_leaf(&mut self, value: Tensor<T>, requires_grad: bool) -> Var {
        let v = Var(self.slots.len());
        self.shapes.push(value.shape.clone());
        self.slots.push(Slot::Owned(value));
        self.requires_grad.push(requires_grad);
        self.origins.push(Origin::Input);
        self.read_by_backward.push(false);
        v
    }

    /// A parameter or buffer leaf, read from the store without a copy. Asking twice
    /// for the same entry gives the same Var, so its gradient accumulates in one place.
    pub fn param(&mut self, id: ParamId) -> Var {
        if let Some(&v) = self.param_vars.get(&id) {
            return v;
        }
        let v = Var(self.slots.len());
        let entry = self.store.entry(id);
        self.shapes.push(entry.value.shape.clone());
        self.requires_grad.push(self.recording && entry.requires_grad && entry.grad.is_some());
        self.slots.push(Slot::Param(id));
        self.origins.push(Origin::Param(id));
        self.read_by_backward.push(false);
        self.param_vars.insert(id, v);
        v
    }

    /// A parameter by name; panics if the model never registered it (a construction bug).
    pub fn param_named(&mut self, name: &str) -> Var {
        let id = self.store.id(name).unwrap_or_else(|| panic!("no parameter named {name}"));
        self.param(id)
    }

    pub fn value(&self, v: Var) -> &Tensor<T> {
        match &self.slots[v.0] {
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
        match self.slots[v.0] {
            Slot::Param(id) => Some(id),
            _ => None,
        }
    }
    /// Winograd's transform of the weight parameter `id` for `tile`, kept by the store
    /// while its values do not change (`ParamStore::winograd_filters`).
    pub fn winograd_filters(
        &mut self,
        id: ParamId,
        tile: ria_kernels::conv::winograd::Tile,
    ) -> Arc<ria_kernels::conv::winograd::Filters<T>> {
        self.store.winograd_filters(id, tile)
    }
    /// The values of v, or [] if it was released.
    fn data_if_held(&self, v: Var) -> &[T] {
        match &self.slots[v.0] {
            Slot::Released => &[],
            _ => self.data(v),
        }
    }
    pub fn shape(&self, v: Var) -> &Shape {
        &self.shapes[v.0]
    }
    /// How many numbers the tape itself holds (inputs and computed values, not the
    /// parameters it reads from the store, not what ops saved for backward).
    pub fn held_values(&self) -> usize {
        self.slots.iter().map(|s| if let Slot::Owned(t) = s { t.numel() } else { 0 }).sum()
    }
    pub fn requires_grad(&self, v: Var) -> bool {
        self.requires_grad[v.0]
    }

    /// From now on, `tag` keeps a copy of every value it names.
    pub fn start_trace(&mut self) {
        self.trace.get_or_insert_with(Vec::new);
    }

    /// Names a value as a module path (`encoder.layer1.0`, `decoder.step3.alpha`). When
    /// tracing, a copy is kept under that name; otherwise this costs nothing. A module that
    /// runs several times (the decoder's layers, once per word) is named `path`, `path#1`,
    /// `path#2`, … in the order of its runs.
    pub fn tag(&mut self, v: Var, name: impl FnOnce() -> String) {
        if self.trace.is_none() && self.tags.is_none() {
            return;
        }
        let mut name = name();
        let count = self.tag_counts.entry(name.clone()).or_insert(0);
        if *count > 0 {
            name = format!("{name}#{count}");
        }
        *count += 1;
        if self.trace.is_some() {
            let copy = self.value(v).clone();
            if let Some(trace) = self.trace.as_mut() {
                trace.push((name.clone(), copy));
            }
        }
        if let Some(tags) = self.tags.as_mut() {
            tags.push((name, v));
        }
    }

    /// From now on, `tag` records every module path with the value it output.
    pub fn start_tagging(&mut self) {
        self.tags.get_or_insert_with(Vec::new);
    }

    /// The module paths tagged since `start_tagging`, in order.
    pub fn tags(&self) -> &[(String, Var)] {
        self.tags.as_deref().unwrap_or_default()
    }

    /// The node that computed a value, if it was recorded.
    pub fn node_of(&self, v: Var) -> Option<&Node<T>> {
        match self.origins[v.0] {
            Origin::Op(i) => Some(&self.nodes[i]),
            _ => None,
        }
    }

    /// The named values kept since `start_trace`, in the order they were made.
    pub fn take_trace(&mut self) -> Vec<(String, Tensor<T>)> {
        self.trace.take().unwrap_or_default()
    }

    /// Counts from now on how often each op runs (recorded or not: an inference tape's
    /// ops too, the in-place ones included), for `ops_run`.
    pub fn count_ops(&mut self) {
        self.ops_run.get_or_insert_with(Default::default);
    }
    /// Each op's name and how often it ran since `count_ops`.
    pub fn ops_run(&self) -> Vec<(&'static str, usize)> {
        self.ops_run.iter().flatten().map(|(&k, &v)| (k, v)).collect()
    }
    fn count(&mut self, name: &'static str) {
        if let Some(c) = self.ops_run.as_mut() {
            *c.entry(name).or_default() += 1;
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
        self.trace.is_some() || self.tags.is_some()
    }

    /// Applies `f` to a computed value in place and returns it as a new value; the old
    /// Var is released; `name` is the op's (`ops_run`). For `Fused::BatchNormEvalAct`
    /// only; panics elsewhere (a caller bug).
    pub fn update_in_place(&mut self, v: Var, name: &'static str, f: impl FnOnce(&mut Tensor<T>)) -> Var {
        self.count(name);
        let fusable = self.fuses(Fused::BatchNormEvalAct) && self.origins[v.0] == Origin::Computed;
        assert!(fusable, "update_in_place needs an inference tape and a computed value");
        let Slot::Owned(mut t) = std::mem::replace(&mut self.slots[v.0], Slot::Released) else {
            panic!("{v} was released and updated again");
        };
        f(&mut t);
        let out = Var(self.slots.len());
        self.shapes.push(t.shape.clone());
        self.slots.push(Slot::Owned(t));
        self.requires_grad.push(false);
        self.origins.push(Origin::Computed);
        self.read_by_backward.push(false);
        out
    }

    /// Takes a computed value's buffer for an op that overwrites it (`activation_consuming`),
    /// when nothing can read the value again: no recorded backward reads it, and no trace
    /// or tags keep it. The value is released; None (and nothing changes) otherwise.
    pub fn take_for_overwrite(&mut self, v: Var) -> Option<Tensor<T>> {
        let computed = matches!(self.origins[v.0], Origin::Computed | Origin::Op(_));
        if !self.fuses(Fused::Overwrite) || !computed || self.read_by_backward[v.0] {
            return None;
        }
        match std::mem::replace(&mut self.slots[v.0], Slot::Released) {
            Slot::Owned(t) => Some(t),
            other => {
                self.slots[v.0] = other;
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
        let computed = match self.origins[v.0] {
            Origin::Computed => true,
            Origin::Op(_) => !self.read_by_backward[v.0],
            _ => false,
        };
        if computed {
            if let Slot::Owned(t) = std::mem::replace(&mut self.slots[v.0], Slot::Released) {
                self.pool.give(t.data);
            }
        }
    }

    /// Appends the outputs of an op and, when recording, the node that can send
    /// gradients back through it (its outputs need a gradient when any input does).
    /// Ops in `src/ops/` call this.
    pub fn record(&mut self, op: impl Op<T> + 'static, inputs: &[Var], outputs: Vec<Tensor<T>>) -> Vec<Var> {
        self.count(op.name());
        let needs_grad = self.recording && inputs.iter().any(|&v| self.requires_grad[v.0]);
        let recording = self.recording;
        let node_index = self.nodes.len();
        let vars: Vec<Var> = outputs
            .into_iter()
            .map(|t| {
                let v = Var(self.slots.len());
                self.shapes.push(t.shape.clone());
                self.slots.push(Slot::Owned(t));
                self.requires_grad.push(needs_grad);
                self.origins.push(if recording { Origin::Op(node_index) } else { Origin::Computed });
                self.read_by_backward.push(false);
                v
            })
            .collect();
        if recording {
            let reads = op.reads();
            for &v in inputs {
                self.read_by_backward[v.0] |= reads.inputs;
            }
            for &v in &vars {
                self.read_by_backward[v.0] |= reads.outputs;
            }
            self.nodes.push(Node { inputs: inputs.to_vec(), outputs: vars.clone(), op: Box::new(op) });
        }
        vars
    }

    /// `record` for an op with one output.
    pub fn record1(&mut self, op: impl Op<T> + 'static, inputs: &[Var], output: Tensor<T>) -> Var {
        self.record(op, inputs, vec![output])[0]
    }

    /// Backward from a scalar loss: d loss / d loss = 1.
    pub fn backward(&mut self, loss: Var) -> Gradients<T> {
        assert_eq!(self.shape(loss).numel(), 1, "backward needs a scalar; {loss} is {}", self.shape(loss));
        let seed = Tensor::full(self.shape(loss).clone(), T::ONE);
        self.backward_from(loss, seed)
    }

    /// Backward from any value, given the gradient arriving at it (a vector-Jacobian
    /// product): the gradients of Σ output ⊙ seed. Parameter gradients are ADDED into
    /// the store; call `ParamStore::zero_grads` first for fresh ones.
    pub fn backward_from(&mut self, output: Var, seed: Tensor<T>) -> Gradients<T> {
        self.backward_plain(output, seed)
    }

    /// `backward(loss)` as a training step's last use of its tape: each value is freed
    /// as soon as no op still to run backward reads it (values no backward reads, at the
    /// start), its buffer kept by the pool for a later gradient of its length and the
    /// next step's forward; then the tape ends as `into_pool` ends it. The gradients
    /// are those of `backward`, bit for bit (the parameters' in the store); only where
    /// their buffers come from differs.
    pub fn backward_into_pool(mut self, loss: Var) -> BufferPool<T> {
        assert_eq!(self.shape(loss).numel(), 1, "backward needs a scalar; {loss} is {}", self.shape(loss));
        let seed = Tensor::full(self.shape(loss).clone(), T::ONE);
        self.backward_releasing(loss, seed);
        self.into_pool()
    }

    /// For each value, the first node (in forward order) whose backward reads it, if
    /// any: the last to read it when backward walks the nodes in reverse.
    fn first_backward_readers(&self) -> Vec<Option<usize>> {
        let mut first: Vec<Option<usize>> = vec![None; self.slots.len()];
        for (i, node) in self.nodes.iter().enumerate().rev() {
            let reads = node.op.reads();
            let inputs = node.inputs.iter().filter(|_| reads.inputs);
            for v in inputs.chain(node.outputs.iter().filter(|_| reads.outputs)) {
                first[v.0] = Some(i);
            }
        }
        first
    }

    /// How many values of each length the tape holds.
    fn held_by_length(&self) -> HashMap<usize, usize> {
        let mut held = HashMap::new();
        for slot in &self.slots {
            if let Slot::Owned(t) = slot {
                *held.entry(t.data.len()).or_default() += 1;
            }
        }
        held
    }

    /// A value's buffer to the pool, its slot released (a parameter's is the store's).
    fn free_slot(slot: &mut Slot<T>, pool: &mut BufferPool<T>) {
        if let Slot::Owned(t) = std::mem::replace(slot, Slot::Released) {
            pool.give_value(t.data);
        }
    }

    /// The values node `index` (`done`, None past the last node) was the first to read
    /// (the last to read them in backward), given to the pool; for the index past the
    /// last node, the values no backward reads.
    fn free_read_last_by(
        index: usize,
        done: Option<&Node<T>>,
        first_reader: &[Option<usize>],
        slots: &mut [Slot<T>],
        pool: &mut BufferPool<T>,
    ) {
        match done {
            Some(node) => {
                for v in node.inputs.iter().chain(&node.outputs) {
                    if first_reader[v.0] == Some(index) {
                        Self::free_slot(&mut slots[v.0], pool);
                    }
                }
            }
            None => {
                for (slot, first) in slots.iter_mut().zip(first_reader) {
                    if first.is_none() {
                        Self::free_slot(slot, pool);
                    }
                }
            }
        }
    }

    /// Each input's gradient buffer, moved out of `grads` so the kernel accumulates into
    /// it in place (`taken`); an input named twice (x · x) gets a second buffer, added
    /// afterwards. An input no gradient has reached yet gets an empty placeholder
    /// (`fresh`), which the op's backward turns into a zeroed or (GradStore::Write) a
    /// pooled buffer. None for inputs that need no gradient.
    #[allow(clippy::type_complexity)]
    fn input_grad_buffers(
        &self,
        node: &Node<T>,
        grads: &mut [Option<Tensor<T>>],
    ) -> (Vec<Option<Tensor<T>>>, Vec<bool>, Vec<bool>) {
        let mut taken: Vec<bool> = vec![false; node.inputs.len()];
        let mut fresh: Vec<bool> = vec![false; node.inputs.len()];
        let mut input_grads: Vec<Option<Tensor<T>>> = Vec::with_capacity(node.inputs.len());
        let placeholder = |v: Var| Tensor { shape: self.shapes[v.0].clone(), data: Vec::new() };
        for (k, &v) in node.inputs.iter().enumerate() {
            if !self.requires_grad[v.0] {
                input_grads.push(None);
            } else if node.inputs[..k].contains(&v) {
                fresh[k] = true;
                input_grads.push(Some(placeholder(v)));
            } else {
                taken[k] = true;
                let buf = grads[v.0].take().unwrap_or_else(|| {
                    fresh[k] = true;
                    placeholder(v)
                });
                input_grads.push(Some(buf));
            }
        }
        (input_grads, taken, fresh)
    }

    /// Reverse mode, plainly: the seed at `output`; then every recorded node from the
    /// last to the first hands its outputs' gradients to its op's backward, which adds
    /// into its inputs' (`node_backward`); at the end the parameters' gradients are
    /// added into the store. `backward_releasing` is this loop with the freeing of
    /// values beside it, and gives the same bits (tests/it/pool.rs).
    fn backward_plain(&mut self, output: Var, seed: Tensor<T>) -> Gradients<T> {
        assert_eq!(&seed.shape, self.shape(output), "backward seed shape differs from {output}");
        let mut pool = std::mem::take(&mut self.pool); // out while the nodes' values are borrowed
        pool.start_backward(None);
        let mut grads: Vec<Option<Tensor<T>>> = (0..self.slots.len()).map(|_| None).collect();
        grads[output.0] = Some(seed);
        for node in self.nodes.iter().rev() {
            self.node_backward(node, &mut grads, &mut pool);
        }
        self.add_param_grads(&grads);
        self.pool = pool;
        Gradients { grads }
    }

    /// `backward_plain`, each value freed once the backward of the first node that reads
    /// it has run (see `backward_into_pool`); the pool bounded by what the tape held.
    fn backward_releasing(&mut self, output: Var, seed: Tensor<T>) -> Gradients<T> {
        assert_eq!(&seed.shape, self.shape(output), "backward seed shape differs from {output}");
        let mut pool = std::mem::take(&mut self.pool);
        let first_reader = self.first_backward_readers();
        pool.start_backward(Some(self.held_by_length()));
        let mut grads: Vec<Option<Tensor<T>>> = (0..self.slots.len()).map(|_| None).collect();
        grads[output.0] = Some(seed);
        for i in (0..self.nodes.len()).rev() {
            // Node i + 1's backward has run (at the start: values no backward reads).
            Self::free_read_last_by(i + 1, self.nodes.get(i + 1), &first_reader, &mut self.slots, &mut pool);
            self.node_backward(&self.nodes[i], &mut grads, &mut pool);
        }
        self.add_param_grads(&grads);
        self.pool = pool;
        Gradients { grads }
    }

    /// One node's backward: its outputs' gradients (taken from `grads`, given to the pool
    /// once used) to its op, which adds into its inputs' gradient buffers; an input's
    /// second buffer (an input named twice) is added into the first afterwards.
    fn node_backward(&self, node: &Node<T>, grads: &mut [Option<Tensor<T>>], pool: &mut BufferPool<T>) {
        if node.outputs.iter().all(|o| grads[o.0].is_none()) {
            return;
        }
        let output_grads: Vec<Option<Tensor<T>>> = node.outputs.iter().map(|o| grads[o.0].take()).collect();
        let (mut input_grads, taken, mut fresh) = self.input_grad_buffers(node, grads);
        {
            // A value the op does not read may have been released: it sees [].
            let read = |v: Var, wanted: bool| if wanted { self.data(v) } else { self.data_if_held(v) };
            let mut ctx = BackwardCtx {
                inputs: node.inputs.iter().map(|&v| read(v, node.op.reads().inputs)).collect(),
                outputs: node.outputs.iter().map(|&v| read(v, node.op.reads().outputs)).collect(),
                output_grads: output_grads.iter().map(|g| g.as_ref().map(|t| t.data.as_slice())).collect(),
                input_grads: &mut input_grads,
                fresh: &mut fresh,
                pool,
                par: self.par,
            };
            node.op.backward(&mut ctx);
            // A placeholder the op did not touch is a zero gradient, as before.
            for k in 0..node.inputs.len() {
                ctx.materialize(k, false);
            }
        }
        // The outputs' gradients are complete and used: to the pool now rather than
        // held for every value until the end (only leaves' are returned).
        for g in output_grads.into_iter().flatten() {
            pool.give(g.data);
        }
        for ((k, &v), g) in node.inputs.iter().enumerate().zip(input_grads) {
            let Some(g) = g else { continue };
            if taken[k] {
                grads[v.0] = Some(g);
            } else if let Some(acc) = grads[v.0].as_mut() {
                ria_kernels::elementwise::accumulate(&mut acc.data, &g.data);
                pool.give(g.data);
            }
        }
    }

    /// The parameters' gradients added into the store.
    fn add_param_grads(&mut self, grads: &[Option<Tensor<T>>]) {
        for (&id, &v) in &self.param_vars {
            if let (Some(g), Some(store_grad)) = (&grads[v.0], self.store.entry_mut(id).grad.as_mut()) {
                if self.requires_grad[v.0] {
                    ria_kernels::elementwise::accumulate(&mut store_grad.data, &g.data);
                }
            }
        }
    }

    fn leaf_label(&self, v: Var) -> String {
        match self.origins[v.0] {
            Origin::Param(id) => format!("param {}", self.store.name(id)),
            _ => {
                if self.requires_grad[v.0] {
                    "input (grad)".to_string()
                } else {
                    "input".to_string()
                }
            }
        }
    }
}

impl<T: Float> fmt::Display for Tape<'_, T> {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let mode = if self.recording { "recording" } else { "inference" };
        writeln!(f, "tape ({mode}): {} values, {} ops", self.slots.len(), self.nodes.len())?;
        // Leaves in slot order, each op where its first output appears.
        let mut node_at: HashMap<usize, usize> = HashMap::new();
        for (i, n) in self.nodes.iter().enumerate() {
            node_at.insert(n.outputs[0].0, i);
        }
        for slot in 0..self.slots.len() {
            let v = Var(slot);
            match self.origins[slot] {
                Origin::Op(i) => {
                    let Some(&first) = node_at.get(&slot).filter(|&&n| n == i) else {
                        continue;
                    };
                    let node = &self.nodes[first];
                    let outs: Vec<String> = node.outputs.iter().map(|o| format!("{o} {}", self.shapes[o.0])).collect();
                    let ins: Vec<String> = node.inputs.iter().map(|i| format!("{i} {}", self.shapes[i.0])).collect();
                    write!(f, "  {} = {}({})", outs.join(", "), node.op.name(), ins.join(", "))?;
                    let attrs = node.op.attributes();
                    if !attrs.is_empty() {
                        write!(f, "  {attrs}")?;
                    }
                    writeln!(f)?;
                }
                _ => writeln!(f, "  {v} {} = {}", self.shapes[slot], self.leaf_label(v))?,
            }
        }
        Ok(())
    }
}
