//! One word of decoding for a batch of rows (the images of a greedy batch, or the
//! hypotheses of a beam) as one kernel: what `Decoder::step` computes as eight tape ops,
//! with no value of its own allocated on the tape. Row b, with d the hidden size and d_e
//! the embedding size:
//!   alpha_b, a_b = attention(regions_b, h_b)          [S], [d]    (attention.rs)
//!   g_b   = σ(h_b W_gᵀ + b_g)   (gate on; else none)  [d]
//!   ctx_b = g_b ⊙ a_b           (gate off: a_b)       [d]
//!   x_b   = [ctx_b ; E(y_b)]                          [d + d_e]
//!   (h'_b, c'_b) = LSTMCell(x_b, (h_b, c_b))          [d], [d]    (lstm.rs)
//!   logits_b = h'_b W_outᵀ + b_out                    [V]
//! Each line is the kernel the tape op of that equation calls, with the same sizes and
//! layouts, so the values are those of the op-by-op step, bit for bit (the tests hold
//! them together). With `shared_regions` every row attends over the one image in
//! `regions` ([1, S, d]): beam search's hypotheses need no copies of it.

use crate::activation::sigmoid_forward;
use crate::attention::{attention_forward, AttentionParams};
use crate::elementwise::mul_forward;
use crate::embedding::embedding_forward;
use crate::linear::{linear_forward, LinearParams};
use crate::lstm::{lstm_cell_forward, LstmCellParams, LstmWeights};
use crate::{Float, Par};

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct StepParams {
    /// B: rows decoded side by side.
    pub batch: usize,
    pub regions: usize,
    /// d: the hidden size, and the size of a projected region.
    pub hidden: usize,
    /// d_e: the word embedding size.
    pub embed: usize,
    pub vocab: usize,
    pub gate: bool,
    /// regions is [1, S, d], the same image for every row (else [B, S, d]).
    pub shared_regions: bool,
    /// The LSTM's, the gate's and the output layer's weights are stored transposed,
    /// `[in, out]` (decoding's copies, linear.rs); the embedding never is.
    pub transposed: bool,
}

/// The decoder's weights, PyTorch's layouts (or transposed, see `StepParams`).
#[derive(Clone, Copy)]
pub struct StepWeights<'a, T> {
    pub lstm: LstmWeights<'a, T>,
    pub gate: Option<(&'a [T], &'a [T])>, // weight [d, d], bias [d]
    pub out_weight: &'a [T],              // [V, d] ([d, V] transposed)
    pub out_bias: &'a [T],                // [V]
    pub embed: &'a [T],                   // [V, d_e]
}

/// What one step writes, every element.
pub struct StepOutputs<'a, T> {
    pub h: &'a mut [T],            // [B, d]
    pub c: &'a mut [T],            // [B, d]
    pub alpha: &'a mut [T],        // [B, S]
    pub context: &'a mut [T],      // [B, d] after the gate
    pub gate: Option<&'a mut [T]>, // [B, d], with the gate on
    pub logits: &'a mut [T],       // [B, V]
}

/// One step for every row: `words[b]` is the word row b wrote last (<SOS> first).
pub fn decoder_step_forward<T: Float>(
    out: StepOutputs<'_, T>,
    regions: &[T], // [B, S, d], or [1, S, d] shared
    h: &[T],       // [B, d]
    c: &[T],       // [B, d]
    words: &[usize],
    w: &StepWeights<'_, T>,
    p: &StepParams,
    par: Par,
) {
    let (b, s, d, de) = (p.batch, p.regions, p.hidden, p.embed);
    let region_rows = if p.shared_regions { 1 } else { b };
    assert_eq!(regions.len(), region_rows * s * d, "decoder step: regions are not [{region_rows}, S, d]");
    assert!(h.len() == b * d && c.len() == b * d && words.len() == b, "decoder step: h, c or words are not [B, ·]");
    assert_eq!(out.gate.is_some(), p.gate, "decoder step: a gate output iff the gate is on");
    let linear =
        |inputs, outputs| LinearParams { weight_transposed: p.transposed, ..LinearParams::new(b, inputs, outputs) };

    // alpha, a = attention(regions, h): one image per row, or the one image for all rows.
    let mut attended = vec![T::ZERO; if p.gate { b * d } else { 0 }];
    let a = if p.gate { &mut attended[..] } else { &mut out.context[..] };
    if p.shared_regions {
        let one = AttentionParams { batch: 1, regions: s, dim: d };
        for ((a_b, alpha_b), h_b) in a.chunks_exact_mut(d).zip(out.alpha.chunks_exact_mut(s)).zip(h.chunks_exact(d)) {
            attention_forward(a_b, alpha_b, regions, h_b, &one);
        }
    } else {
        attention_forward(a, out.alpha, regions, h, &AttentionParams { batch: b, regions: s, dim: d });
    }
    // ctx = σ(h W_gᵀ + b_g) ⊙ a
    if let (Some(g), Some((gw, gb))) = (out.gate, w.gate) {
        let mut z = vec![T::ZERO; b * d];
        linear_forward(&mut z, h, gw, Some(gb), &linear(d, d), par);
        sigmoid_forward(g, &z);
        mul_forward(out.context, g, &attended);
    }
    // x = [ctx ; E(y)]
    let mut word = vec![T::ZERO; b * de];
    embedding_forward(&mut word, w.embed, words, de);
    let mut x = vec![T::ZERO; b * (d + de)];
    for ((row, ctx), e) in x.chunks_exact_mut(d + de).zip(out.context.chunks_exact(d)).zip(word.chunks_exact(de)) {
        row[..d].copy_from_slice(ctx);
        row[d..].copy_from_slice(e);
    }
    // (h', c') = LSTMCell(x, (h, c)), then the logits.
    let (mut gates, mut tanh_c) = (vec![T::ZERO; b * 4 * d], vec![T::ZERO; b * d]);
    let cell = LstmCellParams { batch: b, input_size: d + de, hidden_size: d, weights_transposed: p.transposed };
    lstm_cell_forward(out.h, out.c, &mut gates, &mut tanh_c, &x, h, c, &w.lstm, &cell, par);
    linear_forward(out.logits, out.h, w.out_weight, Some(w.out_bias), &linear(d, p.vocab), par);
}
