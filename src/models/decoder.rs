//! The reason decoder of Chen et al. (eqs. 1–5): an LSTM that writes the reasons word
//! by word, attending over the image regions at every step.
//!
//!   x    = X W_projᵀ                                   [B, S, d]   (eq. 1, no bias)
//!   h_0  = init_h(mean_s X),  c_0 = init_c(mean_s X)   [B, d]
//!   A_t  = softmax_s(x · h_{t−1} / √d)                 [B, S]      (eq. 2)
//!   ctx_t = Σ_s A_t,s x_s                               [B, d]      (eq. 3)
//!   ctx_t ← σ(W_g h_{t−1} + b_g) ⊙ ctx_t               (optional gate, eq. 5)
//!   (h_t, c_t) = LSTMCell([ctx_t ; E(y_{t−1})], (h_{t−1}, c_{t−1}))
//!   logits_t = W_out h_t + b_out                        [B, V]
//!
//! Parameters live under `decoder.`: `proj`, `init_h`, `init_c`, `embed`, `lstm`,
//! `gate` (when enabled), `out`, with PyTorch's layouts.

use crate::nn::{Embedding, Linear, LstmCell};
use crate::ops::decoder::DecoderVars;
use crate::ops::LstmCellVars;
use crate::params::ParamStore;
use crate::rng::Rng;
use crate::tape::{Tape, Var};
use ria_kernels::Float;

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct DecoderConfig {
    /// f: channels of the encoder's feature map.
    pub feature_dim: usize,
    /// d: the LSTM's hidden size (and the projected region size).
    pub hidden: usize,
    /// d_e: the word embedding size.
    pub embed: usize,
    pub vocab: usize,
    /// The input gate of eq. 5.
    pub gate: bool,
}

#[derive(Clone, Debug)]
pub struct Decoder {
    pub cfg: DecoderConfig,
    pub proj: Linear,
    pub init_h: Linear,
    pub init_c: Linear,
    pub embed: Embedding,
    pub lstm: LstmCell,
    pub gate: Option<Linear>,
    pub out: Linear,
}

/// What one decoding step produced, every piece a tape value an auditor can read.
#[derive(Clone, Copy, Debug)]
pub struct DecoderStep {
    pub h: Var,            // [B, d]
    pub c: Var,            // [B, d]
    pub alpha: Var,        // [B, S] attention over regions
    pub context: Var,      // [B, d] after the gate
    pub gate: Option<Var>, // [B, d]
    pub logits: Var,       // [B, V]
}

/// The decoder's weights for decoding word by word ([`Decoder::step_weights`]): the
/// gate's, LSTM's and output layer's weights transposed, the biases as they are.
#[derive(Clone, Copy, Debug)]
pub struct StepWeights {
    pub lstm: LstmCellVars,
    pub gate: Option<(Var, Option<Var>)>,
    pub out: (Var, Option<Var>),
}

/// The decoder's state between steps.
#[derive(Clone, Copy, Debug)]
pub struct DecoderState {
    /// Projected regions x: [B, S, d].
    pub regions: Var,
    pub h: Var,
    pub c: Var,
}

impl Decoder {
    pub fn new<T: Float>(store: &mut ParamStore<T>, prefix: &str, cfg: DecoderConfig, rng: &mut Rng) -> Self {
        let (f, d, de, v) = (cfg.feature_dim, cfg.hidden, cfg.embed, cfg.vocab);
        Decoder {
            cfg,
            proj: Linear::new(store, &format!("{prefix}.proj"), f, d, false, rng),
            init_h: Linear::new(store, &format!("{prefix}.init_h"), f, d, true, rng),
            init_c: Linear::new(store, &format!("{prefix}.init_c"), f, d, true, rng),
            embed: Embedding::new(store, &format!("{prefix}.embed"), v, de, rng),
            lstm: LstmCell::new(store, &format!("{prefix}.lstm"), d + de, d, rng),
            gate: cfg.gate.then(|| Linear::new(store, &format!("{prefix}.gate"), d, d, true, rng)),
            out: Linear::new(store, &format!("{prefix}.out"), d, v, true, rng),
        }
    }

    /// features X: [B, S, f] → the projected regions and (h_0, c_0).
    pub fn start<T: Float>(&self, tape: &mut Tape<'_, T>, features: Var) -> DecoderState {
        let mean = tape.mean(features, 1);
        let h = self.init_h.forward(tape, mean);
        let c = self.init_c.forward(tape, mean);
        tape.release(mean);
        let regions = self.proj.forward(tape, features);
        DecoderState { regions, h, c }
    }

    /// One word: attend with h_{t−1}, feed [ctx ; E(previous word)], predict the next.
    pub fn step<T: Float>(&self, tape: &mut Tape<'_, T>, state: &mut DecoderState, previous: &[usize]) -> DecoderStep {
        self.step_with(tape, state, previous, None)
    }

    /// The gate's, the LSTM's and the output layer's weights as transposed copies, made
    /// once (tape `transpose` ops) for decoding word by word: at a batch of one image or
    /// a few beams, faer packs a PyTorch-layout weight on every product, and that cost as
    /// much as the product (kernels/linear.rs). Pass them to [`Decoder::step_with`].
    pub fn step_weights<T: Float>(&self, tape: &mut Tape<'_, T>) -> StepWeights {
        let transposed = |tape: &mut Tape<'_, T>, id| {
            let w = tape.param(id);
            tape.transpose(w)
        };
        let linear = |tape: &mut Tape<'_, T>, l: &Linear| (transposed(tape, l.weight), l.bias.map(|b| tape.param(b)));
        StepWeights {
            lstm: LstmCellVars {
                weight_ih: transposed(tape, self.lstm.weight_ih),
                weight_hh: transposed(tape, self.lstm.weight_hh),
                bias_ih: tape.param(self.lstm.bias_ih),
                bias_hh: tape.param(self.lstm.bias_hh),
                transposed: true,
            },
            gate: self.gate.as_ref().map(|g| linear(tape, g)),
            out: linear(tape, &self.out),
        }
    }

    /// [`Decoder::step`], with the weights of [`Decoder::step_weights`] when given (the
    /// same values; only where the products read their weights from differs).
    pub fn step_with<T: Float>(
        &self,
        tape: &mut Tape<'_, T>,
        state: &mut DecoderState,
        previous: &[usize],
        weights: Option<&StepWeights>,
    ) -> DecoderStep {
        let (mut context, alpha) = tape.attention(state.regions, state.h);
        let gate = self.gate.as_ref().map(|g| {
            let z = match weights.and_then(|w| w.gate) {
                Some((wt, b)) => tape.linear_transposed(state.h, wt, b),
                None => g.forward(tape, state.h),
            };
            tape.sigmoid(z)
        });
        if let Some(g) = gate {
            context = tape.mul(g, context);
        }
        let word = self.embed.forward(tape, previous);
        let input = tape.concat(&[context, word], 1);
        let (h, c) = match weights {
            Some(w) => tape.lstm_cell(input, state.h, state.c, &w.lstm),
            None => self.lstm.forward(tape, input, state.h, state.c),
        };
        let logits = match weights {
            Some(&StepWeights { out: (wt, b), .. }) => tape.linear_transposed(h, wt, b),
            None => self.out.forward(tape, h),
        };
        state.h = h;
        state.c = c;
        DecoderStep { h, c, alpha, context, gate, logits }
    }

    /// Teacher forcing: `inputs[t]` holds the B words fed at step t (the label shifted
    /// right, starting with <SOS>). Returns every step. All steps run as one op
    /// (kernels/decoder.rs), which batches over time every product that is not on the
    /// recurrence; the values are those of [`Decoder::teacher_forcing_stepwise`].
    pub fn teacher_forcing<T: Float>(
        &self,
        tape: &mut Tape<'_, T>,
        features: Var,
        inputs: &[Vec<usize>],
    ) -> Vec<DecoderStep> {
        let state = self.start(tape, features);
        let param = |tape: &mut Tape<'_, T>, l: &Linear| {
            (
                tape.param(l.weight),
                tape.param(l.bias.expect("the gate and output layers are built with a bias (Decoder::new)")),
            )
        };
        let (out_weight, out_bias) = param(tape, &self.out);
        let vars = DecoderVars {
            weight_ih: tape.param(self.lstm.weight_ih),
            weight_hh: tape.param(self.lstm.weight_hh),
            bias_ih: tape.param(self.lstm.bias_ih),
            bias_hh: tape.param(self.lstm.bias_hh),
            gate: self.gate.as_ref().map(|g| param(tape, g)),
            out_weight,
            out_bias,
            embed: tape.param(self.embed.weight),
        };
        let steps = tape.decoder_teacher_forcing(state.regions, state.h, state.c, inputs, &vars);
        tape.release(state.regions);
        steps
            .into_iter()
            .map(|s| DecoderStep { h: s.h, c: s.c, alpha: s.alpha, context: s.context, gate: s.gate, logits: s.logits })
            .collect()
    }

    /// Teacher forcing as T calls of [`Decoder::step`], one tape op per equation: the
    /// reference `teacher_forcing` is tested against, and the path decoding takes.
    pub fn teacher_forcing_stepwise<T: Float>(
        &self,
        tape: &mut Tape<'_, T>,
        features: Var,
        inputs: &[Vec<usize>],
    ) -> Vec<DecoderStep> {
        let mut state = self.start(tape, features);
        inputs.iter().map(|words| self.step(tape, &mut state, words)).collect()
    }

    /// The paper's eq. 4, averaged over the batch: (1/B) Σ_b Σ_t −log p(y_t | …), the steps'
    /// logits against `targets[t]` (B word indices each). Targets equal to `ignore_index`
    /// (the padding, by default) are left out of the sum; pass an index no target uses
    /// (e.g. −1) to include the padding, the paper's literal fixed-length setup.
    pub fn loss<T: Float>(
        &self,
        tape: &mut Tape<'_, T>,
        steps: &[DecoderStep],
        targets: &[Vec<i64>],
        ignore_index: i64,
    ) -> Var {
        let logits: Vec<Var> = steps.iter().map(|s| s.logits).collect();
        let all = tape.concat(&logits, 0); // [T·B, V], time-major
        let flat: Vec<i64> = targets.iter().flatten().copied().collect();
        let batch = targets.first().map_or(1, |t| t.len()).max(1);
        let sum = tape.cross_entropy_with(all, &flat, ignore_index, crate::ops::loss::Reduction::Sum);
        tape.scale(sum, 1.0 / batch as f64)
    }
}
