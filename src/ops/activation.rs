//! relu, relu6, sigmoid, tanh on the tape.

use crate::tape::{BackwardCtx, Op, Reads, Tape, Var};
use ria_kernels::activation as k;
use ria_kernels::Float;

pub use ria_kernels::activation::Activation;

struct ActivationOp(Activation);

impl<T: Float> Op<T> for ActivationOp {
    fn name(&self) -> &'static str {
        match self.0 {
            Activation::Identity => "identity",
            Activation::Relu => "relu",
            Activation::Relu6 => "relu6",
            Activation::Sigmoid => "sigmoid",
            Activation::Tanh => "tanh",
        }
    }
    fn backward(&self, ctx: &mut BackwardCtx<'_, T>) {
        // Every one of them from its output: y > 0 exactly where x > 0, and 0 < y < 6
        // exactly where 0 < x < 6, so ReLU's input can be freed (Tape::release).
        let y = ctx.output(0);
        let Some(dy) = ctx.output_grad(0) else { return };
        // ReLU and ReLU6 write the first gradient their input receives.
        let writes = matches!(self.0, Activation::Relu | Activation::Relu6);
        let Some(Some((dx, store))) = ctx.input_grads_stored(&[writes]).into_iter().next() else {
            return;
        };
        match self.0 {
            Activation::Relu => k::relu_backward(dx, store, dy, y),
            Activation::Relu6 => k::relu6_backward(dx, store, dy, y),
            Activation::Sigmoid => k::sigmoid_backward(dx, dy, y),
            Activation::Tanh => k::tanh_backward(dx, dy, y),
            Activation::Identity => unreachable!("identity records no op"),
        }
    }
    fn reads(&self) -> Reads {
        Reads::OUTPUTS
    }
}

impl<T: Float> Tape<'_, T> {
    /// `kind` of x: a new value, or with `Identity` x itself.
    pub fn activation(&mut self, x: Var, kind: Activation) -> Var {
        if kind == Activation::Identity {
            return x;
        }
        let mut y = self.output_buffer(self.shape(x).clone()); // map_into writes all of y
        let xd = self.data(x);
        match kind {
            Activation::Relu => k::relu_forward(&mut y.data, xd),
            Activation::Relu6 => k::relu6_forward(&mut y.data, xd),
            Activation::Sigmoid => k::sigmoid_forward(&mut y.data, xd),
            Activation::Tanh => k::tanh_forward(&mut y.data, xd),
            Activation::Identity => unreachable!("returned above"),
        }
        self.hold_activation(&mut y, x, kind);
        self.record1(ActivationOp(kind), &[x], y)
    }
    /// ReLU or ReLU6 of `x`, a value the caller is done with (a batch norm's output inside
    /// a layer), written over x's buffer when nothing else can read x (`take_for_overwrite`;
    /// the activation's backward reads its output only); otherwise the plain op, x then
    /// released. The same values either way.
    pub fn activation_consuming(&mut self, x: Var, kind: Activation) -> Var {
        if kind == Activation::Identity {
            return x;
        }
        let inplace = matches!(kind, Activation::Relu | Activation::Relu6);
        match inplace.then(|| self.take_for_overwrite(x)).flatten() {
            Some(mut y) => {
                match kind {
                    Activation::Relu => k::relu_forward_inplace(&mut y.data),
                    _ => k::relu6_forward_inplace(&mut y.data),
                }
                self.record1(ActivationOp(kind), &[x], y)
            }
            None => {
                let y = self.activation(x, kind);
                self.release(x);
                y
            }
        }
    }
    pub fn relu(&mut self, x: Var) -> Var {
        self.activation(x, Activation::Relu)
    }
    pub fn relu6(&mut self, x: Var) -> Var {
        self.activation(x, Activation::Relu6)
    }
    pub fn sigmoid(&mut self, x: Var) -> Var {
        self.activation(x, Activation::Sigmoid)
    }
    pub fn tanh(&mut self, x: Var) -> Var {
        self.activation(x, Activation::Tanh)
    }
}
