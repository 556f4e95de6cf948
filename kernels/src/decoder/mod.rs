//! The reason decoder run teacher-forced over a whole sentence: the T steps of the
//! equations in equations.rs (attention, the optional gate, the LSTM cell, the output
//! layer) as one forward and one backward, with every buffer time-major (`[T, B, ·]`),
//! as llm.c lays out a whole model.
//!
//! Only the recurrence runs step by step. Everything else is one matrix product over all
//! T·B rows: the embeddings' share of z (E W_ih[:, d:]ᵀ) before the loop, the logits
//! after it, and in backward every weight gradient (dW = Σ_t dz_tᵀ x_t as one product with
//! K = T·B instead of T products with K = B) and the embeddings' gradient. Per step the
//! products are [B, d]·[d, 4d] (ctx and h into z, and back) and [B, d]·[d, d] (the gate).
//!
//! A batch runs as fixed groups of images side by side (batch.rs); this file is one
//! group's forward and backward. It computes what the op-by-op reference decoder
//! computes (src/models/decoder/reference.rs), only in another order of summation; the
//! tests hold the two together, and the finite-difference check below runs through this one.

pub mod batch;
pub mod equations;
pub mod step;

pub use batch::{decoder_batch_backward, decoder_batch_forward, gather_step, DecoderGroup};

use crate::attention::{attention_backward, attention_forward, AttentionParams};
use crate::layout::transpose_forward;
use crate::linear::{linear_forward, LinearParams};
use crate::lstm::{lstm_pointwise_backward, lstm_pointwise_forward};
use crate::matmul::{gemm, MatView};
use crate::{join_for_work, Float, Par};
use equations::{gate_backward, gate_forward, lstm_input_context, lstm_input_words};

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct DecoderParams {
    pub batch: usize,
    pub regions: usize,
    /// d: the hidden size, and the size of a projected region.
    pub hidden: usize,
    /// d_e: the word embedding size.
    pub embed: usize,
    pub vocab: usize,
    pub steps: usize,
    pub gate: bool,
}

impl DecoderParams {
    fn attention(&self) -> AttentionParams {
        AttentionParams { batch: self.batch, regions: self.regions, dim: self.hidden }
    }
    /// Width of the LSTM's input: d + d_e.
    fn input(&self) -> usize {
        self.hidden + self.embed
    }
}

/// The decoder's weights, PyTorch's layouts and names (`decoder.lstm.weight_ih`, …), as
/// one bundle for every use: slices for the kernels (`DecoderWeights<&[T]>`), their
/// gradients (`DecoderWeights<Option<&mut [T]>>`, in `DecoderGrads`), tape values and
/// the tape op's input slots (`DecoderWeights<Var>`, `DecoderWeights<usize>`), names
/// and shapes ([`DecoderWeights::names`], [`DecoderParams::weight_shapes`]). A weight
/// added here and to [`DecoderWeights::list`] reaches all of them.
#[derive(Clone, Copy, Debug, Default)]
pub struct DecoderWeights<W> {
    pub weight_ih: W,         // [4d, d + d_e]
    pub weight_hh: W,         // [4d, d]
    pub bias_ih: W,           // [4d]
    pub bias_hh: W,           // [4d]
    pub gate: Option<(W, W)>, // eq. 5: weight [d, d], bias [d]
    pub out_weight: W,        // [V, d]
    pub out_bias: W,          // [V]
    pub embed: W,             // [V, d_e]
    /// The LSTM's, the gate's and the output layer's weights are stored transposed,
    /// `[in, out]` (decoding's copies, which the step reads faster at a few rows;
    /// linear.rs); the embedding never is. The teacher-forced kernel reads PyTorch's
    /// layouts only, and gradients are always in them.
    pub transposed: bool,
}

impl<W> DecoderWeights<W> {
    /// The same bundle with every weight mapped by `f`, in the order of [`Self::list`].
    pub fn map<U>(self, mut f: impl FnMut(W) -> U) -> DecoderWeights<U> {
        let (gate, transposed) = (self.gate.is_some(), self.transposed);
        DecoderWeights::from_list(self.list().into_iter().map(&mut f), gate, transposed)
    }

    /// The weights in their one order: the LSTM's four, the output layer's two, the
    /// embedding, then the gate's two when it is on (the tape op's input slots follow it).
    pub fn list(self) -> Vec<W> {
        let mut list = vec![
            self.weight_ih,
            self.weight_hh,
            self.bias_ih,
            self.bias_hh,
            self.out_weight,
            self.out_bias,
            self.embed,
        ];
        if let Some((w, b)) = self.gate {
            list.extend([w, b]);
        }
        list
    }

    /// The bundle from its weights in the order of [`Self::list`]; panics on too few.
    pub fn from_list(items: impl IntoIterator<Item = W>, gate: bool, transposed: bool) -> Self {
        let mut it = items.into_iter();
        let mut next = || it.next().expect("decoder weights: fewer than the bundle holds");
        let (weight_ih, weight_hh, bias_ih, bias_hh) = (next(), next(), next(), next());
        let (out_weight, out_bias, embed) = (next(), next(), next());
        let gate = gate.then(|| (next(), next()));
        DecoderWeights { weight_ih, weight_hh, bias_ih, bias_hh, gate, out_weight, out_bias, embed, transposed }
    }

    /// Every weight by reference (to reborrow a bundle of gradient buffers).
    pub fn as_mut(&mut self) -> DecoderWeights<&mut W> {
        let gate = self.gate.as_mut().map(|(w, b)| (w, b));
        DecoderWeights {
            weight_ih: &mut self.weight_ih,
            weight_hh: &mut self.weight_hh,
            bias_ih: &mut self.bias_ih,
            bias_hh: &mut self.bias_hh,
            gate,
            out_weight: &mut self.out_weight,
            out_bias: &mut self.out_bias,
            embed: &mut self.embed,
            transposed: self.transposed,
        }
    }
}

impl DecoderWeights<&'static str> {
    /// Each weight's PyTorch name under the decoder's prefix.
    pub fn names(gate: bool) -> Self {
        DecoderWeights {
            weight_ih: "lstm.weight_ih",
            weight_hh: "lstm.weight_hh",
            bias_ih: "lstm.bias_ih",
            bias_hh: "lstm.bias_hh",
            gate: gate.then_some(("gate.weight", "gate.bias")),
            out_weight: "out.weight",
            out_bias: "out.bias",
            embed: "embed.weight",
            transposed: false,
        }
    }
}

impl DecoderParams {
    /// Each weight's shape in PyTorch's layout.
    pub fn weight_shapes(&self) -> DecoderWeights<Vec<usize>> {
        let (d, v) = (self.hidden, self.vocab);
        DecoderWeights {
            weight_ih: vec![4 * d, self.input()],
            weight_hh: vec![4 * d, d],
            bias_ih: vec![4 * d],
            bias_hh: vec![4 * d],
            gate: self.gate.then(|| (vec![d, d], vec![d])),
            out_weight: vec![v, d],
            out_bias: vec![v],
            embed: vec![v, self.embed],
            transposed: false,
        }
    }
}

/// Everything the forward computes, kept for backward; also the values a caller reads.
#[derive(Clone, Debug, Default)]
pub struct DecoderActivations<T> {
    pub h: Vec<T>,        // [T + 1, B, d]: h_0, then h_t after step t
    pub c: Vec<T>,        // [T + 1, B, d]
    pub alpha: Vec<T>,    // [T, B, S]
    pub attended: Vec<T>, // [T, B, d]: a_t, the attention's context before the gate
    pub gate: Vec<T>,     // [T, B, d]: g_t (empty with the gate off)
    pub x: Vec<T>,        // [T, B, d + d_e]: the LSTM's input [g_t ⊙ a_t ; E(y_{t−1})]
    pub gates: Vec<T>,    // [T, B, 4d]: activated i, f, g, o
    pub tanh_c: Vec<T>,   // [T, B, d]
    pub logits: Vec<T>,   // [T, B, V]
}

fn check<T>(regions: &[T], h0: &[T], c0: &[T], words: &[usize], w: &DecoderWeights<&[T]>, p: &DecoderParams) {
    let (b, d, v) = (p.batch, p.hidden, p.vocab);
    assert_eq!(regions.len(), b * p.regions * d, "decoder: regions are not [B, S, d]");
    assert!(h0.len() == b * d && c0.len() == b * d, "decoder: h_0 or c_0 is not [B, d]");
    assert_eq!(words.len(), p.steps * b, "decoder: words are not [T, B]");
    assert!(words.iter().all(|&y| y < v), "decoder: a word index is outside the vocabulary");
    assert!(!w.transposed, "decoder: the teacher-forced kernel reads PyTorch's layouts");
    assert_eq!(w.gate.is_some(), p.gate, "decoder: gate weights present iff the gate is on");
    let names = DecoderWeights::names(p.gate).list();
    for ((name, shape), weight) in names.into_iter().zip(p.weight_shapes().list()).zip(w.list()) {
        assert_eq!(weight.len(), shape.iter().product::<usize>(), "decoder: {name} is not {shape:?}");
    }
}

/// Teacher-forced forward over T steps. `words[t·B + b]` is the word fed to image b at
/// step t (the label shifted right, starting with `<SOS>`). One function, kept whole so
/// that it reads top to bottom in the order of the equations (equations.rs), as llm.c
/// writes a layer's forward: the batched products before the loop, the recurrence, the
/// logits after it.
pub fn decoder_forward<T: Float>(
    acts: &mut DecoderActivations<T>, // overwritten, resized to the shapes above
    regions: &[T],                    // [B, S, d] the projected regions
    h0: &[T],                         // [B, d]
    c0: &[T],                         // [B, d]
    words: &[usize],                  // [T, B]
    w: &DecoderWeights<&[T]>,
    p: &DecoderParams,
    par: Par,
) {
    check(regions, h0, c0, words, w, p);
    let (b, s, d, de, v, steps) = (p.batch, p.regions, p.hidden, p.embed, p.vocab, p.steps);
    let (n, xw) = (steps * b, p.input());
    let zero = |len| vec![T::ZERO; len];
    *acts = DecoderActivations {
        h: zero((steps + 1) * b * d),
        c: zero((steps + 1) * b * d),
        alpha: zero(n * s),
        attended: zero(n * d),
        gate: zero(if p.gate { n * d } else { 0 }),
        x: zero(n * xw),
        gates: zero(n * 4 * d),
        tanh_c: zero(n * d),
        logits: zero(n * v),
    };
    acts.h[..b * d].copy_from_slice(h0);
    acts.c[..b * d].copy_from_slice(c0);
    // The embeddings into x[t, b, d..]; then the pre-activations' parts that do not
    // depend on the recurrence, for all steps at once:
    //   gates[t, b] = b_ih + b_hh + E(y) W_ih[:, d:]ᵀ          [T·B, d_e]·[d_e, 4d]
    lstm_input_words(&mut acts.x, w.embed, words, d, de);
    for row in acts.gates.chunks_exact_mut(4 * d) {
        for ((z, &bi), &bh) in row.iter_mut().zip(w.bias_ih).zip(w.bias_hh) {
            *z = bi + bh;
        }
    }
    let w_ih_embed = MatView::columns(w.weight_ih, 4 * d, xw, d, de); // [4d, d_e]
    gemm(&mut acts.gates, true, MatView::columns(&acts.x, n, xw, d, de), w_ih_embed.t(), T::ONE, par);

    // The recurrence's weights, transposed once for the T steps: faer reads a [B, d]·[d, ·]
    // product's right side in place when its rows are contiguous, and packs (copies) it
    // on every call otherwise; the packing was a third of each step.
    // W_ihᵀ is [d + d_e, 4d]: its first d rows are W_ih[:, :d]ᵀ, the context's share.
    let w_ih_t = transposed(w.weight_ih, 4 * d, xw); // [d + d_e, 4d]
    let w_ctx_t = &w_ih_t[..d * 4 * d]; // [d, 4d]
    let w_hh_t = transposed(w.weight_hh, 4 * d, d); // [d, 4d]
    let w_gate_t = w.gate.map(|(g, _)| transposed(g, d, d)); // [d, d]
    let ap = p.attention();
    let mut z_hh = zero(b * 4 * d); // [B, 4d]
    let mut gated = zero(b * d); // [B, d]
    for t in 0..steps {
        let (bd, bs) = (t * b * d..(t + 1) * b * d, t * b * s..(t + 1) * b * s);
        let (h_prev, h_next) = acts.h.split_at_mut((t + 1) * b * d);
        let h_prev = &h_prev[t * b * d..];
        attention_forward(&mut acts.attended[bd.clone()], &mut acts.alpha[bs], regions, h_prev, &ap);
        match (&w_gate_t, w.gate) {
            (Some(gw_t), Some((_, gb))) => {
                let (g, a) = (&mut acts.gate[bd.clone()], &acts.attended[bd.clone()]);
                gate_forward(g, &mut gated, a, h_prev, MatView::new(gw_t, d, d), gb, Par::Seq);
            }
            _ => gated.copy_from_slice(&acts.attended[bd.clone()]),
        }
        lstm_input_context(&mut acts.x[t * b * xw..(t + 1) * b * xw], &gated, d, de);
        // z_t = gates[t] (bias and embedding share) + (g ⊙ a) W_ih[:, :d]ᵀ, then + h W_hhᵀ
        let z = &mut acts.gates[t * b * 4 * d..(t + 1) * b * 4 * d];
        gemm(z, true, MatView::new(&gated, b, d), MatView::new(w_ctx_t, d, 4 * d), T::ONE, Par::Seq);
        gemm(&mut z_hh, false, MatView::new(h_prev, b, d), MatView::new(&w_hh_t, d, 4 * d), T::ONE, Par::Seq);
        let (c_prev, c_next) = acts.c.split_at_mut((t + 1) * b * d);
        let c_prev = &c_prev[t * b * d..];
        for r in 0..b {
            let (rows, state) = (r * 4 * d..(r + 1) * 4 * d, r * d..(r + 1) * d);
            lstm_pointwise_forward(
                &mut z[rows.clone()],
                &mut c_next[state.clone()],
                &mut acts.tanh_c[t * b * d + r * d..t * b * d + (r + 1) * d],
                &mut h_next[state.clone()],
                &z_hh[rows],
                &c_prev[state],
            );
        }
    }
    // logits = h_{1..T} W_outᵀ + b_out                          [T·B, d]·[d, V]
    linear_forward(
        &mut acts.logits,
        &acts.h[b * d..],
        w.out_weight,
        Some(w.out_bias),
        &LinearParams::new(n, d, v),
        par,
    );
}

/// The transpose of the row-major `[rows, cols]` matrix m, as a new `[cols, rows]` one.
fn transposed<T: Float>(m: &[T], rows: usize, cols: usize) -> Vec<T> {
    let mut out = vec![T::ZERO; rows * cols];
    transpose_forward(&mut out, m, 1, rows, cols);
    out
}

/// The gradients backward produces, each accumulated (`+=`), each optional.
#[derive(Default)]
pub struct DecoderGrads<'a, T> {
    pub regions: Option<&'a mut [T]>, // [B, S, d]
    pub h0: Option<&'a mut [T]>,      // [B, d]
    pub c0: Option<&'a mut [T]>,      // [B, d]
    /// Each weight's, in PyTorch's layout (`gate` is Some iff the gate is on).
    pub weights: DecoderWeights<Option<&'a mut [T]>>,
}

/// The gradients arriving at the forward's outputs, dense and time-major; a caller
/// passes zeros where none arrives.
pub struct DecoderOutputGrads<'a, T> {
    pub h: &'a [T],       // [T, B, d]  at h_t (beyond what reaches it through the logits)
    pub c: &'a [T],       // [T, B, d]  at c_t
    pub alpha: &'a [T],   // [T, B, S]  at the attention maps (a penalty's)
    pub context: &'a [T], // [T, B, d] at g_t ⊙ a_t, the context the LSTM reads
    pub gate: &'a [T],    // [T, B, d]  at g_t (empty with the gate off)
    pub logits: &'a [T],  // [T, B, V]
}

/// Backward through all T steps (backpropagation through time), one function kept whole
/// so that it reads in the order of the math below (the weight gradients, one product
/// each, in `weight_gradients`):
///   dH = dlogits W_out + (dh arriving at each h_t)                 one product, [T·B, V]·[V, d]
///   then for t = T−1 … 0, with dh_t = dH[t] + (from step t+1), dc_t likewise:
///     dz_t, dc_{t−1} from the LSTM gates (lstm.rs)
///     d(g ⊙ a) = dz_t W_ih[:, :d] + dcontext_t,  dh_{t−1} = dz_t W_hh
///     gate on: dg = d(g ⊙ a) ⊙ a_t + dgate_t,  dz_g = dg ⊙ g(1 − g),  da = d(g ⊙ a) ⊙ g,
///              dh_{t−1} += dz_g W_g
///     attention backward with da and dalpha_t: dregions += …, dh_{t−1} += …
///   then every weight gradient as one product over the T·B rows:
///     dW_ih += DZᵀ X,  dW_hh += DZᵀ H_{0..T−1},  db_ih += Σ DZ,  db_hh += Σ DZ,
///     dW_g += DZ_gᵀ H_{0..T−1},  db_g += Σ DZ_g,  dW_out += dlogitsᵀ H_{1..T},  db_out += Σ dlogits,
///     dE[y_t] += (DZ W_ih[:, d:])[t]  (rows added in the order t, b)
pub fn decoder_backward<T: Float>(
    grads: DecoderGrads<'_, T>,
    dout: &DecoderOutputGrads<'_, T>,
    acts: &DecoderActivations<T>,
    regions: &[T],   // [B, S, d]
    words: &[usize], // [T, B]
    w: &DecoderWeights<&[T]>,
    p: &DecoderParams,
    par: Par,
) {
    let (b, s, d, v, steps) = (p.batch, p.regions, p.hidden, p.vocab, p.steps);
    let (n, xw) = (steps * b, p.input());
    assert_eq!(dout.logits.len(), n * v, "decoder backward: dlogits is not [T, B, V]");
    assert!(dout.h.len() == n * d && dout.c.len() == n * d, "decoder backward: dh or dc is not [T, B, d]");
    assert!(dout.alpha.len() == n * s && dout.context.len() == n * d, "decoder backward: dalpha or dcontext");
    assert_eq!(dout.gate.len(), if p.gate { n * d } else { 0 }, "decoder backward: dgate is not [T, B, d]");
    let zero = |len| vec![T::ZERO; len];
    let dlogits = MatView::new(dout.logits, n, v);
    let mut dh_all = dout.h.to_vec(); // [T, B, d]
    gemm(&mut dh_all, true, dlogits, MatView::new(w.out_weight, v, d), T::ONE, par);

    let w_ih_ctx = MatView::columns(w.weight_ih, 4 * d, xw, 0, d); // [4d, d]
    let w_hh = MatView::new(w.weight_hh, 4 * d, d);
    let ap = p.attention();
    let mut dz_all = zero(n * 4 * d); // [T, B, 4d]
    let mut dzg_all = zero(if p.gate { n * d } else { 0 }); // [T, B, d]
    let (mut dh_next, mut dc_next) = (zero(b * d), zero(b * d)); // reaching h_t, c_t from step t+1
    let mut grads = grads;
    let mut regions_grad = grads.regions.take();
    for t in (0..steps).rev() {
        let bd = t * b * d..(t + 1) * b * d;
        let (dh, dc): (Vec<T>, Vec<T>) = (
            dh_all[bd.clone()].iter().zip(&dh_next).map(|(&a, &x)| a + x).collect(),
            dout.c[bd.clone()].iter().zip(&dc_next).map(|(&a, &x)| a + x).collect(),
        );
        let dz = &mut dz_all[t * b * 4 * d..(t + 1) * b * 4 * d];
        let mut dc_prev = zero(b * d);
        for r in 0..b {
            let (rows, state) = (r * 4 * d..(r + 1) * 4 * d, r * d..(r + 1) * d);
            let (row, at) = (t * b * 4 * d + r * 4 * d, bd.start + r * d);
            lstm_pointwise_backward(
                &mut dz[rows],
                &mut dc_prev[state.clone()],
                &dh[state.clone()],
                &dc[state],
                &acts.gates[row..row + 4 * d],
                &acts.tanh_c[at..at + d],
                &acts.c[at..at + d],
            );
        }
        let dz = MatView::new(dz, b, 4 * d);
        let h_prev = &acts.h[bd.clone()];
        let mut dcontext = dout.context[bd.clone()].to_vec(); // d(g ⊙ a): [B, d]
        gemm(&mut dcontext, true, dz, w_ih_ctx, T::ONE, Par::Seq);
        let mut dh_prev = zero(b * d);
        gemm(&mut dh_prev, true, dz, w_hh, T::ONE, Par::Seq);
        let dattended = match w.gate {
            Some((gw, _)) => {
                let (g, a) = (&acts.gate[bd.clone()], &acts.attended[bd.clone()]);
                let mut dattended = zero(b * d);
                gate_backward(
                    &mut dzg_all[bd.clone()],
                    &mut dattended,
                    &mut dh_prev,
                    &dcontext,
                    &dout.gate[bd.clone()],
                    g,
                    a,
                    gw,
                    d,
                );
                dattended
            }
            None => dcontext,
        };
        let alpha_t = &acts.alpha[t * b * s..(t + 1) * b * s];
        attention_backward(
            regions_grad.as_deref_mut(),
            Some(&mut dh_prev),
            Some(&dattended),
            Some(&dout.alpha[t * b * s..(t + 1) * b * s]),
            regions,
            h_prev,
            alpha_t,
            &ap,
        );
        dh_next = dh_prev;
        dc_next = dc_prev;
    }
    let add = |dst: Option<&mut [T]>, src: &[T]| {
        if let Some(dst) = dst {
            dst.iter_mut().zip(src).for_each(|(g, &x)| *g += x);
        }
    };
    add(grads.h0.take(), &dh_next);
    add(grads.c0.take(), &dc_next);
    weight_gradients(grads.weights, &dz_all, &dzg_all, dout.logits, acts, words, w, p, par);
}

/// Every weight gradient of the sentence, as products over all T·B rows (see
/// `decoder_backward`), in two groups of about the same work that run side by side
/// (their outputs are disjoint; each product runs with Par::Seq, so the bits do not
/// depend on the thread count).
fn weight_gradients<T: Float>(
    grads: DecoderWeights<Option<&mut [T]>>,
    dz_all: &[T],  // [T·B, 4d] at the LSTM's pre-activations
    dzg_all: &[T], // [T·B, d] at the gate's pre-activation (empty with the gate off)
    dlogits: &[T], // [T·B, V]
    acts: &DecoderActivations<T>,
    words: &[usize], // [T, B]
    w: &DecoderWeights<&[T]>,
    p: &DecoderParams,
    par: Par,
) {
    let (d, de, v) = (p.hidden, p.embed, p.vocab);
    let (n, xw) = (p.steps * p.batch, p.input());
    let h_prev_all = MatView::new(&acts.h[..n * d], n, d); // h_0 … h_{T−1}
    let h_all = MatView::new(&acts.h[p.batch * d..], n, d); // h_1 … h_T
                                                            // Column sums of [rows, width] in row order (the same for any thread count).
    let column_sums = |dst: Option<&mut [T]>, src: &[T], width: usize| {
        if let Some(dst) = dst {
            for row in src.chunks_exact(width) {
                dst.iter_mut().zip(row).for_each(|(g, &x)| *g += x);
            }
        }
    };
    let dz = MatView::new(dz_all, n, 4 * d);
    let DecoderWeights { weight_ih, weight_hh, bias_ih, bias_hh, gate, out_weight, out_bias, embed, .. } = grads;
    let (gate_weight, gate_bias) = gate.unwrap_or((None, None));
    let input_side = |_: Par| {
        if let Some(dw) = weight_ih {
            gemm(dw, true, dz.t(), MatView::new(&acts.x, n, xw), T::ONE, Par::Seq);
        }
        column_sums(bias_ih, dz_all, 4 * d);
        column_sums(bias_hh, dz_all, 4 * d);
        if let Some(dw) = out_weight {
            gemm(dw, true, MatView::new(dlogits, n, v).t(), h_all, T::ONE, Par::Seq);
        }
        column_sums(out_bias, dlogits, v);
    };
    let hidden_side = |_: Par| {
        if let Some(dw) = weight_hh {
            gemm(dw, true, dz.t(), h_prev_all, T::ONE, Par::Seq);
        }
        if p.gate {
            if let Some(dw) = gate_weight {
                gemm(dw, true, MatView::new(dzg_all, n, d).t(), h_prev_all, T::ONE, Par::Seq);
            }
            column_sums(gate_bias, dzg_all, d);
        }
        if let Some(de_grad) = embed {
            let mut dx_embed = vec![T::ZERO; n * de]; // [T·B, d_e]
            gemm(&mut dx_embed, false, dz, MatView::columns(w.weight_ih, 4 * d, xw, d, de), T::ONE, Par::Seq);
            for (row, &y) in dx_embed.chunks_exact(de).zip(words) {
                de_grad[y * de..(y + 1) * de].iter_mut().zip(row).for_each(|(g, &x)| *g += x);
            }
        }
    };
    join_for_work(par, n * 4 * d * (2 * d + de), input_side, hidden_side);
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::testing::{check_gradients, random_f64};

    /// The batch's outputs, whole-batch time-major, in the order logits, h_1..T,
    /// c_1..T, alpha, context, gate.
    fn outputs(groups: &[DecoderGroup<f64>], p: &DecoderParams) -> Vec<f64> {
        let (d, s, v, xw) = (p.hidden, p.regions, p.vocab, p.input());
        let every = |width, offset, pick: &dyn Fn(&DecoderActivations<f64>) -> &[f64]| -> Vec<f64> {
            (0..p.steps).flat_map(|t| gather_step(groups, t + offset, width, pick)).collect()
        };
        let context: Vec<f64> = every(xw, 0, &|a| &a.x).chunks_exact(xw).flat_map(|row| row[..d].to_vec()).collect();
        let gate = if p.gate { every(d, 0, &|a| &a.gate) } else { Vec::new() };
        [
            every(v, 0, &|a| &a.logits),
            every(d, 1, &|a| &a.h),
            every(d, 1, &|a| &a.c),
            every(s, 0, &|a| &a.alpha),
            context,
            gate,
        ]
        .concat()
    }

    /// The teacher-forced decoder over a batch of three (two groups of unequal size),
    /// gate on and off: the gradient of every output (logits, h, c, attention, context,
    /// gate) reaches the regions, h_0, c_0 and every weight, against central
    /// differences in f64.
    #[test]
    fn backward_matches_finite_differences() {
        for gate in [true, false] {
            let p = DecoderParams { batch: 3, regions: 4, hidden: 3, embed: 2, vocab: 5, steps: 3, gate };
            let (b, d, v) = (p.batch, p.hidden, p.vocab);
            let words = [0, 1, 4, 2, 2, 3, 1, 0, 4];
            let mut sizes = vec![b * p.regions * d, b * d, b * d];
            sizes.extend(p.weight_shapes().list().iter().map(|shape| shape.iter().product::<usize>()));
            let inputs: Vec<Vec<f64>> =
                sizes.iter().enumerate().map(|(k, &n)| random_f64(100 + k as u64, n, -1.0, 1.0)).collect();
            fn weights(x: &[Vec<f64>], gate: bool) -> DecoderWeights<&[f64]> {
                DecoderWeights::from_list(x[3..].iter().map(|w| &w[..]), gate, false)
            }
            let forward =
                |x: &[Vec<f64>]| decoder_batch_forward(&x[0], &x[1], &x[2], &words, &weights(x, gate), &p, Par::Seq);
            let wrt: Vec<usize> = (0..inputs.len()).collect();
            check_gradients(
                &format!("decoder (gate {gate})"),
                &inputs,
                &wrt,
                |x| outputs(&forward(x), &p),
                |x, dy, g| {
                    let n = p.steps * b;
                    let (logits, rest) = dy.split_at(n * v);
                    let (h, rest) = rest.split_at(n * d);
                    let (c, rest) = rest.split_at(n * d);
                    let (alpha, rest) = rest.split_at(n * p.regions);
                    let (context, dgate) = rest.split_at(n * d);
                    let dout = DecoderOutputGrads { h, c, alpha, context, gate: dgate, logits };
                    let [regions, h0, c0, rest @ ..] = g else { unreachable!() };
                    let grads = DecoderGrads {
                        regions: Some(regions),
                        h0: Some(h0),
                        c0: Some(c0),
                        weights: DecoderWeights::from_list(rest.iter_mut().map(|g| Some(&mut g[..])), gate, false),
                    };
                    decoder_batch_backward(grads, &dout, &forward(x), &x[0], &weights(x, gate), &p, Par::Seq);
                },
            );
        }
    }
}
