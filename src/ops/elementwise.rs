//! Elementwise add and mul of two values of the same shape.

use crate::tape::{BackwardCtx, Op, Reads, Tape, Var};
use crate::tensor::Tensor;
use ria_kernels::elementwise as k;
use ria_kernels::Float;

struct AddOp;

impl<T: Float> Op<T> for AddOp {
    fn name(&self) -> &'static str {
        "add"
    }
    fn backward(&self, ctx: &mut BackwardCtx<'_, T>) {
        let Some(dy) = ctx.output_grad(0) else { return };
        let mut g = ctx.input_grads().into_iter();
        k::add_backward(g.next().flatten(), g.next().flatten(), dy);
    }
    fn reads(&self) -> Reads {
        Reads::NOTHING
    }
}

/// max(a + b, 0) in one op: ResNet's residual sum and its ReLU.
struct AddReluOp;

impl<T: Float> Op<T> for AddReluOp {
    fn name(&self) -> &'static str {
        "add_relu"
    }
    fn backward(&self, ctx: &mut BackwardCtx<'_, T>) {
        // From the output, as ReLU's: y > 0 exactly where a + b > 0.
        let y = ctx.output(0);
        let Some(dy) = ctx.output_grad(0) else { return };
        let mut g = ctx.input_grads_stored(&[true, true]).into_iter();
        k::add_relu_backward(g.next().flatten(), g.next().flatten(), dy, y);
    }
    fn reads(&self) -> Reads {
        Reads::OUTPUTS
    }
}

struct MulOp;

impl<T: Float> Op<T> for MulOp {
    fn name(&self) -> &'static str {
        "mul"
    }
    fn backward(&self, ctx: &mut BackwardCtx<'_, T>) {
        let (a, b) = (ctx.input(0), ctx.input(1));
        let Some(dy) = ctx.output_grad(0) else { return };
        let mut g = ctx.input_grads().into_iter();
        k::mul_backward(g.next().flatten(), g.next().flatten(), dy, a, b);
    }
    fn reads(&self) -> Reads {
        Reads::INPUTS
    }
}

struct ScaleOp(f64);

impl<T: Float> Op<T> for ScaleOp {
    fn name(&self) -> &'static str {
        "scale"
    }
    fn attributes(&self) -> String {
        format!("by {}", self.0)
    }
    fn backward(&self, ctx: &mut BackwardCtx<'_, T>) {
        let Some(dy) = ctx.output_grad(0) else { return };
        if let Some(dx) = ctx.input_grad(0) {
            k::scale_backward(dx, dy, T::from_f64(self.0));
        }
    }
    fn reads(&self) -> Reads {
        Reads::NOTHING
    }
}

impl<T: Float> Tape<'_, T> {
    /// c · x for a constant c.
    pub fn scale(&mut self, x: Var, c: f64) -> Var {
        let mut y = Tensor::zeros(self.shape(x).clone());
        k::scale_forward(&mut y.data, self.data(x), T::from_f64(c));
        self.record1(ScaleOp(c), &[x], y)
    }

    fn same_shape(&self, op: &str, a: Var, b: Var) {
        assert_eq!(self.shape(a), self.shape(b), "{op}: {a} is {} but {b} is {}", self.shape(a), self.shape(b));
    }
    /// a + b
    pub fn add(&mut self, a: Var, b: Var) -> Var {
        self.same_shape("add", a, b);
        let mut y = self.output_buffer(self.shape(a).clone()); // add_forward writes all of y
        k::add_forward(&mut y.data, self.data(a), self.data(b));
        self.record1(AddOp, &[a, b], y)
    }
    /// max(a + b, 0), written over a's buffer when a is a value the caller is done with
    /// and nothing else can read (`take_for_overwrite`; the backward reads the output
    /// only), else into a new one, a then released. The bits of `add` then `relu`.
    pub fn add_relu_consuming(&mut self, a: Var, b: Var) -> Var {
        if !self.fuses(crate::tape::Fused::AddRelu) {
            let sum = self.add(a, b);
            self.release(a);
            return self.activation_consuming(sum, ria_kernels::activation::Activation::Relu);
        }
        self.same_shape("add_relu", a, b);
        let y = match self.take_for_overwrite(a) {
            Some(mut y) => {
                k::add_relu_forward_inplace(&mut y.data, self.data(b));
                y
            }
            None => {
                let mut y = self.output_buffer(self.shape(a).clone()); // add_relu_forward writes all of y
                k::add_relu_forward(&mut y.data, self.data(a), self.data(b));
                y
            }
        };
        let out = self.record1(AddReluOp, &[a, b], y);
        self.release(a);
        out
    }
    /// a ⊙ b
    pub fn mul(&mut self, a: Var, b: Var) -> Var {
        self.same_shape("mul", a, b);
        let mut y = self.output_buffer(self.shape(a).clone()); // mul_forward writes all of y
        k::mul_forward(&mut y.data, self.data(a), self.data(b));
        self.record1(MulOp, &[a, b], y)
    }
}
