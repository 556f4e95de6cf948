//! The paper's attention of a decoder state over image regions, on the tape.

use crate::tape::{BackwardCtx, Op, Reads, Tape, Var};
use crate::tensor::Tensor;
use ria_kernels::attention::{
    attention_backward, attention_forward, attention_penalty_backward, attention_penalty_forward,
    attention_supervision_backward, attention_supervision_forward, AttentionParams,
};
use ria_kernels::Float;

struct AttentionOp(AttentionParams);

impl<T: Float> Op<T> for AttentionOp {
    fn name(&self) -> &'static str {
        "attention"
    }
    fn attributes(&self) -> String {
        format!("{} regions, scale 1/√{}", self.0.regions, self.0.dim)
    }
    fn macs(&self) -> u64 {
        (2 * self.0.batch * self.0.regions * self.0.dim) as u64
    }
    fn backward(&self, ctx: &mut BackwardCtx<'_, T>) {
        let (x, h, alpha) = (ctx.input(0), ctx.input(1), ctx.output(1));
        let (dctx, dalpha) = (ctx.output_grad(0), ctx.output_grad(1));
        let mut g = ctx.input_grads().into_iter();
        attention_backward(g.next().flatten(), g.next().flatten(), dctx, dalpha, x, h, alpha, &self.0);
    }
}

impl<T: Float> Tape<'_, T> {
    /// x: [B, S, D] region features, h: [B, D] decoder state →
    /// (context [B, D], alpha [B, S]) with alpha = softmax(x·h/√D) over regions.
    pub fn attention(&mut self, x: Var, h: Var) -> (Var, Var) {
        let (sx, sh) = (self.shape(x).clone(), self.shape(h).clone());
        assert!(sx.rank() == 3 && sh.rank() == 2, "attention: regions {sx} must be [B, S, D] and state {sh} [B, D]");
        let p = AttentionParams { batch: sx.dim(0), regions: sx.dim(1), dim: sx.dim(2) };
        assert_eq!(sh.dims(), &[p.batch, p.dim], "attention: state {sh} does not match regions {sx}");
        let mut ctx = Tensor::zeros([p.batch, p.dim]);
        let mut alpha = Tensor::zeros([p.batch, p.regions]);
        attention_forward(&mut ctx.data, &mut alpha.data, self.data(x), self.data(h), &p);
        let out = self.record(AttentionOp(p), &[x, h], vec![ctx, alpha]);
        (out[0], out[1])
    }
}

struct AttentionPenaltyOp {
    batch: usize,
    lambda: f64,
}

impl<T: Float> Op<T> for AttentionPenaltyOp {
    fn name(&self) -> &'static str {
        "attention_penalty"
    }
    fn attributes(&self) -> String {
        format!("λ {}", self.lambda)
    }
    fn backward(&self, ctx: &mut BackwardCtx<'_, T>) {
        let Some(dloss) = ctx.output_grad(0) else { return };
        let steps = ctx.input_grads().len();
        let alphas: Vec<&[T]> = (0..steps).map(|k| ctx.input(k)).collect();
        let mut grads = ctx.input_grads();
        attention_penalty_backward(&mut grads, dloss[0], &alphas, self.batch, self.lambda);
    }
    fn reads(&self) -> Reads {
        Reads::INPUTS
    }
}

impl<T: Float> Tape<'_, T> {
    /// λ/B · Σ_b Σ_s (1 − Σ_t α_t[b, s])² over the attention maps of every step (each [B, S]).
    pub fn attention_penalty(&mut self, alphas: &[Var], lambda: f64) -> Var {
        let shape = self.shape(alphas[0]).clone();
        assert_eq!(shape.rank(), 2, "attention_penalty: maps {shape} are not [B, S]");
        for &a in alphas {
            assert_eq!(self.shape(a), &shape, "attention_penalty: maps of different shapes");
        }
        let batch = shape.dim(0);
        let data: Vec<&[T]> = alphas.iter().map(|&a| self.data(a)).collect();
        let loss = attention_penalty_forward(&data, batch, lambda);
        self.record1(AttentionPenaltyOp { batch, lambda }, alphas, Tensor::scalar(loss))
    }
}

struct AttentionSupervisionOp<T> {
    batch: usize,
    lambda: f64,
    /// β: [T, B, S], zero rows where a word is not supervised.
    targets: Vec<T>,
}

impl<T: Float> Op<T> for AttentionSupervisionOp<T> {
    fn name(&self) -> &'static str {
        "attention_supervision"
    }
    fn attributes(&self) -> String {
        let supervised = self.targets.iter().filter(|&&b| b != T::ZERO).count();
        format!("λ {}, {supervised} target weights", self.lambda)
    }
    fn backward(&self, ctx: &mut BackwardCtx<'_, T>) {
        let Some(dloss) = ctx.output_grad(0) else { return };
        let steps = ctx.input_grads().len();
        let alphas: Vec<&[T]> = (0..steps).map(|k| ctx.input(k)).collect();
        let mut grads = ctx.input_grads();
        attention_supervision_backward(&mut grads, dloss[0], &alphas, &self.targets, self.batch, self.lambda);
    }
    fn reads(&self) -> Reads {
        Reads::INPUTS
    }
}

impl<T: Float> Tape<'_, T> {
    /// λ/B · Σ_t Σ_b Σ_s −β_t[b, s] log α_t[b, s] over the attention maps of every step
    /// (each [B, S]) against targets β: [T, B, S] (a row of zeros: that word is not
    /// supervised). Liu et al. 2017's attention supervision; see kernels/attention.rs.
    pub fn attention_supervision(&mut self, alphas: &[Var], targets: Tensor<T>, lambda: f64) -> Var {
        let shape = self.shape(alphas[0]).clone();
        assert_eq!(shape.rank(), 2, "attention_supervision: maps {shape} are not [B, S]");
        for &a in alphas {
            assert_eq!(self.shape(a), &shape, "attention_supervision: maps of different shapes");
        }
        let expected = [alphas.len(), shape.dim(0), shape.dim(1)];
        assert_eq!(targets.shape.dims(), &expected, "attention_supervision: targets are not [T, B, S]");
        let batch = shape.dim(0);
        let data: Vec<&[T]> = alphas.iter().map(|&a| self.data(a)).collect();
        let loss = attention_supervision_forward(&data, &targets.data, batch, lambda);
        let op = AttentionSupervisionOp { batch, lambda, targets: targets.data };
        self.record1(op, alphas, Tensor::scalar(loss))
    }
}
