//! Concatenation and splitting along one axis on the tape.

use crate::tape::{BackwardCtx, Op, Reads, Tape, Var};
use crate::tensor::Tensor;
use ria_kernels::concat::*;
use ria_kernels::Float;

struct ConcatOp {
    axis_sizes: Vec<usize>,
    outer: usize,
    inner: usize,
}

impl<T: Float> Op<T> for ConcatOp {
    fn name(&self) -> &'static str {
        "concat"
    }
    fn attributes(&self) -> String {
        format!("sizes {:?}", self.axis_sizes)
    }
    fn backward(&self, ctx: &mut BackwardCtx<'_, T>) {
        let Some(dy) = ctx.output_grad(0) else { return };
        let mut grads = ctx.input_grads();
        concat_backward(&mut grads, dy, &self.axis_sizes, self.outer, self.inner);
    }
    fn reads(&self) -> Reads {
        Reads::NOTHING
    }
}

struct SplitOp {
    axis_sizes: Vec<usize>,
    outer: usize,
    inner: usize,
}

impl<T: Float> Op<T> for SplitOp {
    fn name(&self) -> &'static str {
        "split"
    }
    fn attributes(&self) -> String {
        format!("sizes {:?}", self.axis_sizes)
    }
    fn backward(&self, ctx: &mut BackwardCtx<'_, T>) {
        let dys: Vec<Option<&[T]>> = (0..self.axis_sizes.len()).map(|k| ctx.output_grad(k)).collect();
        if let Some(dx) = ctx.input_grad(0) {
            split_backward(dx, &dys, &self.axis_sizes, self.outer, self.inner);
        }
    }
    fn reads(&self) -> Reads {
        Reads::NOTHING
    }
}

impl<T: Float> Tape<'_, T> {
    /// Joins values that agree on every axis but `axis`.
    pub fn concat(&mut self, xs: &[Var], axis: usize) -> Var {
        let first = self.shape(xs[0]).clone();
        let (outer, _, inner) = first.around(axis);
        let mut axis_sizes = Vec::with_capacity(xs.len());
        for &x in xs {
            let s = self.shape(x);
            let same_elsewhere =
                s.rank() == first.rank() && (0..s.rank()).all(|d| d == axis || s.dims()[d] == first.dims()[d]);
            assert!(same_elsewhere, "concat: {s} and {first} differ off axis {axis}");
            axis_sizes.push(s.dims()[axis]);
        }
        let mut dims = first.dims().to_vec();
        dims[axis] = axis_sizes.iter().sum();
        let mut y = Tensor::zeros(dims.as_slice());
        let pieces: Vec<&[T]> = xs.iter().map(|&x| self.data(x)).collect();
        concat_forward(&mut y.data, &pieces, &axis_sizes, outer, inner);
        self.record1(ConcatOp { axis_sizes, outer, inner }, xs, y)
    }

    /// Cuts `axis` into consecutive pieces of the given sizes.
    pub fn split(&mut self, x: Var, axis: usize, sizes: &[usize]) -> Vec<Var> {
        let s = self.shape(x).clone();
        let (outer, len, inner) = s.around(axis);
        assert_eq!(sizes.iter().sum::<usize>(), len, "split: sizes {sizes:?} do not add up to axis {axis} of {s}");
        let mut outs: Vec<Tensor<T>> = sizes
            .iter()
            .map(|&a| {
                let mut dims = s.dims().to_vec();
                dims[axis] = a;
                Tensor::zeros(dims.as_slice())
            })
            .collect();
        {
            let mut slices: Vec<&mut [T]> = outs.iter_mut().map(|t| t.data.as_mut_slice()).collect();
            split_forward(&mut slices, self.data(x), sizes, outer, inner);
        }
        self.record(SplitOp { axis_sizes: sizes.to_vec(), outer, inner }, &[x], outs)
    }
}
