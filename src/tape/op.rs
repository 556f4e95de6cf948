//! The contract between the tape and an op: what an op keeps for its backward
//! ([`Op`]), what that backward reads ([`Reads`]) and sees ([`BackwardCtx`]), and the
//! record of one application ([`Node`]).

use crate::pool::BufferPool;
use crate::tensor::Tensor;
use ria_kernels::{Float, GradStore, Par};
use std::fmt;

/// A value on the tape: the index of its slot.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub struct Var(pub usize);

impl fmt::Display for Var {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "%{}", self.0)
    }
}

/// An input gradient as `BackwardCtx::input_grads_stored` hands it, split the way the
/// kernels take it: the buffer, and how to store into it (Add when there is none).
pub fn split_store<T>(g: Option<(&mut [T], GradStore)>) -> (Option<&mut [T]>, GradStore) {
    match g {
        Some((buf, store)) => (Some(buf), store),
        None => (None, GradStore::Add),
    }
}

/// What an op keeps for its backward pass, and that pass.
///
/// A new op is a forward that computes its output and records it with `record1`, and
/// an `Op` whose backward accumulates into its inputs' gradients. `ria::gradcheck::run`
/// holds the backward to central finite differences in f64, and fails a wrong one:
///
/// ```
/// use ria::gradcheck::{run, uniform, Case};
/// use ria::params::ParamStore;
/// use ria::rng::Rng;
/// use ria::tape::{BackwardCtx, Op, Tape, Var};
/// use ria::tensor::Tensor;
/// use ria::Float;
///
/// /// y = x³; its backward dx += slope · x² · dy, where a correct one has slope 3.
/// struct Cube {
///     slope: f64,
/// }
///
/// impl<T: Float> Op<T> for Cube {
///     fn name(&self) -> &'static str {
///         "cube"
///     }
///     fn backward(&self, ctx: &mut BackwardCtx<'_, T>) {
///         let (x, slope) = (ctx.input(0), T::from_f64(self.slope));
///         let Some(dy) = ctx.output_grad(0) else { return };
///         if let Some(dx) = ctx.input_grad(0) {
///             for ((g, &x), &d) in dx.iter_mut().zip(x).zip(dy) {
///                 *g += slope * x * x * d;
///             }
///         }
///     }
/// }
///
/// fn cube<T: Float>(tape: &mut Tape<'_, T>, x: Var, slope: f64) -> Var {
///     let y = tape.data(x).iter().map(|&v| v * v * v).collect();
///     let y = Tensor::from_vec(tape.shape(x).clone(), y);
///     tape.record1(Cube { slope }, &[x], y)
/// }
///
/// for (slope, passes) in [(3.0, true), (2.97, false)] {
///     let mut rng = Rng::new(1);
///     let case = Case {
///         config: format!("x [4, 3], slope {slope}"),
///         store: ParamStore::new(),
///         inputs: vec![uniform(&[4, 3], 1.0, &mut rng)],
///         build: Box::new(move |tape, v| cube(tape, v[0], slope)),
///     };
///     let outcome = run(case, &mut rng);
///     assert_eq!(outcome.passed(), passes, "slope {slope}: error {:.1e}", outcome.max_rel_error);
/// }
/// ```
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
    pub(super) inputs: Vec<&'a [T]>,
    pub(super) outputs: Vec<&'a [T]>,
    pub(super) output_grads: Vec<Option<&'a [T]>>,
    pub(super) input_grads: &'a mut [Option<Tensor<T>>],
    /// Which input gradients have no buffer yet (no gradient has reached that input):
    /// made on first use, zeroed or (input_grads_stored) from the pool.
    pub(super) fresh: &'a mut [bool],
    pub(super) pool: &'a mut BufferPool<T>,
    pub(super) par: Par,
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
    pub(super) fn materialize(&mut self, k: usize, write: bool) {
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
