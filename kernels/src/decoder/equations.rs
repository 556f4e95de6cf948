//! The reason decoder's equations (Chen et al., eqs. 1–5), written here once: every
//! other decoder file points to this list. X is the encoder's [B, S, f] features, d the
//! hidden size, d_e the embedding size, V the vocabulary, y_{t−1} the word fed at step t.
//!   eq. 1     x = X W_projᵀ (no bias)                              [B, S, d]  a tape op
//!             h_0 = init_h(mean_s X), c_0 = init_c(mean_s X)          [B, d]     or zeros (`InitState`)
//!   eqs. 2–3  alpha_t = softmax_s(x · h_{t−1} / √d)                    [B, S]
//!             a_t = Σ_s alpha_t,s x_s                                 [B, d]     `attention::attention_forward`
//!   eq. 5     g_t = σ(h_{t−1} W_gᵀ + b_g), ctx_t = g_t ⊙ a_t           [B, d]     [`gate_forward`], [`gate_backward`]
//!             (gate off: ctx_t = a_t)
//!             x_t = [ctx_t ; E(y_{t−1})]                              [B, d + d_e]  [`lstm_input_context`], [`lstm_input_words`]
//!             z_t = x_t W_ihᵀ + b_ih + h_{t−1} W_hhᵀ + b_hh            [B, 4d]
//!             (h_t, c_t) = the LSTM cell's gates of z_t                [B, d]     `lstm::lstm_pointwise_forward`
//!             logits_t = h_t W_outᵀ + b_out                           [B, V]     `linear::linear_forward`
//!   eq. 4     loss = Σ_t −log softmax(logits_t)[y_t]                            a tape op (cross-entropy)
//! The functions here are the equations that are not a kernel of their own, called by
//! both decoder kernels: the teacher-forced one (`decoder/mod.rs`) and the one-word step
//! (`step.rs`). The two differ only in how they group the matrix products around them:
//! the step makes each for the B rows of one word, the teacher-forced kernel makes every
//! product off the recurrence once for all T·B rows.

use crate::activation::sigmoid;
use crate::elementwise::mul_forward;
use crate::matmul::{gemm, MatView};
use crate::{Float, Par};

/// Eq. 5 for B rows: gate = σ(h W_gᵀ + b_g) and context = gate ⊙ attended, both [B, d].
/// `weight_t` is W_gᵀ as a [d, d] view (of the PyTorch-layout weight read transposed,
/// or of a transposed copy read as it is), `bias` is b_g [d].
pub fn gate_forward<T: Float>(
    gate: &mut [T],    // [B, d], overwritten
    context: &mut [T], // [B, d], overwritten
    attended: &[T],    // [B, d]: the attention's context a
    h: &[T],           // [B, d]: h_{t−1}
    weight_t: MatView<'_, T>,
    bias: &[T],
    par: Par,
) {
    let d = bias.len();
    let b = h.len() / d.max(1);
    assert!(gate.len() == b * d && context.len() == b * d && attended.len() == b * d, "gate: buffers are not [B, d]");
    for row in gate.chunks_exact_mut(d) {
        row.copy_from_slice(bias);
    }
    gemm(gate, true, MatView::new(h, b, d), weight_t, T::ONE, par);
    for g in gate.iter_mut() {
        *g = sigmoid(*g);
    }
    mul_forward(context, gate, attended);
}

/// Backward of eq. 5 for B rows, from the gradient at the gated context d(g ⊙ a) and at
/// the gate itself:
///   dz_g = (d(g ⊙ a) ⊙ a + dgate) ⊙ g (1 − g)     the gate's pre-activation (overwritten)
///   da   = d(g ⊙ a) ⊙ g                          (overwritten)
///   dh  += dz_g W_g
/// The gate's weight and bias gradients are products over dz_g, which the caller makes
/// (for every step at once, in the teacher-forced kernel).
pub fn gate_backward<T: Float>(
    dz_gate: &mut [T],   // [B, d]
    dattended: &mut [T], // [B, d]
    dh: &mut [T],        // [B, d]
    dcontext: &[T],      // [B, d]
    dgate: &[T],         // [B, d]
    gate: &[T],          // [B, d]
    attended: &[T],      // [B, d]
    weight: &[T],        // W_g [d, d], PyTorch's layout
    d: usize,
) {
    let n = gate.len();
    assert!(
        d * d == weight.len() && n.is_multiple_of(d.max(1)),
        "gate backward: W_g is not [d, d] or the rows not [B, d]"
    );
    for k in 0..n {
        let dg = dcontext[k] * attended[k] + dgate[k];
        dz_gate[k] = dg * gate[k] * (T::ONE - gate[k]);
        dattended[k] = dcontext[k] * gate[k];
    }
    gemm(dh, true, MatView::new(dz_gate, n / d, d), MatView::new(weight, d, d), T::ONE, Par::Seq);
}

/// The LSTM input's context half: x[r, ..d] = context[r], for rows of width d + d_e.
pub fn lstm_input_context<T: Float>(x: &mut [T], context: &[T], d: usize, de: usize) {
    assert_eq!(x.len() / (d + de) * d, context.len(), "LSTM input: context is not [rows, d]");
    for (row, ctx) in x.chunks_exact_mut(d + de).zip(context.chunks_exact(d)) {
        row[..d].copy_from_slice(ctx);
    }
}

/// The LSTM input's word half: x[r, d..] = E[words[r]], for rows of width d + d_e.
pub fn lstm_input_words<T: Float>(x: &mut [T], embed: &[T], words: &[usize], d: usize, de: usize) {
    assert_eq!(x.len(), words.len() * (d + de), "LSTM input: x is not [rows, d + d_e]");
    for (row, &y) in x.chunks_exact_mut(d + de).zip(words) {
        row[d..].copy_from_slice(&embed[y * de..(y + 1) * de]);
    }
}
