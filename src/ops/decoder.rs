//! The reason decoder teacher-forced over a whole sentence as one op (kernels/decoder/).
//! Every step's h, c, attention map, context, gate and logits are outputs of their own,
//! so the caller sees the same values as from T calls of `Decoder::step`.

use crate::tape::{BackwardCtx, Op, Reads, Tape, Var};
use crate::tensor::Tensor;
use ria_kernels::decoder::step::{decoder_step_forward, Attend, StepOutputs, StepParams};
use ria_kernels::decoder::*;
use ria_kernels::Float;

/// What one decoding step produced, every piece a tape value an auditor can read (the
/// decoder's `DecoderStep`).
#[derive(Clone, Copy, Debug)]
pub struct DecoderStepVars {
    pub h: Var,            // [B, d]
    pub c: Var,            // [B, d]
    pub alpha: Var,        // [B, S] attention over regions
    pub context: Var,      // [B, d] after the gate
    pub gate: Option<Var>, // [B, d]
    pub logits: Var,       // [B, V]
}

/// The op's first three inputs, by name; the weights follow in the order of
/// `DecoderWeights::list` (their slots: `weight_slots`).
mod slot {
    pub const REGIONS: usize = 0;
    pub const H0: usize = 1;
    pub const C0: usize = 2;
    pub const WEIGHTS: usize = 3;
}

/// Each weight's input slot.
fn weight_slots(gate: bool) -> DecoderWeights<usize> {
    DecoderWeights::from_list(slot::WEIGHTS.., gate, false)
}

/// Each step's outputs, by name: h, c, alpha, context, (gate), logits.
mod output {
    pub const H: usize = 0;
    pub const C: usize = 1;
    pub const ALPHA: usize = 2;
    pub const CONTEXT: usize = 3;
    pub const GATE: usize = 4;

    /// The logits: after the gate where there is one.
    pub fn logits(gate: bool) -> usize {
        if gate {
            GATE + 1
        } else {
            GATE
        }
    }
}

struct DecoderOp<T> {
    p: DecoderParams,
    groups: Vec<DecoderGroup<T>>,
}

/// Outputs per step (the gate's only with the gate on): the logits are the last.
fn per_step(p: &DecoderParams) -> usize {
    output::logits(p.gate) + 1
}

/// The op's inputs, in slot order: the regions, h, c, then the weights.
fn inputs(regions: Var, h: Var, c: Var, w: &DecoderWeights<Var>) -> Vec<Var> {
    [vec![regions, h, c], w.list()].concat()
}

/// The kernel's weights from the op's inputs.
fn weights<'a, T>(input: impl Fn(usize) -> &'a [T], gate: bool, transposed: bool) -> DecoderWeights<&'a [T]> {
    DecoderWeights { transposed, ..weight_slots(gate) }.map(input)
}

impl<T: Float> Op<T> for DecoderOp<T> {
    fn name(&self) -> &'static str {
        "decoder_teacher_forcing"
    }
    fn attributes(&self) -> String {
        let p = &self.p;
        format!(
            "T {} B {} S {} hidden {} embed {} vocab {} gate {}",
            p.steps, p.batch, p.regions, p.hidden, p.embed, p.vocab, p.gate
        )
    }
    fn macs(&self) -> u64 {
        let p = &self.p;
        let (n, d) = ((p.steps * p.batch) as u64, p.hidden as u64);
        let lstm = n * 4 * d * (2 * d + p.embed as u64);
        let attention = 2 * n * p.regions as u64 * d;
        let gate = if p.gate { n * d * d } else { 0 };
        lstm + attention + gate + n * d * p.vocab as u64
    }
    fn backward(&self, ctx: &mut BackwardCtx<'_, T>) {
        let p = self.p;
        let (k, b) = (per_step(&p), p.batch);
        // Output `which` of every step, dense and time-major [T, B, width], zeros where
        // no gradient arrived.
        let dense = |which: usize, width: usize| -> Vec<T> {
            let mut out = vec![T::ZERO; p.steps * b * width];
            for (t, rows) in out.chunks_exact_mut(b * width).enumerate() {
                if let Some(grad) = ctx.output_grad(t * k + which) {
                    rows.copy_from_slice(grad);
                }
            }
            out
        };
        let (d, s, v) = (p.hidden, p.regions, p.vocab);
        let (h, c, alpha, context) =
            (dense(output::H, d), dense(output::C, d), dense(output::ALPHA, s), dense(output::CONTEXT, d));
        let gate = if p.gate { dense(output::GATE, d) } else { Vec::new() };
        let logits = dense(output::logits(p.gate), v);
        let dout = DecoderOutputGrads { h: &h, c: &c, alpha: &alpha, context: &context, gate: &gate, logits: &logits };
        let (regions, w, par) = (ctx.input(slot::REGIONS), weights(|i| ctx.input(i), p.gate, false), ctx.par());
        let mut g = ctx.input_grads();
        let mut take = |i: usize| g.get_mut(i).and_then(Option::take);
        let grads = DecoderGrads {
            regions: take(slot::REGIONS),
            h0: take(slot::H0),
            c0: take(slot::C0),
            weights: weight_slots(p.gate).map(take),
        };
        decoder_batch_backward(grads, &dout, &self.groups, regions, &w, &p, par);
    }
    fn reads(&self) -> Reads {
        Reads::INPUTS
    }
}

impl<T: Float> Tape<'_, T> {
    /// The decoder teacher-forced over `words.len()` steps: regions [B, S, d], h_0 and
    /// c_0 [B, d], `words[t]` the B words fed at step t. The same values as that many
    /// `Decoder::step` calls, from one op.
    pub fn decoder_teacher_forcing(
        &mut self,
        regions: Var,
        h0: Var,
        c0: Var,
        words: &[Vec<usize>],
        w: &DecoderWeights<Var>,
    ) -> Vec<DecoderStepVars> {
        let p = self.decoder_params(regions, h0, c0, words, w);
        let inputs = inputs(regions, h0, c0, w);
        let flat_words: Vec<usize> = words.iter().flatten().copied().collect(); // [T, B]
        let groups = {
            let data = |i: usize| self.data(inputs[i]);
            let (r, h, c) = (data(slot::REGIONS), data(slot::H0), data(slot::C0));
            decoder_batch_forward(r, h, c, &flat_words, &weights(data, p.gate, false), &p, self.par())
        };
        let (batch, d, s, v, xw) = (p.batch, p.hidden, p.regions, p.vocab, p.hidden + p.embed);
        let mut outputs = Vec::new();
        for t in 0..p.steps {
            outputs.push(Tensor::from_vec([batch, d], gather_step(&groups, t + 1, d, |a| &a.h)));
            outputs.push(Tensor::from_vec([batch, d], gather_step(&groups, t + 1, d, |a| &a.c)));
            outputs.push(Tensor::from_vec([batch, s], gather_step(&groups, t, s, |a| &a.alpha)));
            // The context the LSTM reads: the first d columns of its input x_t.
            let x = gather_step(&groups, t, xw, |a| &a.x);
            let context: Vec<T> = x.chunks_exact(xw).flat_map(|row| row[..d].iter().copied()).collect();
            outputs.push(Tensor::from_vec([batch, d], context));
            if p.gate {
                outputs.push(Tensor::from_vec([batch, d], gather_step(&groups, t, d, |a| &a.gate)));
            }
            outputs.push(Tensor::from_vec([batch, v], gather_step(&groups, t, v, |a| &a.logits)));
        }
        let k = per_step(&p);
        let vars = self.record(DecoderOp { p, groups }, &inputs, outputs);
        vars.chunks_exact(k)
            .map(|o| DecoderStepVars {
                h: o[output::H],
                c: o[output::C],
                alpha: o[output::ALPHA],
                context: o[output::CONTEXT],
                gate: p.gate.then(|| o[output::GATE]),
                logits: o[output::logits(p.gate)],
            })
            .collect()
    }

    /// The op's sizes from its inputs' shapes, each checked.
    fn decoder_params(
        &self,
        regions: Var,
        h0: Var,
        c0: Var,
        words: &[Vec<usize>],
        w: &DecoderWeights<Var>,
    ) -> DecoderParams {
        assert!(!w.transposed, "decoder: teacher forcing reads PyTorch's layouts");
        let sr = self.shape(regions).clone();
        assert_eq!(sr.rank(), 3, "decoder: regions {sr} are not [B, S, d]");
        let (batch, hidden) = (sr.dim(0), sr.dim(2));
        let sw = self.shape(w.embed).clone();
        assert_eq!(sw.rank(), 2, "decoder: embedding {sw} is not [V, d_e]");
        let p = DecoderParams {
            batch,
            regions: sr.dim(1),
            hidden,
            embed: sw.dim(1),
            vocab: sw.dim(0),
            steps: words.len(),
            gate: w.gate.is_some(),
        };
        let names = DecoderWeights::names(p.gate).list().into_iter().chain(["h_0", "c_0"]);
        let vars = w.list().into_iter().chain([h0, c0]);
        let shapes = p.weight_shapes().list().into_iter().chain([vec![batch, hidden], vec![batch, hidden]]);
        for ((name, var), dims) in names.zip(vars).zip(shapes) {
            assert_eq!(self.shape(var).dims(), &dims[..], "decoder: {name} is {}, not {dims:?}", self.shape(var));
        }
        assert!(words.iter().all(|w| w.len() == batch), "decoder: every step needs {batch} words");
        p
    }
}

/// One word of decoding as one op (kernels/decoder/step.rs), for inference tapes: it has
/// no backward. Its outputs are `DecoderStepVars`, the values `Decoder::step` gives.
struct DecoderStepOp(StepParams);

impl<T: Float> Op<T> for DecoderStepOp {
    fn name(&self) -> &'static str {
        "decoder_step"
    }
    fn attributes(&self) -> String {
        let p = &self.0;
        format!(
            "B {} S {} hidden {} embed {} vocab {} gate {} shared regions {}",
            p.batch, p.regions, p.hidden, p.embed, p.vocab, p.gate, p.shared_regions
        )
    }
    fn macs(&self) -> u64 {
        let p = &self.0;
        let (b, d) = (p.batch as u64, p.hidden as u64);
        let gate = if p.gate { b * d * d } else { 0 };
        b * 4 * d * (2 * d + p.embed as u64) + 2 * b * p.regions as u64 * d + gate + b * d * p.vocab as u64
    }
    fn backward(&self, _: &mut BackwardCtx<'_, T>) {
        unreachable!("decoder_step is recorded on inference tapes only")
    }
    fn reads(&self) -> Reads {
        Reads::INPUTS
    }
}

impl<T: Float> Tape<'_, T> {
    /// One decoding step for B rows on an inference tape: regions [B, S, d] (or [1, S, d],
    /// one image every row attends over), h and c [B, d], `words` the B words written
    /// last, attending as `attend` says. Its outputs are taken from the pool.
    pub fn decoder_step(
        &mut self,
        regions: Var,
        h: Var,
        c: Var,
        words: &[usize],
        w: &DecoderWeights<Var>,
        attend: Attend<&[usize]>,
    ) -> DecoderStepVars {
        assert!(!self.is_recording(), "decoder_step has no backward: it is for inference tapes");
        let (sr, sh, se) = (self.shape(regions).clone(), self.shape(h).clone(), self.shape(w.embed).clone());
        assert!(
            sr.rank() == 3 && sh.rank() == 2 && se.rank() == 2,
            "decoder_step: regions {sr}, h {sh}, embedding {se}"
        );
        let (batch, hidden) = (sh.dim(0), sh.dim(1));
        let p = StepParams {
            batch,
            regions: sr.dim(1),
            hidden,
            embed: se.dim(1),
            vocab: se.dim(0),
            gate: w.gate.is_some(),
            shared_regions: sr.dim(0) == 1 && batch != 1,
        };
        assert!(sr.dim(0) == batch || sr.dim(0) == 1, "decoder_step: regions {sr} for {batch} rows");
        assert_eq!(sr.dim(2), hidden, "decoder_step: regions {sr} are not [·, S, {hidden}]");
        assert_eq!(self.shape(c), &sh, "decoder_step: c {} is not h's {sh}", self.shape(c));
        assert_eq!(words.len(), batch, "decoder_step: {} words for {batch} rows", words.len());
        let (d, s, v) = (hidden, p.regions, p.vocab);
        let mut h_out = self.output_buffer([batch, d]);
        let mut c_out = self.output_buffer([batch, d]);
        let mut alpha = self.output_buffer([batch, s]);
        let mut context = self.output_buffer([batch, d]);
        let mut gate = p.gate.then(|| self.output_buffer([batch, d]));
        let mut logits = self.output_buffer([batch, v]);
        let inputs = inputs(regions, h, c, w);
        let weights = weights(|i| self.data(inputs[i]), p.gate, w.transposed);
        let out = StepOutputs {
            h: &mut h_out.data,
            c: &mut c_out.data,
            alpha: &mut alpha.data,
            context: &mut context.data,
            gate: gate.as_mut().map(|g| &mut g.data[..]),
            logits: &mut logits.data,
        };
        let (r, h, c) = (self.data(regions), self.data(h), self.data(c));
        decoder_step_forward(out, r, h, c, words, &weights, &p, attend, self.par());
        let mut outputs = vec![h_out, c_out, alpha, context];
        outputs.extend(gate);
        outputs.push(logits);
        let vars = self.record(DecoderStepOp(p), &inputs, outputs);
        DecoderStepVars {
            h: vars[output::H],
            c: vars[output::C],
            alpha: vars[output::ALPHA],
            context: vars[output::CONTEXT],
            gate: p.gate.then(|| vars[output::GATE]),
            logits: vars[output::logits(p.gate)],
        }
    }
}
