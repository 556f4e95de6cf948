//! Softmax over the last axis on the tape.

use crate::tape::{BackwardCtx, Op, Reads, Tape, Var};
use crate::tensor::Tensor;
use ria_kernels::softmax::{softmax_backward, softmax_forward};
use ria_kernels::Float;

struct SoftmaxOp {
    len: usize,
}

impl<T: Float> Op<T> for SoftmaxOp {
    fn name(&self) -> &'static str {
        "softmax"
    }
    fn backward(&self, ctx: &mut BackwardCtx<'_, T>) {
        let y = ctx.output(0);
        let Some(dy) = ctx.output_grad(0) else { return };
        if let Some(dx) = ctx.input_grad(0) {
            softmax_backward(dx, dy, y, self.len);
        }
    }
    fn reads(&self) -> Reads {
        Reads::OUTPUTS
    }
}

impl<T: Float> Tape<'_, T> {
    pub fn softmax(&mut self, x: Var) -> Var {
        let s = self.shape(x).clone();
        let len = s.dim(-1);
        let mut y = Tensor::zeros(s);
        softmax_forward(&mut y.data, self.data(x), len);
        self.record1(SoftmaxOp { len }, &[x], y)
    }
}
