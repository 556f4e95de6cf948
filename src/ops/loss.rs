//! Cross-entropy with log-softmax over class indices, on the tape.

use crate::tape::{BackwardCtx, Op, Reads, Tape, Var};
use crate::tensor::Tensor;
pub use ria_kernels::loss::Reduction;
use ria_kernels::loss::{cross_entropy_backward, cross_entropy_forward};
use ria_kernels::Float;

struct CrossEntropyOp<T> {
    probs: Vec<T>,    // [N, C] softmax of the logits
    target: Vec<i64>, // [N]
    classes: usize,
    ignore_index: i64,
    kept: usize,
    reduction: Reduction,
}

impl<T: Float> Op<T> for CrossEntropyOp<T> {
    fn name(&self) -> &'static str {
        "cross_entropy"
    }
    fn attributes(&self) -> String {
        format!(
            "{:?} over {} of {} targets (ignore_index {})",
            self.reduction,
            self.kept,
            self.target.len(),
            self.ignore_index
        )
    }
    fn backward(&self, ctx: &mut BackwardCtx<'_, T>) {
        let Some(dloss) = ctx.output_grad(0) else {
            return;
        };
        if let Some(dlogits) = ctx.input_grad(0) {
            cross_entropy_backward(
                dlogits,
                dloss[0],
                &self.probs,
                &self.target,
                self.classes,
                self.ignore_index,
                self.kept,
                self.reduction,
            );
        }
    }
    fn reads(&self) -> Reads {
        Reads::NOTHING
    }
}

impl<T: Float> Tape<'_, T> {
    /// logits: [N, C], target: N class indices (or `ignore_index`) → scalar mean loss.
    pub fn cross_entropy(&mut self, logits: Var, target: &[i64], ignore_index: i64) -> Var {
        self.cross_entropy_ignoring(logits, target, ignore_index, Reduction::Mean)
    }

    /// Cross-entropy with the reduction chosen: mean or sum over the kept rows.
    pub fn cross_entropy_ignoring(
        &mut self,
        logits: Var,
        target: &[i64],
        ignore_index: i64,
        reduction: Reduction,
    ) -> Var {
        let s = self.shape(logits).clone();
        assert_eq!(s.rank(), 2, "cross_entropy: logits {s} are not [N, C]");
        assert_eq!(s.dim(0), target.len(), "cross_entropy: {} targets for logits {s}", target.len());
        let classes = s.dim(1);
        if let Some(&bad) = target.iter().find(|&&t| t != ignore_index && (t < 0 || t as usize >= classes)) {
            panic!("cross_entropy: target {bad} outside [0, {classes})");
        }
        let mut probs = vec![T::ZERO; s.numel()];
        let (loss, kept) =
            cross_entropy_forward(&mut probs, self.data(logits), target, classes, ignore_index, reduction);
        let op = CrossEntropyOp { probs, target: target.to_vec(), classes, ignore_index, kept, reduction };
        self.record1(op, &[logits], Tensor::scalar(loss))
    }
}
