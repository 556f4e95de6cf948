//! Seeded dropout on the tape. Layers call it only in training; evaluation skips it.

use crate::tape::{BackwardCtx, Op, Reads, Tape, Var};
use crate::tensor::Tensor;
use ria_kernels::dropout::{dropout_backward, dropout_forward};
use ria_kernels::Float;

struct DropoutOp<T> {
    p: f64,
    seed: u64,
    mask: Vec<T>, // like x: 0 or 1/(1−p)
}

impl<T: Float> Op<T> for DropoutOp<T> {
    fn name(&self) -> &'static str {
        "dropout"
    }
    fn attributes(&self) -> String {
        format!("p {} seed {}", self.p, self.seed)
    }
    fn backward(&self, ctx: &mut BackwardCtx<'_, T>) {
        let Some(dy) = ctx.output_grad(0) else { return };
        if let Some(dx) = ctx.input_grad(0) {
            dropout_backward(dx, dy, &self.mask);
        }
    }
    fn reads(&self) -> Reads {
        Reads::NOTHING
    }
}

impl<T: Float> Tape<'_, T> {
    /// Zeroes each element with probability p and scales the rest by 1/(1−p); the
    /// mask is a function of (seed, position) only.
    pub fn dropout(&mut self, x: Var, p: f64, seed: u64) -> Var {
        assert!((0.0..=1.0).contains(&p), "dropout: p = {p} outside [0, 1]");
        let mut y = Tensor::zeros(self.shape(x).clone());
        let mut mask = vec![T::ZERO; y.numel()];
        dropout_forward(&mut y.data, &mut mask, self.data(x), p, seed);
        self.record1(DropoutOp { p, seed, mask }, &[x], y)
    }
}
