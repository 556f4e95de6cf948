//! Mean over one axis on the tape.

use crate::tape::{BackwardCtx, Op, Reads, Tape, Var};
use crate::tensor::Tensor;
use ria_kernels::reduce::{mean_axis_backward, mean_axis_forward, MeanAxisParams};
use ria_kernels::Float;

struct MeanOp {
    p: MeanAxisParams,
    axis: usize,
}

impl<T: Float> Op<T> for MeanOp {
    fn name(&self) -> &'static str {
        "mean"
    }
    fn attributes(&self) -> String {
        format!("axis {}", self.axis)
    }
    fn backward(&self, ctx: &mut BackwardCtx<'_, T>) {
        let Some(dy) = ctx.output_grad(0) else { return };
        if let Some(dx) = ctx.input_grad(0) {
            mean_axis_backward(dx, dy, &self.p);
        }
    }
    fn reads(&self) -> Reads {
        Reads::NOTHING
    }
}

impl<T: Float> Tape<'_, T> {
    /// The mean over `axis`, which disappears from the shape.
    pub fn mean(&mut self, x: Var, axis: usize) -> Var {
        let s = self.shape(x).clone();
        assert!(axis < s.rank(), "mean: axis {axis} of {s}");
        let (outer, len, inner) = s.around(axis);
        let p = MeanAxisParams { outer, axis: len, inner };
        let mut dims = s.dims().to_vec();
        dims.remove(axis);
        let mut y = Tensor::zeros(dims.as_slice());
        mean_axis_forward(&mut y.data, self.data(x), &p);
        self.record1(MeanOp { p, axis }, &[x], y)
    }
}
