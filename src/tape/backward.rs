//! Reverse mode over the recorded nodes: `backward_with` is the whole walk; the rest
//! hands each node its gradients and frees what no backward will read again.

use super::{BackwardCtx, Gradients, Node, Slot, Tape, Value, Var};
use crate::pool::BufferPool;
use crate::tensor::Tensor;
use ria_kernels::Float;
use std::collections::HashMap;

impl<T: Float> Tape<'_, T> {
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
        self.backward_with(output, seed, false)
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
        self.backward_with(loss, seed, true);
        self.into_pool()
    }

    /// For each value, the first node (in forward order) whose backward reads it, if
    /// any: the last to read it when backward walks the nodes in reverse.
    fn first_backward_readers(&self) -> Vec<Option<usize>> {
        let mut first: Vec<Option<usize>> = vec![None; self.values.len()];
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
        for value in &self.values {
            if let Slot::Owned(t) = &value.slot {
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
        values: &mut [Value<T>],
        pool: &mut BufferPool<T>,
    ) {
        match done {
            Some(node) => {
                for v in node.inputs.iter().chain(&node.outputs) {
                    if first_reader[v.0] == Some(index) {
                        Self::free_slot(&mut values[v.0].slot, pool);
                    }
                }
            }
            None => {
                for (value, first) in values.iter_mut().zip(first_reader) {
                    if first.is_none() {
                        Self::free_slot(&mut value.slot, pool);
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
        let placeholder = |v: Var| Tensor { shape: self.values[v.0].shape.clone(), data: Vec::new() };
        for (k, &v) in node.inputs.iter().enumerate() {
            if !self.values[v.0].requires_grad {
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

    /// Reverse mode: the seed at `output`; then every recorded node from the last to the
    /// first hands its outputs' gradients to its op's backward, which adds into its
    /// inputs' (`node_backward`); at the end the parameters' gradients are added into
    /// the store. With `release`, each value is also freed once the backward of the
    /// first node that reads it has run (`backward_into_pool`), the pool bounded by what
    /// the tape held: the same bits either way (tests/it/pool.rs).
    fn backward_with(&mut self, output: Var, seed: Tensor<T>, release: bool) -> Gradients<T> {
        assert_eq!(&seed.shape, self.shape(output), "backward seed shape differs from {output}");
        let mut pool = std::mem::take(&mut self.pool); // out while the nodes' values are borrowed
        let first_reader = release.then(|| self.first_backward_readers());
        pool.start_backward(release.then(|| self.held_by_length()));
        let mut grads: Vec<Option<Tensor<T>>> = (0..self.values.len()).map(|_| None).collect();
        grads[output.0] = Some(seed);
        for i in (0..self.nodes.len()).rev() {
            if let Some(first_reader) = &first_reader {
                // Node i + 1's backward has run (at the start: values no backward reads).
                Self::free_read_last_by(i + 1, self.nodes.get(i + 1), first_reader, &mut self.values, &mut pool);
            }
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
                if self.values[v.0].requires_grad {
                    ria_kernels::elementwise::accumulate(&mut store_grad.data, &g.data);
                }
            }
        }
    }
}
