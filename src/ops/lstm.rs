//! One LSTM step on the tape.

use crate::tape::{BackwardCtx, Op, Reads, Tape, Var};
use crate::tensor::Tensor;
use ria_kernels::lstm::*;
use ria_kernels::Float;

/// The four parameters of an `nn.LSTMCell`, as tape values.
#[derive(Clone, Copy, Debug)]
pub struct LstmCellVars {
    pub weight_ih: Var, // [4H, I]
    pub weight_hh: Var, // [4H, H]
    pub bias_ih: Var,   // [4H]
    pub bias_hh: Var,   // [4H]
    /// The two weights are transposed copies, [I, 4H] and [H, 4H] (kernels/linear.rs).
    pub transposed: bool,
}

struct LstmCellOp<T> {
    p: LstmCellParams,
    gates: Vec<T>,  // [B, 4H] activated i, f, g, o
    tanh_c: Vec<T>, // [B, H]
}

impl<T: Float> Op<T> for LstmCellOp<T> {
    fn name(&self) -> &'static str {
        "lstm_cell"
    }
    fn attributes(&self) -> String {
        format!("input {} hidden {}", self.p.input_size, self.p.hidden_size)
    }
    fn macs(&self) -> u64 {
        (self.p.batch * 4 * self.p.hidden_size * (self.p.input_size + self.p.hidden_size)) as u64
    }
    fn backward(&self, ctx: &mut BackwardCtx<'_, T>) {
        let (x, h, c) = (ctx.input(0), ctx.input(1), ctx.input(2));
        let w = LstmWeights {
            weight_ih: ctx.input(3),
            weight_hh: ctx.input(4),
            bias_ih: ctx.input(5),
            bias_hh: ctx.input(6),
        };
        let (dh_out, dc_out, par) = (ctx.output_grad(0), ctx.output_grad(1), ctx.par());
        let mut g = ctx.input_grads().into_iter();
        let grads = LstmCellGrads {
            dx: g.next().flatten(),
            dh: g.next().flatten(),
            dc: g.next().flatten(),
            dweight_ih: g.next().flatten(),
            dweight_hh: g.next().flatten(),
            dbias_ih: g.next().flatten(),
            dbias_hh: g.next().flatten(),
        };
        lstm_cell_backward(grads, dh_out, dc_out, &self.gates, &self.tanh_c, x, h, c, &w, &self.p, par);
    }
    fn reads(&self) -> Reads {
        Reads::INPUTS
    }
}

impl<T: Float> Tape<'_, T> {
    /// x: [B, I], h and c: [B, H] → (h', c'), PyTorch's LSTMCell.
    pub fn lstm_cell(&mut self, x: Var, h: Var, c: Var, w: &LstmCellVars) -> (Var, Var) {
        let (sx, sh) = (self.shape(x).clone(), self.shape(h).clone());
        assert!(sx.rank() == 2 && sh.rank() == 2, "lstm_cell: input {sx} and state {sh} must be rank 2");
        let p = LstmCellParams {
            batch: sx.dim(0),
            input_size: sx.dim(1),
            hidden_size: sh.dim(1),
            weights_transposed: w.transposed,
        };
        let hs = p.hidden_size;
        assert_eq!(self.shape(c), &sh, "lstm_cell: cell state {} differs from hidden {sh}", self.shape(c));
        let (ih, hh) =
            if w.transposed { ([p.input_size, 4 * hs], [hs, 4 * hs]) } else { ([4 * hs, p.input_size], [4 * hs, hs]) };
        assert_eq!(self.shape(w.weight_ih).dims(), &ih, "lstm_cell: weight_ih is not {ih:?}");
        assert_eq!(self.shape(w.weight_hh).dims(), &hh, "lstm_cell: weight_hh is not {hh:?}");
        assert_eq!(self.shape(w.bias_ih).dims(), &[4 * hs], "lstm_cell: bias_ih is not [4H]");
        assert_eq!(self.shape(w.bias_hh).dims(), &[4 * hs], "lstm_cell: bias_hh is not [4H]");
        let (mut h_out, mut c_out) = (Tensor::zeros(sh.clone()), Tensor::zeros(sh.clone()));
        let (mut gates, mut tanh_c) = (vec![T::ZERO; p.batch * 4 * hs], vec![T::ZERO; p.batch * hs]);
        let weights = LstmWeights {
            weight_ih: self.data(w.weight_ih),
            weight_hh: self.data(w.weight_hh),
            bias_ih: self.data(w.bias_ih),
            bias_hh: self.data(w.bias_hh),
        };
        lstm_cell_forward(
            &mut h_out.data,
            &mut c_out.data,
            &mut gates,
            &mut tanh_c,
            self.data(x),
            self.data(h),
            self.data(c),
            &weights,
            &p,
            self.par(),
        );
        let inputs = [x, h, c, w.weight_ih, w.weight_hh, w.bias_ih, w.bias_hh];
        let out = self.record(LstmCellOp { p, gates, tanh_c }, &inputs, vec![h_out, c_out]);
        (out[0], out[1])
    }
}
