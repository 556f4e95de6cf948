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
    /// a ⊙ b
    pub fn mul(&mut self, a: Var, b: Var) -> Var {
        self.same_shape("mul", a, b);
        let mut y = self.output_buffer(self.shape(a).clone()); // mul_forward writes all of y
        k::mul_forward(&mut y.data, self.data(a), self.data(b));
        self.record1(MulOp, &[a, b], y)
    }
}
