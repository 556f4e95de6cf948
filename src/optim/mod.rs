//! Optimizers, gradient clipping and learning-rate schedules, with torch.optim's
//! semantics. The update arithmetic is in `ria_kernels::optim`; here is the state.

pub mod clip;
pub mod schedule;

pub use clip::clip_grad_norm;
pub use ria_kernels::optim::{AdamParams, SgdParams};
pub use schedule::{ReduceOnPlateau, StepLr};

use crate::params::{EntryKind, ParamStore};
use ria_kernels::optim::{adam_step, sgd_step};
use ria_kernels::Float;

/// Something that moves the parameters along their gradients.
pub trait Optimizer<T: Float> {
    /// One update of every trainable parameter from its accumulated gradient.
    fn step(&mut self, store: &mut ParamStore<T>);
    fn lr(&self) -> f64;
    fn set_lr(&mut self, lr: f64);
}

/// The entries an optimizer updates: parameters that require a gradient.
fn trainable<T: Float>(store: &ParamStore<T>, index: usize) -> bool {
    let e = &store.entries()[index];
    e.kind == EntryKind::Parameter && e.requires_grad
}

/// torch.optim.SGD (momentum, dampening, weight decay, Nesterov).
#[derive(Clone, Debug)]
pub struct Sgd<T> {
    pub hyper: SgdParams,
    /// One momentum buffer per store entry, made on its first update.
    pub momentum_buffers: Vec<Option<Vec<T>>>,
}

impl<T: Float> Sgd<T> {
    pub fn new(hyper: SgdParams) -> Self {
        Sgd { hyper, momentum_buffers: Vec::new() }
    }
    /// Plain SGD with momentum and weight decay, no dampening, no Nesterov.
    pub fn with_momentum(lr: f64, momentum: f64, weight_decay: f64) -> Self {
        Self::new(SgdParams { lr, momentum, dampening: 0.0, weight_decay, nesterov: false })
    }
}

impl<T: Float> Optimizer<T> for Sgd<T> {
    fn step(&mut self, store: &mut ParamStore<T>) {
        self.momentum_buffers.resize_with(store.len(), || None);
        for i in 0..store.len() {
            if !trainable(store, i) {
                continue;
            }
            let e = &mut store.entries_mut()[i];
            let grad = e.grad.as_ref().expect("a parameter has a gradient buffer");
            let first = self.momentum_buffers[i].is_none();
            let buf = self.momentum_buffers[i].get_or_insert_with(|| vec![T::ZERO; grad.numel()]);
            sgd_step(&mut e.value.data, &grad.data, buf, first, &self.hyper);
        }
    }
    fn lr(&self) -> f64 {
        self.hyper.lr
    }
    fn set_lr(&mut self, lr: f64) {
        self.hyper.lr = lr;
    }
}

/// torch.optim.Adam, or AdamW when `hyper.decoupled` is set.
#[derive(Clone, Debug)]
pub struct Adam<T> {
    pub hyper: AdamParams,
    /// Steps taken (PyTorch counts per parameter; every parameter here steps together).
    pub steps: Vec<u64>,
    pub first_moment: Vec<Option<Vec<T>>>,
    pub second_moment: Vec<Option<Vec<T>>>,
}

impl<T: Float> Adam<T> {
    pub fn new(hyper: AdamParams) -> Self {
        Adam { hyper, steps: Vec::new(), first_moment: Vec::new(), second_moment: Vec::new() }
    }
    /// Adam with PyTorch's defaults (β 0.9, 0.999, eps 1e-8) and L2 weight decay.
    pub fn plain(lr: f64, weight_decay: f64) -> Self {
        Self::new(AdamParams { lr, beta1: 0.9, beta2: 0.999, eps: 1e-8, weight_decay, decoupled: false })
    }
    /// AdamW with PyTorch's defaults and decoupled weight decay (PyTorch's default 0.01).
    pub fn adamw(lr: f64, weight_decay: f64) -> Self {
        Self::new(AdamParams { lr, beta1: 0.9, beta2: 0.999, eps: 1e-8, weight_decay, decoupled: true })
    }
}

impl<T: Float> Optimizer<T> for Adam<T> {
    fn step(&mut self, store: &mut ParamStore<T>) {
        let n = store.len();
        self.steps.resize(n, 0);
        self.first_moment.resize_with(n, || None);
        self.second_moment.resize_with(n, || None);
        for i in 0..n {
            if !trainable(store, i) {
                continue;
            }
            let e = &mut store.entries_mut()[i];
            let grad = e.grad.as_ref().expect("a parameter has a gradient buffer");
            let len = grad.numel();
            let m = self.first_moment[i].get_or_insert_with(|| vec![T::ZERO; len]);
            let v = self.second_moment[i].get_or_insert_with(|| vec![T::ZERO; len]);
            self.steps[i] += 1;
            adam_step(&mut e.value.data, &grad.data, m, v, self.steps[i], &self.hyper);
        }
    }
    fn lr(&self) -> f64 {
        self.hyper.lr
    }
    fn set_lr(&mut self, lr: f64) {
        self.hyper.lr = lr;
    }
}
