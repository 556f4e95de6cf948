//! Embedding lookup on the tape.

use crate::tape::{BackwardCtx, Op, Reads, Tape, Var};
use crate::tensor::Tensor;
use ria_kernels::embedding::{embedding_backward, embedding_forward};
use ria_kernels::Float;

struct EmbeddingOp {
    index: Vec<usize>, // [B]
    dim: usize,
}

impl<T: Float> Op<T> for EmbeddingOp {
    fn name(&self) -> &'static str {
        "embedding"
    }
    fn attributes(&self) -> String {
        format!("{} lookups", self.index.len())
    }
    fn backward(&self, ctx: &mut BackwardCtx<'_, T>) {
        let Some(dy) = ctx.output_grad(0) else { return };
        if let Some(dw) = ctx.input_grad(0) {
            embedding_backward(dw, dy, &self.index, self.dim);
        }
    }
    fn reads(&self) -> Reads {
        Reads::NOTHING
    }
}

impl<T: Float> Tape<'_, T> {
    /// weight: [V, D], index: B row numbers → [B, D]
    pub fn embedding(&mut self, weight: Var, index: &[usize]) -> Var {
        let s = self.shape(weight).clone();
        assert_eq!(s.rank(), 2, "embedding: table {s} is not [V, D]");
        let (vocab, dim) = (s.dim(0), s.dim(1));
        if let Some(&bad) = index.iter().find(|&&i| i >= vocab) {
            panic!("embedding: index {bad} outside the table of {vocab} rows");
        }
        let mut y = Tensor::zeros([index.len(), dim]);
        embedding_forward(&mut y.data, self.data(weight), index, dim);
        self.record1(EmbeddingOp { index: index.to_vec(), dim }, &[weight], y)
    }
}
