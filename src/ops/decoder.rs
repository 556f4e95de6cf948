//! The reason decoder teacher-forced over a whole sentence as one op (kernels/decoder.rs).
//! Every step's h, c, attention map, context, gate and logits are outputs of their own,
//! so the caller sees the same values as from T calls of `Decoder::step`.

use crate::tape::{BackwardCtx, Op, Reads, Tape, Var};
use crate::tensor::Tensor;
use rayon::prelude::*;
use ria_kernels::decoder::*;
use ria_kernels::{Float, Par};

/// The decoder's parameters as tape values.
#[derive(Clone, Copy, Debug)]
pub struct DecoderVars {
    pub weight_ih: Var,           // [4d, d + d_e]
    pub weight_hh: Var,           // [4d, d]
    pub bias_ih: Var,             // [4d]
    pub bias_hh: Var,             // [4d]
    pub gate: Option<(Var, Var)>, // weight [d, d], bias [d]
    pub out_weight: Var,          // [V, d]
    pub out_bias: Var,            // [V]
    pub embed: Var,               // [V, d_e]
}

/// One step's outputs.
#[derive(Clone, Copy, Debug)]
pub struct DecoderStepVars {
    pub h: Var,            // [B, d]
    pub c: Var,            // [B, d]
    pub alpha: Var,        // [B, S]
    pub context: Var,      // [B, d] after the gate
    pub gate: Option<Var>, // [B, d]
    pub logits: Var,       // [B, V]
}

/// The batch runs as this many fixed groups of images, side by side (one thread each
/// when there are threads). The recurrence is a chain of small products: sharing each
/// step's work between threads (its attention's images in parallel) made the decoder
/// step slower, 13.0 against 10.9 ms; whole groups of images need no hand-over per
/// step. The grouping depends on the batch size only, never on the thread count, so
/// neither do the bits.
const GROUPS: usize = 2;

/// The images of each group: `GROUPS` contiguous ranges of sizes as equal as can be
/// (fewer when the batch is smaller).
fn groups(batch: usize) -> Vec<std::ops::Range<usize>> {
    let g = GROUPS.min(batch).max(1);
    (0..g).map(|k| k * batch / g..(k + 1) * batch / g).collect()
}

/// One group's share: its parameters, words and activations.
struct Group<T> {
    images: std::ops::Range<usize>,
    p: DecoderParams,
    words: Vec<usize>, // [T, B_g]
    acts: DecoderActivations<T>,
}

struct DecoderOp<T> {
    p: DecoderParams,
    groups: Vec<Group<T>>,
}

impl<T> DecoderOp<T> {
    /// Outputs per step: h, c, alpha, context, (gate), logits.
    fn per_step(&self) -> usize {
        if self.p.gate {
            6
        } else {
            5
        }
    }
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
        let (d, s, v) = (p.hidden, p.regions, p.vocab);
        let k = self.per_step();
        // One group's output gradients: dense, time-major, zeros where none arrived.
        let dense = |g: &Group<T>, slot: usize, width: usize| -> Vec<T> {
            let bg = g.images.len();
            let mut out = vec![T::ZERO; p.steps * bg * width];
            for t in 0..p.steps {
                if let Some(grad) = ctx.output_grad(t * k + slot) {
                    out[t * bg * width..(t + 1) * bg * width]
                        .copy_from_slice(&grad[g.images.start * width..g.images.end * width]);
                }
            }
            out
        };
        let dout: Vec<Dense<T>> = self
            .groups
            .iter()
            .map(|g| Dense {
                h: dense(g, 0, d),
                c: dense(g, 1, d),
                alpha: dense(g, 2, s),
                context: dense(g, 3, d),
                gate: if p.gate { dense(g, 4, d) } else { Vec::new() },
                logits: dense(g, k - 1, v),
            })
            .collect();
        let regions = ctx.input(0);
        let w = weights(|i| ctx.input(i), p.gate);
        let par = ctx.par();
        let mut grads = ctx.input_grads().into_iter();
        let (dregions, dh0, dc0) = (grads.next().flatten(), grads.next().flatten(), grads.next().flatten());
        // The weights' gradients, in the order of `weights`. The first group accumulates
        // into them, every other group into zeroed scratch that is added afterwards in
        // group order: the same sums on any thread count.
        let mut weight_grads: Vec<Option<&mut [T]>> = grads.collect();
        let mut scratch: Vec<Vec<Vec<T>>> = self.groups[1..]
            .iter()
            .map(|_| weight_grads.iter().map(|g| g.as_ref().map_or(Vec::new(), |g| vec![T::ZERO; g.len()])).collect())
            .collect();
        {
            let mut jobs: Vec<Job<'_, T>> = Vec::new();
            let (mut dregions, mut dh0, mut dc0) = (dregions, dh0, dc0);
            let first: Vec<Option<&mut [T]>> = weight_grads.iter_mut().map(|g| g.as_deref_mut()).collect();
            let others = scratch
                .iter_mut()
                .map(|sc| sc.iter_mut().map(|v| (!v.is_empty()).then_some(v.as_mut_slice())).collect::<Vec<_>>());
            for ((gi, g), wg) in self.groups.iter().enumerate().zip(std::iter::once(first).chain(others)) {
                let n = g.images.len();
                jobs.push(Job {
                    group: g,
                    dout: &dout[gi],
                    regions: split_rows(&mut dregions, n * s * d),
                    h0: split_rows(&mut dh0, n * d),
                    c0: split_rows(&mut dc0, n * d),
                    weights: wg,
                });
            }
            let run = |job: &mut Job<'_, T>| {
                let mut wg = std::mem::take(&mut job.weights).into_iter();
                let mut next = || wg.next().flatten();
                let grads = DecoderGrads {
                    regions: job.regions.take(),
                    h0: job.h0.take(),
                    c0: job.c0.take(),
                    weight_ih: next(),
                    weight_hh: next(),
                    bias_ih: next(),
                    bias_hh: next(),
                    out_weight: next(),
                    out_bias: next(),
                    embed: next(),
                    gate_weight: next(),
                    gate_bias: next(),
                };
                let g = job.group;
                let images = g.images.start * s * d..g.images.end * s * d;
                decoder_backward(grads, &job.dout.view(), &g.acts, &regions[images], &g.words, &w, &g.p, Par::Seq);
            };
            if matches!(par, Par::Rayon(t) if t.get() > 1) {
                jobs.par_iter_mut().for_each(run);
            } else {
                jobs.iter_mut().for_each(run);
            }
        }
        for group in &scratch {
            for (total, part) in weight_grads.iter_mut().zip(group) {
                if let Some(total) = total {
                    ria_kernels::elementwise::accumulate(total, part);
                }
            }
        }
    }
    fn reads(&self) -> Reads {
        Reads::INPUTS
    }
}

/// One group's output gradients, dense and time-major (zeros where none arrived).
struct Dense<T> {
    h: Vec<T>,
    c: Vec<T>,
    alpha: Vec<T>,
    context: Vec<T>,
    gate: Vec<T>,
    logits: Vec<T>,
}

impl<T> Dense<T> {
    fn view(&self) -> DecoderOutputGrads<'_, T> {
        DecoderOutputGrads {
            h: &self.h,
            c: &self.c,
            alpha: &self.alpha,
            context: &self.context,
            gate: &self.gate,
            logits: &self.logits,
        }
    }
}

/// What one group's backward writes.
struct Job<'a, T> {
    group: &'a Group<T>,
    dout: &'a Dense<T>,
    regions: Option<&'a mut [T]>,
    h0: Option<&'a mut [T]>,
    c0: Option<&'a mut [T]>,
    weights: Vec<Option<&'a mut [T]>>,
}

/// The first `len` elements of `buf`, leaving the rest in it (None stays None).
fn split_rows<'a, T>(buf: &mut Option<&'a mut [T]>, len: usize) -> Option<&'a mut [T]> {
    let (head, tail) = buf.take()?.split_at_mut(len);
    *buf = Some(tail);
    Some(head)
}

/// The kernel's weights from the op's inputs, in the order `decoder_teacher_forcing`
/// records them: regions, h_0, c_0, then the weights, the gate's last.
fn weights<'a, T>(input: impl Fn(usize) -> &'a [T], gate: bool) -> DecoderWeights<'a, T> {
    DecoderWeights {
        weight_ih: input(3),
        weight_hh: input(4),
        bias_ih: input(5),
        bias_hh: input(6),
        out_weight: input(7),
        out_bias: input(8),
        embed: input(9),
        gate_weight: gate.then(|| input(10)),
        gate_bias: gate.then(|| input(11)),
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
        w: &DecoderVars,
    ) -> Vec<DecoderStepVars> {
        let sr = self.shape(regions).clone();
        assert_eq!(sr.rank(), 3, "decoder: regions {sr} are not [B, S, d]");
        let (batch, regions_n, hidden) = (sr.dim(0), sr.dim(1), sr.dim(2));
        let sw = self.shape(w.embed).clone();
        assert_eq!(sw.rank(), 2, "decoder: embedding {sw} is not [V, d_e]");
        let p = DecoderParams {
            batch,
            regions: regions_n,
            hidden,
            embed: sw.dim(1),
            vocab: sw.dim(0),
            steps: words.len(),
            gate: w.gate.is_some(),
        };
        for (name, var, dims) in [
            ("h_0", h0, vec![batch, hidden]),
            ("c_0", c0, vec![batch, hidden]),
            ("weight_ih", w.weight_ih, vec![4 * hidden, hidden + p.embed]),
            ("weight_hh", w.weight_hh, vec![4 * hidden, hidden]),
            ("bias_ih", w.bias_ih, vec![4 * hidden]),
            ("bias_hh", w.bias_hh, vec![4 * hidden]),
            ("out.weight", w.out_weight, vec![p.vocab, hidden]),
            ("out.bias", w.out_bias, vec![p.vocab]),
        ] {
            assert_eq!(self.shape(var).dims(), &dims[..], "decoder: {name} is {}, not {dims:?}", self.shape(var));
        }
        assert!(words.iter().all(|w| w.len() == batch), "decoder: every step needs {batch} words");
        let mut inputs =
            vec![regions, h0, c0, w.weight_ih, w.weight_hh, w.bias_ih, w.bias_hh, w.out_weight, w.out_bias, w.embed];
        if let Some((gw, gb)) = w.gate {
            inputs.extend([gw, gb]);
        }
        // Each group's words ([T, B_g]) and parameters; then the groups side by side.
        let mut groups: Vec<Group<T>> = groups(batch)
            .into_iter()
            .map(|images| Group {
                p: DecoderParams { batch: images.len(), ..p },
                words: words.iter().flat_map(|w| w[images.clone()].iter().copied()).collect(),
                images,
                acts: DecoderActivations::default(),
            })
            .collect();
        {
            let data = |i: usize| self.data(inputs[i]);
            let w = weights(data, p.gate);
            let (regions, h0, c0) = (data(0), data(1), data(2));
            let (s, d) = (regions_n, hidden);
            let run = |g: &mut Group<T>| {
                let (r, hc) = (g.images.start * s * d..g.images.end * s * d, g.images.start * d..g.images.end * d);
                decoder_forward(&mut g.acts, &regions[r], &h0[hc.clone()], &c0[hc], &g.words, &w, &g.p, Par::Seq);
            };
            if matches!(self.par(), Par::Rayon(t) if t.get() > 1) {
                groups.par_iter_mut().for_each(run);
            } else {
                groups.iter_mut().for_each(run);
            }
        }
        let (d, s, v, xw) = (hidden, regions_n, p.vocab, hidden + p.embed);
        // Step t's output `width` values per image, gathered from the groups.
        let gather = |t: usize, width: usize, pick: &dyn Fn(&DecoderActivations<T>) -> &[T]| -> Vec<T> {
            let mut out = Vec::with_capacity(batch * width);
            for g in &groups {
                let n = g.images.len() * width;
                out.extend_from_slice(&pick(&g.acts)[t * n..(t + 1) * n]);
            }
            out
        };
        let mut outputs = Vec::new();
        for t in 0..p.steps {
            outputs.push(Tensor::from_vec([batch, d], gather(t + 1, d, &|a| &a.h)));
            outputs.push(Tensor::from_vec([batch, d], gather(t + 1, d, &|a| &a.c)));
            outputs.push(Tensor::from_vec([batch, s], gather(t, s, &|a| &a.alpha)));
            let x = gather(t, xw, &|a| &a.x);
            let context: Vec<T> = x.chunks_exact(xw).flat_map(|row| row[..d].iter().copied()).collect();
            outputs.push(Tensor::from_vec([batch, d], context));
            if p.gate {
                outputs.push(Tensor::from_vec([batch, d], gather(t, d, &|a| &a.gate)));
            }
            outputs.push(Tensor::from_vec([batch, v], gather(t, v, &|a| &a.logits)));
        }
        let op = DecoderOp { p, groups };
        let k = op.per_step();
        let vars = self.record(op, &inputs, outputs);
        vars.chunks_exact(k)
            .map(|o| DecoderStepVars {
                h: o[0],
                c: o[1],
                alpha: o[2],
                context: o[3],
                gate: p.gate.then(|| o[4]),
                logits: o[k - 1],
            })
            .collect()
    }
}
