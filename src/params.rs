//! `ParamStore`: every named tensor a model owns, with the gradients of the trainable ones.
//!
//! Names are dotted paths exactly as PyTorch's `state_dict` spells them
//! (`encoder.layer1.0.conv1.weight`, `encoder.bn1.running_mean`), so the store is what a
//! checkpoint saves and loads. Entries keep the order they were registered in.

use crate::tensor::{Shape, Tensor};
use ria_kernels::conv::winograd::{Filters, Tile};
use ria_kernels::Float;
use std::collections::HashMap;
use std::sync::Arc;

/// Index of an entry in its store.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub struct ParamId(pub usize);

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum EntryKind {
    /// Learned by gradient descent; has a gradient buffer.
    Parameter,
    /// State that is not learned (running statistics, counters); no gradient.
    Buffer,
}

#[derive(Clone, Debug)]
pub struct Entry<T> {
    pub name: String,
    pub kind: EntryKind,
    pub value: Tensor<T>,
    /// Same shape as value; zeros until a backward pass accumulates into it.
    /// `None` for buffers.
    pub grad: Option<Tensor<T>>,
    /// A frozen parameter keeps its gradient buffer at zero: backward skips it.
    pub requires_grad: bool,
}

#[derive(Clone, Debug, Default)]
pub struct ParamStore<T> {
    entries: Vec<Entry<T>>,
    by_name: HashMap<String, ParamId>,
    /// At most this many elements may be allocated (see `with_budget`).
    budget: Option<usize>,
    allocated: usize,
    /// The first entry that did not fit the budget.
    over_budget: Option<String>,
    /// Winograd filter transforms of weights for inference tapes (`winograd_filters`):
    /// values derived from the entries, dropped by every access that could change one.
    filters: HashMap<(ParamId, Tile), Arc<Filters<T>>>,
}

impl<T: Float> ParamStore<T> {
    pub fn new() -> Self {
        ParamStore {
            entries: Vec::new(),
            by_name: HashMap::new(),
            budget: None,
            allocated: 0,
            over_budget: None,
            filters: HashMap::new(),
        }
    }

    /// A store that allocates at most `elements` values in all. A model described by
    /// a file's metadata is built in one, with the file's element count as the budget,
    /// so a configuration that claims more than the file holds is refused before it
    /// allocates. Entries past the budget are registered empty (no values) and named
    /// by `over_budget`: such a store is to be dropped, not used.
    pub fn with_budget(elements: usize) -> Self {
        ParamStore { budget: Some(elements), ..Self::new() }
    }

    /// The first entry that did not fit the budget, with its shape.
    pub fn over_budget(&self) -> Option<&str> {
        self.over_budget.as_deref()
    }

    /// Whether `shape` fits the budget (values counted, not gradients: the budget is a
    /// file's element count); counts it when it does.
    fn admit(&mut self, name: &str, shape: &Shape) -> bool {
        let Some(budget) = self.budget else { return true };
        let n = shape.dims().iter().try_fold(1usize, |a, &d| a.checked_mul(d));
        match n.and_then(|n| self.allocated.checked_add(n)) {
            Some(total) if total <= budget && self.over_budget.is_none() => {
                self.allocated = total;
                true
            }
            _ => {
                self.over_budget.get_or_insert_with(|| format!("{name} {:?}", shape.dims()));
                false
            }
        }
    }

    /// Registers a trainable parameter of `shape` with the value `init(shape)`; `init`
    /// is not called when the shape does not fit the budget.
    pub fn add_parameter_init(
        &mut self,
        name: &str,
        shape: impl Into<Shape>,
        init: impl FnOnce(Shape) -> Tensor<T>,
    ) -> ParamId {
        self.add_within_budget(name, shape.into(), EntryKind::Parameter, init)
    }

    /// Registers a buffer of `shape` with the value `init(shape)`, within the budget.
    pub fn add_buffer_init(
        &mut self,
        name: &str,
        shape: impl Into<Shape>,
        init: impl FnOnce(Shape) -> Tensor<T>,
    ) -> ParamId {
        self.add_within_budget(name, shape.into(), EntryKind::Buffer, init)
    }

    fn add_within_budget(
        &mut self,
        name: &str,
        shape: Shape,
        kind: EntryKind,
        init: impl FnOnce(Shape) -> Tensor<T>,
    ) -> ParamId {
        if !self.admit(name, &shape) {
            return self.insert_empty(name, kind);
        }
        match kind {
            EntryKind::Parameter => self.add_parameter(name, init(shape)),
            EntryKind::Buffer => self.add_buffer(name, init(shape)),
        }
    }

    fn insert_empty(&mut self, name: &str, kind: EntryKind) -> ParamId {
        let value = Tensor::zeros([0]);
        self.insert(Entry { name: name.to_string(), kind, value, grad: None, requires_grad: false })
    }

    /// Registers a trainable parameter. Panics on a duplicate name: two layers claiming
    /// one path is a bug in the model's construction.
    pub fn add_parameter(&mut self, name: &str, value: Tensor<T>) -> ParamId {
        let grad = Some(Tensor::zeros(value.shape.clone()));
        self.insert(Entry { name: name.to_string(), kind: EntryKind::Parameter, value, grad, requires_grad: true })
    }

    /// Registers a buffer (not learned, no gradient).
    pub fn add_buffer(&mut self, name: &str, value: Tensor<T>) -> ParamId {
        self.insert(Entry { name: name.to_string(), kind: EntryKind::Buffer, value, grad: None, requires_grad: false })
    }

    fn insert(&mut self, entry: Entry<T>) -> ParamId {
        assert!(!self.by_name.contains_key(&entry.name), "parameter {} registered twice", entry.name);
        let id = ParamId(self.entries.len());
        self.by_name.insert(entry.name.clone(), id);
        self.entries.push(entry);
        id
    }

    pub fn id(&self, name: &str) -> Option<ParamId> {
        self.by_name.get(name).copied()
    }
    pub fn entry(&self, id: ParamId) -> &Entry<T> {
        &self.entries[id.0]
    }
    pub fn entry_mut(&mut self, id: ParamId) -> &mut Entry<T> {
        &mut self.changing()[id.0]
    }
    pub fn value(&self, id: ParamId) -> &Tensor<T> {
        &self.entries[id.0].value
    }
    pub fn value_mut(&mut self, id: ParamId) -> &mut Tensor<T> {
        &mut self.changing()[id.0].value
    }
    pub fn name(&self, id: ParamId) -> &str {
        &self.entries[id.0].name
    }
    pub fn shape(&self, id: ParamId) -> &Shape {
        &self.entries[id.0].value.shape
    }
    /// The gradient buffer of a parameter (None for a buffer).
    pub fn grad(&self, id: ParamId) -> Option<&Tensor<T>> {
        self.entries[id.0].grad.as_ref()
    }
    pub fn entries(&self) -> &[Entry<T>] {
        &self.entries
    }
    pub fn entries_mut(&mut self) -> &mut [Entry<T>] {
        self.changing()
    }

    /// The entries, for an access that may change a value: what was derived from the
    /// values goes first. Every `&mut` path to an entry passes here.
    fn changing(&mut self) -> &mut [Entry<T>] {
        if !self.filters.is_empty() {
            self.filters.clear();
        }
        &mut self.entries
    }

    /// Winograd's transform of the weight `id` [K, C, 3, 3] for `tile`, made on first
    /// use and kept until an entry may change (`entry_mut`, `value_mut`, `entries_mut`,
    /// `zero_grads`). Inference tapes take their stride-1 3×3 convolutions' filters
    /// from here, so that a loop of forwards transforms each weight once; it holds
    /// α²/9 of the weight's values (16/9 for F(2×2), 4 for F(4×4)).
    pub fn winograd_filters(&mut self, id: ParamId, tile: Tile) -> Arc<Filters<T>> {
        let value = &self.entries[id.0].value;
        let (k, c) = (value.shape.dim(0), value.shape.dim(1));
        self.filters.entry((id, tile)).or_insert_with(|| Arc::new(Filters::new(tile, &value.data, k, c))).clone()
    }

    /// Values held by the derived filter transforms (`winograd_filters`).
    pub fn derived_len(&self) -> usize {
        self.filters.values().map(|f| f.len()).sum()
    }
    pub fn len(&self) -> usize {
        self.entries.len()
    }
    pub fn is_empty(&self) -> bool {
        self.entries.is_empty()
    }
    pub fn ids(&self) -> impl Iterator<Item = ParamId> {
        (0..self.entries.len()).map(ParamId)
    }
    /// Parameters (not buffers) and how many numbers they hold.
    pub fn parameter_count(&self) -> usize {
        self.entries.iter().filter(|e| e.kind == EntryKind::Parameter).map(|e| e.value.numel()).sum()
    }

    /// Sets every gradient buffer to zero (the explicit zeroing backward never does).
    pub fn zero_grads(&mut self) {
        for e in self.changing() {
            if let Some(g) = &mut e.grad {
                g.data.fill(T::ZERO);
            }
        }
    }

    /// Freezes or unfreezes every parameter whose name starts with `prefix`.
    pub fn set_requires_grad(&mut self, prefix: &str, requires_grad: bool) {
        for e in &mut self.entries {
            if e.kind == EntryKind::Parameter && e.name.starts_with(prefix) {
                e.requires_grad = requires_grad;
            }
        }
    }

    /// The store in another precision (f32 ⇄ f64), names and kinds unchanged.
    pub fn cast<U: Float>(&self) -> ParamStore<U> {
        let entries = self
            .entries
            .iter()
            .map(|e| Entry {
                name: e.name.clone(),
                kind: e.kind,
                value: e.value.cast(),
                grad: e.grad.as_ref().map(|g| g.cast()),
                requires_grad: e.requires_grad,
            })
            .collect();
        ParamStore { entries, by_name: self.by_name.clone(), ..ParamStore::new() }
    }
}
