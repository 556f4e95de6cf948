//! Reshape (same data, new shape) and the transpose of the last two axes.

use crate::tape::{BackwardCtx, Op, Reads, Tape, Var};
use crate::tensor::{Shape, Tensor};
use ria_kernels::elementwise::accumulate;
use ria_kernels::layout::{transpose_backward, transpose_forward};
use ria_kernels::Float;

struct ReshapeOp;

impl<T: Float> Op<T> for ReshapeOp {
    fn name(&self) -> &'static str {
        "reshape"
    }
    fn backward(&self, ctx: &mut BackwardCtx<'_, T>) {
        let Some(dy) = ctx.output_grad(0) else { return };
        if let Some(dx) = ctx.input_grad(0) {
            accumulate(dx, dy);
        }
    }
    fn reads(&self) -> Reads {
        Reads::NOTHING
    }
}

struct TransposeOp {
    batch: usize,
    rows: usize,
    cols: usize,
}

impl<T: Float> Op<T> for TransposeOp {
    fn name(&self) -> &'static str {
        "transpose"
    }
    fn backward(&self, ctx: &mut BackwardCtx<'_, T>) {
        let Some(dy) = ctx.output_grad(0) else { return };
        if let Some(dx) = ctx.input_grad(0) {
            transpose_backward(dx, dy, self.batch, self.rows, self.cols);
        }
    }
    fn reads(&self) -> Reads {
        Reads::NOTHING
    }
}

impl<T: Float> Tape<'_, T> {
    /// The same values, row-major, under a shape with as many elements.
    pub fn reshape(&mut self, x: Var, shape: impl Into<Shape>) -> Var {
        let shape = shape.into();
        assert_eq!(shape.numel(), self.shape(x).numel(), "reshape: {} into {shape}", self.shape(x));
        let y = Tensor::from_vec(shape, self.data(x).to_vec());
        self.record1(ReshapeOp, &[x], y)
    }

    /// [..., rows, cols] → [..., cols, rows]
    pub fn transpose(&mut self, x: Var) -> Var {
        let s = self.shape(x).clone();
        assert!(s.rank() >= 2, "transpose: {s} has fewer than two axes");
        let (rows, cols) = (s.dim(-2), s.dim(-1));
        let batch = s.numel() / (rows * cols).max(1);
        let mut dims = s.dims().to_vec();
        let r = dims.len();
        dims.swap(r - 2, r - 1);
        let mut y = Tensor::zeros(dims.as_slice());
        transpose_forward(&mut y.data, self.data(x), batch, rows, cols);
        self.record1(TransposeOp { batch, rows, cols }, &[x], y)
    }
}
