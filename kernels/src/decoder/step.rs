//! One word of decoding for a batch of rows (the images of a greedy batch, or the
//! hypotheses of a beam) as one kernel: one step of the equations in equations.rs,
//! writing every intermediate value a reader may ask for (h, c, the attention map, the
//! gate, the context, the logits). The op-by-op decoder (src/models/decoder/reference.rs)
//! computes the same values with a tape op for each product and activation, bit for
//! bit; the tests hold them together. With `shared_regions` every row attends over the
//! one image in `regions` ([1, S, d]): beam search's hypotheses need no copies of it.
//! [`Attend`] replaces the attention for the audit's interventions.

use super::equations::{gate_forward, lstm_input_context, lstm_input_words};
use super::DecoderWeights;
use crate::attention::{attention_forward, AttentionParams};
use crate::linear::{linear_forward, LinearParams};
use crate::lstm::{lstm_cell_forward, LstmCellParams, LstmWeights};
use crate::matmul::MatView;
use crate::reduce::{mean_axis_forward, MeanAxisParams};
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
}

/// What a step attends with: the model's attention (eqs. 2–3), or an intervention in
/// its place, which the gate and the LSTM then read as they would the model's. `P`
/// names the permutation: π itself here (`Attend<&[usize]>`), its seed above the
/// kernels (src/models/decoder, which draws π from it).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum Attend<P> {
    #[default]
    Model,
    /// alpha = 1/S over every region: the context is the mean region.
    Uniform,
    /// The model's alpha moved by a permutation π of the S regions:
    /// alpha'_s = alpha_{π(s)}, and the context is Σ_s alpha'_s x_s
    /// ([`permuted_attention`]).
    Permuted(P),
    /// The context the LSTM reads (after the gate) is zero.
    ZeroContext,
}

impl<P> Attend<P> {
    /// The same attention with the permutation's name mapped by `f`.
    pub fn with_permutation<Q>(self, f: impl FnOnce(P) -> Q) -> Attend<Q> {
        match self {
            Attend::Model => Attend::Model,
            Attend::Uniform => Attend::Uniform,
            Attend::Permuted(p) => Attend::Permuted(f(p)),
            Attend::ZeroContext => Attend::ZeroContext,
        }
    }
}

/// One row of the permuted intervention: alpha [S] (the model's, overwritten with
/// alpha'_s = alpha_{π(s)}) and the context a [d] = Σ_s alpha'_s x_s over the image's
/// regions x [S, d], summed in order of s.
pub fn permuted_attention<T: Float>(a: &mut [T], alpha: &mut [T], image: &[T], pi: &[usize]) {
    assert_eq!(pi.len(), alpha.len(), "permuted attention: the permutation is not of the {} regions", alpha.len());
    let model = alpha.to_vec();
    for (moved, &from) in alpha.iter_mut().zip(pi) {
        *moved = model[from];
    }
    a.fill(T::ZERO);
    for (&weight, x_s) in alpha.iter().zip(image.chunks_exact(a.len())) {
        for (ctx, &v) in a.iter_mut().zip(x_s) {
            *ctx += weight * v;
        }
    }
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

/// One step for every row: `words[b]` is the word row b wrote last (`<SOS>` first).
pub fn decoder_step_forward<T: Float>(
    out: StepOutputs<'_, T>,
    regions: &[T], // [B, S, d], or [1, S, d] shared
    h: &[T],       // [B, d]
    c: &[T],       // [B, d]
    words: &[usize],
    w: &DecoderWeights<&[T]>,
    p: &StepParams,
    attend: Attend<&[usize]>,
    par: Par,
) {
    let (b, s, d, de) = (p.batch, p.regions, p.hidden, p.embed);
    let region_rows = if p.shared_regions { 1 } else { b };
    assert_eq!(regions.len(), region_rows * s * d, "decoder step: regions are not [{region_rows}, S, d]");
    assert!(h.len() == b * d && c.len() == b * d && words.len() == b, "decoder step: h, c or words are not [B, ·]");
    assert_eq!(out.gate.is_some(), p.gate, "decoder step: a gate output iff the gate is on");
    assert_eq!(w.gate.is_some(), p.gate, "decoder step: gate weights iff the gate is on");
    assert!(words.iter().all(|&y| y < p.vocab), "decoder step: a word index is outside the vocabulary");
    let linear =
        |inputs, outputs| LinearParams { weight_transposed: w.transposed, ..LinearParams::new(b, inputs, outputs) };

    // eqs. 2–3 (or the intervention): alpha and a, into the context itself without a gate.
    let mut attended = vec![T::ZERO; if p.gate { b * d } else { 0 }];
    let a = if p.gate { &mut attended[..] } else { &mut out.context[..] };
    attend_rows(a, out.alpha, regions, h, p, attend);
    // eq. 5: ctx = σ(h W_gᵀ + b_g) ⊙ a
    if let (Some(g), Some((gw, gb))) = (out.gate, w.gate) {
        let weight_t = if w.transposed { MatView::new(gw, d, d) } else { MatView::new(gw, d, d).t() };
        gate_forward(g, out.context, &attended, h, weight_t, gb, par);
    }
    if matches!(attend, Attend::ZeroContext) {
        out.context.fill(T::ZERO);
    }
    // x = [ctx ; E(y)], (h', c') = LSTMCell(x, (h, c)), then the logits.
    let mut x = vec![T::ZERO; b * (d + de)];
    lstm_input_context(&mut x, out.context, d, de);
    lstm_input_words(&mut x, w.embed, words, d, de);
    let (mut gates, mut tanh_c) = (vec![T::ZERO; b * 4 * d], vec![T::ZERO; b * d]);
    let cell = LstmCellParams { batch: b, input_size: d + de, hidden_size: d, weights_transposed: w.transposed };
    let lstm = LstmWeights { weight_ih: w.weight_ih, weight_hh: w.weight_hh, bias_ih: w.bias_ih, bias_hh: w.bias_hh };
    lstm_cell_forward(out.h, out.c, &mut gates, &mut tanh_c, &x, h, c, &lstm, &cell, par);
    linear_forward(out.logits, out.h, w.out_weight, Some(w.out_bias), &linear(d, p.vocab), par);
}

/// alpha [B, S] and the attended context a [B, d] of every row, as `attend` says.
fn attend_rows<T: Float>(
    a: &mut [T],
    alpha: &mut [T],
    regions: &[T],
    h: &[T],
    p: &StepParams,
    attend: Attend<&[usize]>,
) {
    let (b, s, d) = (p.batch, p.regions, p.hidden);
    let image = |r: usize| if p.shared_regions { &regions[..s * d] } else { &regions[r * s * d..(r + 1) * s * d] };
    if matches!(attend, Attend::Uniform) {
        alpha.fill(T::ONE / T::from_usize(s));
        let mean = MeanAxisParams { outer: 1, axis: s, inner: d };
        for (r, a_r) in a.chunks_exact_mut(d).enumerate() {
            mean_axis_forward(a_r, image(r), &mean);
        }
        return;
    }
    if p.shared_regions {
        let one = AttentionParams { batch: 1, regions: s, dim: d };
        for ((a_r, alpha_r), h_r) in a.chunks_exact_mut(d).zip(alpha.chunks_exact_mut(s)).zip(h.chunks_exact(d)) {
            attention_forward(a_r, alpha_r, regions, h_r, &one);
        }
    } else {
        attention_forward(a, alpha, regions, h, &AttentionParams { batch: b, regions: s, dim: d });
    }
    let Attend::Permuted(pi) = attend else { return };
    for (r, (a_r, alpha_r)) in a.chunks_exact_mut(d).zip(alpha.chunks_exact_mut(s)).enumerate() {
        permuted_attention(a_r, alpha_r, image(r), pi);
    }
}
