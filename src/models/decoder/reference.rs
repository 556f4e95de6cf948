//! The decoder written as plain tape ops (attention for eqs. 2–3, then linear,
//! sigmoid, mul, embedding, concat, the LSTM cell and linear), each over a kernel with a
//! naive reference of its own: the reference the two decoder kernels are tested
//! against, as each optimized kernel has a naive one beside it. The permuted-attention
//! intervention is computed on the values themselves, by the kernels' own
//! `permuted_attention` (inference tapes only). Nothing outside the tests and
//! `ria gradcheck` runs it. On a recording tape its backward is that of the plain ops,
//! so it also checks the kernels' gradients.
//!
//! The one-word step (`Decoder::step`) gives these values bit for bit, interventions
//! included; the teacher-forced kernel gives them up to the order of summation of the
//! LSTM's products (tests/it/tape.rs, tests/it/decode.rs).

use super::{derangement, Attend, Decoder, DecoderState, DecoderStep, DecoderWeights};
use crate::ops::LstmCellVars;
use crate::tape::{Tape, Var};
use crate::tensor::Tensor;
use ria_kernels::decoder::step::permuted_attention;
use ria_kernels::Float;

impl Decoder {
    /// One word, op by op: eqs. 2–3 (`tape.attention`) or the intervention, eq. 5
    /// (`linear`, `sigmoid`, `mul`), the LSTM's input (`embedding`, `concat`), the cell
    /// (`lstm_cell`) and the logits (`linear`), each reading `weights` in its layout.
    pub fn step_reference<T: Float>(
        &self,
        tape: &mut Tape<'_, T>,
        state: &mut DecoderState,
        previous: &[usize],
        weights: &DecoderWeights<Var>,
        attend: Attend,
    ) -> DecoderStep {
        let linear = |tape: &mut Tape<'_, T>, x, w, b| match weights.transposed {
            true => tape.linear_transposed(x, w, Some(b)),
            false => tape.linear(x, w, Some(b)),
        };
        let (mut context, alpha) = self.attend_reference(tape, state, attend);
        let gate = weights.gate.map(|(w, b)| {
            let z = linear(tape, state.h, w, b);
            tape.sigmoid(z)
        });
        if let Some(g) = gate {
            context = tape.mul(g, context);
        }
        if matches!(attend, Attend::ZeroContext) {
            tape.release(context);
            context = tape.input(Tensor::zeros([previous.len(), self.cfg.hidden]));
        }
        let word = tape.embedding(weights.embed, previous);
        let input = tape.concat(&[context, word], 1);
        let cell = LstmCellVars {
            weight_ih: weights.weight_ih,
            weight_hh: weights.weight_hh,
            bias_ih: weights.bias_ih,
            bias_hh: weights.bias_hh,
            transposed: weights.transposed,
        };
        let (h, c) = tape.lstm_cell(input, state.h, state.c, &cell);
        let logits = linear(tape, h, weights.out_weight, weights.out_bias);
        state.h = h;
        state.c = c;
        DecoderStep { h, c, alpha, context, gate, logits }
    }

    /// The context [B, d] and attention map [B, S] of one step: eqs. 2–3, or an
    /// intervention's replacement (see [`Attend`]).
    fn attend_reference<T: Float>(&self, tape: &mut Tape<'_, T>, state: &DecoderState, attend: Attend) -> (Var, Var) {
        let (context, alpha) = match attend {
            Attend::Uniform => {
                let shape = tape.shape(state.regions).clone();
                let (b, s) = (shape.dim(0), shape.dim(1));
                let alpha = tape.input(Tensor::full([b, s], T::ONE / T::from_usize(s)));
                return (tape.mean(state.regions, 1), alpha);
            }
            _ => tape.attention(state.regions, state.h),
        };
        let Attend::Permuted(seed) = attend else { return (context, alpha) };
        assert!(!tape.is_recording(), "attention interventions are for inference tapes");
        let shape = tape.shape(state.regions).clone();
        let (b, s, d) = (shape.dim(0), shape.dim(1), shape.dim(2));
        let pi = derangement(seed, s);
        let mut permuted = tape.data(alpha).to_vec();
        let mut mixed = vec![T::ZERO; b * d];
        let rows = mixed.chunks_exact_mut(d).zip(permuted.chunks_exact_mut(s));
        for ((a_i, alpha_i), image) in rows.zip(tape.data(state.regions).chunks_exact(s * d)) {
            permuted_attention(a_i, alpha_i, image, &pi);
        }
        tape.release(context);
        tape.release(alpha);
        (tape.input(Tensor::from_vec([b, d], mixed)), tape.input(Tensor::from_vec([b, s], permuted)))
    }

    /// Teacher forcing as T calls of [`Decoder::step_reference`] with the weights in
    /// PyTorch's layouts: the reference `Decoder::teacher_forcing` is tested against.
    pub fn teacher_forcing_reference<T: Float>(
        &self,
        tape: &mut Tape<'_, T>,
        features: Var,
        inputs: &[Vec<usize>],
    ) -> Vec<DecoderStep> {
        let mut state = self.start(tape, features);
        let weights = self.weights(tape, false);
        inputs.iter().map(|words| self.step_reference(tape, &mut state, words, &weights, Attend::Model)).collect()
    }
}
