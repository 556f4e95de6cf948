//! Linear layer: y = x Wᵀ + b over the last axis of x.

use crate::tape::{BackwardCtx, Op, Reads, Tape, Var};
use crate::tensor::Tensor;
use ria_kernels::linear::{linear_backward, linear_forward, LinearParams};
use ria_kernels::Float;

struct LinearOp(LinearParams);

impl<T: Float> Op<T> for LinearOp {
    fn name(&self) -> &'static str {
        "linear"
    }
    fn attributes(&self) -> String {
        let layout = if self.0.weight_transposed { ", weight stored [in, out]" } else { "" };
        format!("{} → {}{layout}", self.0.in_features, self.0.out_features)
    }
    fn macs(&self) -> u64 {
        (self.0.rows * self.0.in_features * self.0.out_features) as u64
    }
    fn backward(&self, ctx: &mut BackwardCtx<'_, T>) {
        let (x, w, par) = (ctx.input(0), ctx.input(1), ctx.par());
        let Some(dy) = ctx.output_grad(0) else { return };
        let mut g = ctx.input_grads().into_iter();
        let (dx, dw, db) = (g.next().flatten(), g.next().flatten(), g.next().flatten());
        linear_backward(dx, dw, db, dy, x, w, &self.0, par);
    }
    fn reads(&self) -> Reads {
        Reads::INPUTS
    }
}

impl<T: Float> Tape<'_, T> {
    /// x: [..., in], weight: [out, in], bias: [out] → [..., out]
    pub fn linear(&mut self, x: Var, weight: Var, bias: Option<Var>) -> Var {
        self.linear_in_layout(x, weight, bias, false)
    }

    /// The same layer with its weight stored transposed, `[in, out]` (a copy made once
    /// for decoding word by word; see kernels/linear.rs).
    pub fn linear_transposed(&mut self, x: Var, weight_t: Var, bias: Option<Var>) -> Var {
        self.linear_in_layout(x, weight_t, bias, true)
    }

    fn linear_in_layout(&mut self, x: Var, weight: Var, bias: Option<Var>, transposed: bool) -> Var {
        let (sx, sw) = (self.shape(x).clone(), self.shape(weight).clone());
        let layout = if transposed { "[in, out]" } else { "[out, in]" };
        assert_eq!(sw.rank(), 2, "linear: weight {sw} is not {layout}");
        let (out_features, in_features) = if transposed { (sw.dim(1), sw.dim(0)) } else { (sw.dim(0), sw.dim(1)) };
        assert_eq!(sx.dim(-1), in_features, "linear: input {sx} does not end in {in_features}");
        if let Some(b) = bias {
            assert_eq!(self.shape(b).dims(), &[out_features], "linear: bias is not [{out_features}]");
        }
        let p = LinearParams {
            weight_transposed: transposed,
            ..LinearParams::new(sx.numel() / in_features.max(1), in_features, out_features)
        };
        let mut dims = sx.dims().to_vec();
        *dims.last_mut().unwrap() = out_features;
        let mut y = Tensor::zeros(dims.as_slice());
        linear_forward(&mut y.data, self.data(x), self.data(weight), bias.map(|b| self.data(b)), &p, self.par());
        let mut inputs = vec![x, weight];
        inputs.extend(bias);
        self.record1(LinearOp(p), &inputs, y)
    }
}
