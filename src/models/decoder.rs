//! The reason decoder of Chen et al. (eqs. 1–5): an LSTM that writes the reasons word
//! by word, attending over the image regions at every step.
//!
//!   x    = X W_projᵀ                                   [B, S, d]   (eq. 1, no bias)
//!   h_0  = init_h(mean_s X),  c_0 = init_c(mean_s X)   [B, d]   (or zeros, see InitState)
//!   A_t  = softmax_s(x · h_{t−1} / √d)                 [B, S]      (eq. 2)
//!   ctx_t = Σ_s A_t,s x_s                               [B, d]      (eq. 3)
//!   ctx_t ← σ(W_g h_{t−1} + b_g) ⊙ ctx_t               (optional gate, eq. 5)
//!   (h_t, c_t) = LSTMCell([ctx_t ; E(y_{t−1})], (h_{t−1}, c_{t−1}))
//!   logits_t = W_out h_t + b_out                        [B, V]
//!
//! Parameters live under `decoder.`: `proj`, `init_h`, `init_c`, `embed`, `lstm`,
//! `gate` (when enabled), `out`, with PyTorch's layouts.

use crate::nn::{Embedding, Linear, LstmCell};
use crate::ops::decoder::{DecoderVars, StepVars};
use crate::ops::LstmCellVars;
use crate::params::ParamStore;
use crate::rng::Rng;
use crate::tape::{Fused, Tape, Var};
use crate::tensor::Tensor;
use ria_kernels::Float;

/// Where the LSTM's first state comes from.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum InitState {
    /// h_0 = init_h(mean_s X), c_0 = init_c(mean_s X): the paper's (and Show, Attend and
    /// Tell's) choice, which gives the decoder a view of the whole image besides attention.
    #[default]
    Mean,
    /// h_0 = c_0 = 0: the attention's context is the decoder's only way to the image
    /// (the first word then attends uniformly, since its scores x · h_0 are all zero).
    Zeros,
}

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
    pub init_state: InitState,
}

#[derive(Clone, Debug)]
pub struct Decoder {
    pub cfg: DecoderConfig,
    pub proj: Linear,
    /// init_h and init_c, with `InitState::Mean` only.
    pub init: Option<(Linear, Linear)>,
    pub embed: Embedding,
    pub lstm: LstmCell,
    pub gate: Option<Linear>,
    pub out: Linear,
}

/// What one decoding step produced, every piece a tape value an auditor can read: h, c,
/// the attention map alpha [B, S], the context after the gate, the gate, the logits.
/// (The one-op decoder's outputs are these too.)
pub use crate::ops::decoder::DecoderStepVars as DecoderStep;

/// The decoder's weights for decoding word by word ([`Decoder::step_weights`]): the
/// gate's, LSTM's and output layer's weights transposed, the biases as they are.
#[derive(Clone, Copy, Debug)]
pub struct StepWeights {
    pub lstm: LstmCellVars,
    pub gate: Option<(Var, Option<Var>)>,
    pub out: (Var, Option<Var>),
}

/// What a decoding step attends with: the model's own attention, or an intervention that
/// replaces it (for the audit: does the sentence change when the attention does?).
/// Interventions compute on the values the tape holds and record no op, so they belong
/// on inference tapes only.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum Attend {
    #[default]
    Model,
    /// α = 1/S over every region: the context is the mean region.
    Uniform,
    /// The model's α moved to other regions by a fixed derangement π of the S regions
    /// (Sattolo's shuffle seeded with `seed`, the same for every image and step):
    /// α'_s = α_{π(s)}, and the context is Σ_s α'_s x_s.
    Permuted { seed: u64 },
    /// The context the LSTM reads (after the gate) is zero.
    ZeroContext,
}

impl Attend {
    /// A permutation of 0..n without fixed points (n > 1): Sattolo's algorithm.
    pub fn derangement(seed: u64, n: usize) -> Vec<usize> {
        let mut p: Vec<usize> = (0..n).collect();
        let mut rng = Rng::new(seed);
        for i in (1..n).rev() {
            let j = rng.range(0, i - 1);
            p.swap(i, j);
        }
        p
    }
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
            init: (cfg.init_state == InitState::Mean).then(|| {
                let init_h = Linear::new(store, &format!("{prefix}.init_h"), f, d, true, rng);
                (init_h, Linear::new(store, &format!("{prefix}.init_c"), f, d, true, rng))
            }),
            embed: Embedding::new(store, &format!("{prefix}.embed"), v, de, rng),
            lstm: LstmCell::new(store, &format!("{prefix}.lstm"), d + de, d, rng),
            gate: cfg.gate.then(|| Linear::new(store, &format!("{prefix}.gate"), d, d, true, rng)),
            out: Linear::new(store, &format!("{prefix}.out"), d, v, true, rng),
        }
    }

    /// features X: [B, S, f] → the projected regions and (h_0, c_0).
    pub fn start<T: Float>(&self, tape: &mut Tape<'_, T>, features: Var) -> DecoderState {
        let (h, c) = match &self.init {
            Some((init_h, init_c)) => {
                let mean = tape.mean(features, 1);
                let h = init_h.forward(tape, mean);
                let c = init_c.forward(tape, mean);
                tape.release(mean);
                (h, c)
            }
            None => {
                let shape = [tape.shape(features).dim(0), self.cfg.hidden];
                (tape.input(Tensor::zeros(shape)), tape.input(Tensor::zeros(shape)))
            }
        };
        let regions = self.proj.forward(tape, features);
        DecoderState { regions, h, c }
    }

    /// One word: attend with h_{t−1}, feed [ctx ; E(previous word)], predict the next.
    pub fn step<T: Float>(&self, tape: &mut Tape<'_, T>, state: &mut DecoderState, previous: &[usize]) -> DecoderStep {
        self.step_attending(tape, state, previous, None, Attend::Model)
    }

    /// The gate's, the LSTM's and the output layer's weights as transposed copies, made
    /// once (tape `transpose` ops) for decoding word by word: at a batch of one image or
    /// a few beams, faer packs a PyTorch-layout weight on every product, and that cost as
    /// much as the product (kernels/linear.rs). Pass them to [`Decoder::step_attending`].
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
    /// same values; only where the products read their weights from differs), attending
    /// as `attend` says.
    pub fn step_attending<T: Float>(
        &self,
        tape: &mut Tape<'_, T>,
        state: &mut DecoderState,
        previous: &[usize],
        weights: Option<&StepWeights>,
        attend: Attend,
    ) -> DecoderStep {
        // One op for the whole step (kernels/decoder/step.rs, the same values) where no
        // one reads the values between the equations: not on a recording tape, not while
        // `ria trace` names every layer's output, not with an intervention.
        if tape.fuses(Fused::DecoderStep) && attend == Attend::Model {
            let vars = self.step_vars(tape, weights);
            let step = tape.decoder_step(state.regions, state.h, state.c, previous, &vars);
            state.h = step.h;
            state.c = step.c;
            return step;
        }
        let (mut context, alpha) = self.attend(tape, state, attend);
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
        if attend == Attend::ZeroContext {
            tape.release(context);
            context = tape.input(Tensor::zeros([previous.len(), self.cfg.hidden]));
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

    /// The weights of the one-op step (`Tape::decoder_step`): the transposed copies when
    /// given, else the parameters in PyTorch's layouts.
    fn step_vars<T: Float>(&self, tape: &mut Tape<'_, T>, weights: Option<&StepWeights>) -> StepVars {
        let with_bias =
            |(w, b): (Var, Option<Var>)| (w, b.expect("the gate and output layers have a bias (Decoder::new)"));
        let param =
            |tape: &mut Tape<'_, T>, l: &Linear| with_bias((tape.param(l.weight), l.bias.map(|b| tape.param(b))));
        let embed = tape.param(self.embed.weight);
        match weights {
            Some(w) => StepVars { lstm: w.lstm, gate: w.gate.map(with_bias), out: with_bias(w.out), embed },
            None => StepVars {
                lstm: LstmCellVars {
                    weight_ih: tape.param(self.lstm.weight_ih),
                    weight_hh: tape.param(self.lstm.weight_hh),
                    bias_ih: tape.param(self.lstm.bias_ih),
                    bias_hh: tape.param(self.lstm.bias_hh),
                    transposed: false,
                },
                gate: self.gate.as_ref().map(|g| param(tape, g)),
                out: param(tape, &self.out),
                embed,
            },
        }
    }

    /// The context [B, d] and attention map [B, S] of one step: eqs. 2–3, or an
    /// intervention's replacement (see [`Attend`]).
    fn attend<T: Float>(&self, tape: &mut Tape<'_, T>, state: &DecoderState, attend: Attend) -> (Var, Var) {
        let (context, alpha) = match attend {
            Attend::Uniform => {
                let shape = tape.shape(state.regions).clone();
                let (b, s) = (shape.dim(0), shape.dim(1));
                let alpha = tape.input(Tensor::full([b, s], T::ONE / T::from_usize(s)));
                return (tape.mean(state.regions, 1), alpha);
            }
            _ => tape.attention(state.regions, state.h),
        };
        let Attend::Permuted { seed } = attend else { return (context, alpha) };
        assert!(!tape.is_recording(), "attention interventions are for inference tapes");
        let shape = tape.shape(state.regions).clone();
        let (b, s, d) = (shape.dim(0), shape.dim(1), shape.dim(2));
        let pi = Attend::derangement(seed, s);
        let (x, a) = (tape.data(state.regions), tape.data(alpha));
        let mut permuted = vec![T::ZERO; b * s];
        let mut mixed = vec![T::ZERO; b * d];
        for i in 0..b {
            for r in 0..s {
                let w = a[i * s + pi[r]];
                permuted[i * s + r] = w;
                for (c, &v) in mixed[i * d..(i + 1) * d].iter_mut().zip(&x[(i * s + r) * d..(i * s + r + 1) * d]) {
                    *c += w * v;
                }
            }
        }
        tape.release(context);
        tape.release(alpha);
        (tape.input(Tensor::from_vec([b, d], mixed)), tape.input(Tensor::from_vec([b, s], permuted)))
    }

    /// Teacher forcing: `inputs[t]` holds the B words fed at step t (the label shifted
    /// right, starting with <SOS>). Returns every step. All steps run as one op
    /// (kernels/src/decoder/mod.rs; the batch in groups, batch.rs), which batches over
    /// time every product that is not on the recurrence; the values are those of
    /// [`Decoder::teacher_forcing_stepwise`].
    pub fn teacher_forcing<T: Float>(
        &self,
        tape: &mut Tape<'_, T>,
        features: Var,
        inputs: &[Vec<usize>],
    ) -> Vec<DecoderStep> {
        let state = self.start(tape, features);
        let vars = self.vars(tape);
        let steps = tape.decoder_teacher_forcing(state.regions, state.h, state.c, inputs, &vars);
        tape.release(state.regions);
        steps
    }

    /// The weights the one-op decoder reads, as tape values.
    fn vars<T: Float>(&self, tape: &mut Tape<'_, T>) -> DecoderVars {
        let param = |tape: &mut Tape<'_, T>, l: &Linear| {
            (
                tape.param(l.weight),
                tape.param(l.bias.expect("the gate and output layers are built with a bias (Decoder::new)")),
            )
        };
        let (out_weight, out_bias) = param(tape, &self.out);
        DecoderVars {
            weight_ih: tape.param(self.lstm.weight_ih),
            weight_hh: tape.param(self.lstm.weight_hh),
            bias_ih: tape.param(self.lstm.bias_ih),
            bias_hh: tape.param(self.lstm.bias_hh),
            gate: self.gate.as_ref().map(|g| param(tape, g)),
            out_weight,
            out_bias,
            embed: tape.param(self.embed.weight),
        }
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
        let sum = tape.cross_entropy_ignoring(all, &flat, ignore_index, crate::ops::loss::Reduction::Sum);
        tape.scale(sum, 1.0 / batch as f64)
    }
}
