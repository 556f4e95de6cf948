//! The reason decoder of Chen et al. (eqs. 1–5): an LSTM that writes the reasons word
//! by word, attending over the image regions at every step. Its equations are written
//! once, in kernels/src/decoder/equations.rs; this file builds the layers, starts the
//! state (eq. 1 and h_0, c_0) and runs a step or a whole sentence.
//!
//! Parameters live under `decoder.`: `proj`, `init_h`, `init_c`, `embed`, `lstm`,
//! `gate` (when enabled), `out`, with PyTorch's layouts.

mod reference;

use crate::nn::{Embedding, Linear, LstmCell};
use crate::params::ParamStore;
use crate::rng::Rng;
use crate::tape::{Tape, Var};
use crate::tensor::Tensor;
pub use ria_kernels::decoder::DecoderWeights;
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

/// What a decoding step attends with: the model's own attention, or an intervention that
/// replaces it (for the audit: does the sentence change when the attention does?). The
/// kernels' type (its variants' math is written there), with a permutation named by its
/// seed: `Permuted(seed)` moves α by the fixed derangement [`derangement`]`(seed, S)`,
/// the same for every image and step. Interventions compute on the values the tape
/// holds and record no op, so they belong on inference tapes only.
pub type Attend = ria_kernels::decoder::step::Attend<u64>;

/// A permutation of 0..n without fixed points (n > 1): Sattolo's algorithm, seeded.
pub fn derangement(seed: u64, n: usize) -> Vec<usize> {
    let mut p: Vec<usize> = (0..n).collect();
    let mut rng = Rng::new(seed);
    for i in (1..n).rev() {
        let j = rng.range(0, i - 1);
        p.swap(i, j);
    }
    p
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

    /// The decoder's weights as tape values, made once for a whole decoding: PyTorch's
    /// layouts, or (`transposed`) the LSTM's, the gate's and the output layer's weights
    /// as transposed copies (tape `transpose` ops; the embedding stays as it is). At a
    /// batch of a few rows faer packs a PyTorch-layout weight on every product, which
    /// costs as much as the product; a single row's products are matrix-vector ones,
    /// which read either layout in place (docs/performance.md, "The measurements behind
    /// the code"). The values are the same either way; only the bits of the products
    /// may differ.
    pub fn weights<T: Float>(&self, tape: &mut Tape<'_, T>, transposed: bool) -> DecoderWeights<Var> {
        let weight = |tape: &mut Tape<'_, T>, id| {
            let w = tape.param(id);
            if transposed {
                tape.transpose(w)
            } else {
                w
            }
        };
        let bias = |tape: &mut Tape<'_, T>, l: &Linear| {
            tape.param(l.bias.expect("the gate and output layers are built with a bias (Decoder::new)"))
        };
        DecoderWeights {
            weight_ih: weight(tape, self.lstm.weight_ih),
            weight_hh: weight(tape, self.lstm.weight_hh),
            bias_ih: tape.param(self.lstm.bias_ih),
            bias_hh: tape.param(self.lstm.bias_hh),
            gate: self.gate.as_ref().map(|g| (weight(tape, g.weight), bias(tape, g))),
            out_weight: weight(tape, self.out.weight),
            out_bias: bias(tape, &self.out),
            embed: tape.param(self.embed.weight),
            transposed,
        }
    }

    /// The weights a decoding of `rows` rows reads: transposed copies from two rows on,
    /// where the tape's mode serves `Fused::TransposedWeights` (see `weights`).
    pub fn decoding_weights<T: Float>(&self, tape: &mut Tape<'_, T>, rows: usize) -> DecoderWeights<Var> {
        let transposed = rows > 1 && tape.fuses(crate::tape::Fused::TransposedWeights);
        self.weights(tape, transposed)
    }

    /// One word for every row, on an inference tape: attend with h_{t−1} (or as `attend`
    /// says), feed [ctx ; E(previous word)], predict the next. One op, `decoder_step`
    /// (kernels/src/decoder/step.rs), whose outputs are every value of the step.
    pub fn step<T: Float>(
        &self,
        tape: &mut Tape<'_, T>,
        state: &mut DecoderState,
        previous: &[usize],
        weights: &DecoderWeights<Var>,
        attend: Attend,
    ) -> DecoderStep {
        let permutation = match attend {
            Attend::Permuted(seed) => derangement(seed, tape.shape(state.regions).dim(1)),
            _ => Vec::new(),
        };
        let attend = attend.with_permutation(|_| &permutation[..]);
        let step = tape.decoder_step(state.regions, state.h, state.c, previous, weights, attend);
        state.h = step.h;
        state.c = step.c;
        step
    }

    /// Teacher forcing: `inputs[t]` holds the B words fed at step t (the label shifted
    /// right, starting with `<SOS>`). Returns every step. All steps run as one op
    /// (kernels/src/decoder/mod.rs; the batch in groups, batch.rs), which batches over
    /// time every product that is not on the recurrence; the values are those of
    /// [`Decoder::teacher_forcing_reference`], up to the order of summation.
    pub fn teacher_forcing<T: Float>(
        &self,
        tape: &mut Tape<'_, T>,
        features: Var,
        inputs: &[Vec<usize>],
    ) -> Vec<DecoderStep> {
        if !tape.fuses(crate::tape::Fused::DecoderAsOneOp) {
            return self.teacher_forcing_reference(tape, features, inputs);
        }
        let state = self.start(tape, features);
        let weights = self.weights(tape, false);
        let steps = tape.decoder_teacher_forcing(state.regions, state.h, state.c, inputs, &weights);
        tape.release(state.regions);
        steps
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
