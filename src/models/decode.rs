//! Writing sentences: greedy decoding and beam search over the decoder, on an inference
//! tape. Every word comes with its log-probability and the attention map it was
//! written with (the alpha of its step, S = h·w values in row-major map order).

use super::decoder::{Attend, Decoder, DecoderState};
use crate::tape::{Tape, Var};
use ria_kernels::softmax::log_sum_exp;
use ria_kernels::Float;

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct DecodeConfig {
    pub sos: usize,
    pub eos: usize,
    /// At most this many words (the `<EOS>` included).
    pub max_len: usize,
    /// The model's attention, or an intervention in its place (the audit's).
    pub attend: Attend,
}

/// One generated sentence.
#[derive(Clone, Debug, Default, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Sentence {
    /// Token ids, ending in `<EOS>` unless max_len was reached first.
    pub tokens: Vec<usize>,
    /// log p of each token given the ones before it.
    pub log_probs: Vec<f64>,
    /// For each token, the attention over the S regions it was written with.
    pub attention: Vec<Vec<f32>>,
}

impl Sentence {
    /// Σ log p: the score beam search ranks by.
    pub fn score(&self) -> f64 {
        self.log_probs.iter().sum()
    }
}

/// log_softmax of each row of logits, in f64: z − log Σ exp z.
fn log_softmax_rows<T: Float>(logits: &[T], vocab: usize) -> Vec<Vec<f64>> {
    logits
        .chunks_exact(vocab)
        .map(|row| {
            let row: Vec<f64> = row.iter().map(|v| v.to_f64()).collect();
            let lse = log_sum_exp(&row);
            row.iter().map(|v| v - lse).collect()
        })
        .collect()
}

/// Frees what a step made, keeping only the state it moved to.
fn release_step<T: Float>(tape: &mut Tape<'_, T>, vars: &[Var]) {
    for &v in vars {
        tape.release(v);
    }
}

/// Greedy decoding of a batch: at each step every image takes its most probable word
/// (the lowest id on a tie). features: the encoder's [B, S, f], S regions of f values.
pub fn greedy<T: Float>(decoder: &Decoder, tape: &mut Tape<'_, T>, features: Var, cfg: &DecodeConfig) -> Vec<Sentence> {
    let batch = tape.shape(features).dim(0);
    let vocab = decoder.cfg.vocab;
    let mut state = decoder.start(tape, features);
    let weights = decoder.decoding_weights(tape, batch);
    let mut sentences = vec![Sentence { tokens: vec![], log_probs: vec![], attention: vec![] }; batch];
    let mut previous = vec![cfg.sos; batch];
    let mut done = vec![false; batch];
    for t in 0..cfg.max_len {
        let (old_h, old_c) = (state.h, state.c);
        let step = decoder.step(tape, &mut state, &previous, &weights, cfg.attend);
        tag_step(tape, t, &step);
        let rows = log_softmax_rows(tape.data(step.logits), vocab);
        let regions_count = tape.shape(step.alpha).dim(1);
        for b in 0..batch {
            if done[b] {
                continue;
            }
            let (best, lp) =
                rows[b]
                    .iter()
                    .enumerate()
                    .fold((0, f64::NEG_INFINITY), |acc, (i, &v)| if v > acc.1 { (i, v) } else { acc });
            let s = &mut sentences[b];
            s.tokens.push(best);
            s.log_probs.push(lp);
            s.attention.push(
                tape.data(step.alpha)[b * regions_count..(b + 1) * regions_count]
                    .iter()
                    .map(|v| v.to_f64() as f32)
                    .collect(),
            );
            previous[b] = best;
            done[b] = best == cfg.eos;
        }
        release_step(tape, &[step.logits, step.alpha, step.context, old_h, old_c]);
        if let Some(g) = step.gate {
            tape.release(g);
        }
        if done.iter().all(|&d| d) {
            break;
        }
    }
    sentences
}

/// Teacher-forced scoring: each image's given sentence (token ids without `<SOS>`, up to
/// its `<EOS>` or `cfg.max_len` words) fed word by word, with the log-probability the
/// decoder gives each token and the attention it is written with. features: [B, S, f].
pub fn score<T: Float>(
    decoder: &Decoder,
    tape: &mut Tape<'_, T>,
    features: Var,
    sentences: &[Vec<usize>],
    cfg: &DecodeConfig,
) -> Vec<Sentence> {
    let batch = tape.shape(features).dim(0);
    assert_eq!(sentences.len(), batch, "score: {} sentences for {batch} images", sentences.len());
    let vocab = decoder.cfg.vocab;
    let lengths: Vec<usize> = sentences.iter().map(|s| s.len().min(cfg.max_len)).collect();
    let steps = lengths.iter().copied().max().unwrap_or(0);
    let mut state = decoder.start(tape, features);
    let weights = decoder.decoding_weights(tape, batch);
    let mut scored = vec![Sentence { tokens: vec![], log_probs: vec![], attention: vec![] }; batch];
    for t in 0..steps {
        let previous: Vec<usize> =
            sentences.iter().map(|s| if t == 0 { cfg.sos } else { s.get(t - 1).copied().unwrap_or(cfg.eos) }).collect();
        let (old_h, old_c) = (state.h, state.c);
        let step = decoder.step(tape, &mut state, &previous, &weights, cfg.attend);
        let rows = log_softmax_rows(tape.data(step.logits), vocab);
        let s_count = tape.shape(step.alpha).dim(1);
        for (b, out) in scored.iter_mut().enumerate().filter(|(b, _)| t < lengths[*b]) {
            let token = sentences[b][t];
            out.tokens.push(token);
            out.log_probs.push(rows[b][token]);
            out.attention.push(
                tape.data(step.alpha)[b * s_count..(b + 1) * s_count].iter().map(|v| v.to_f64() as f32).collect(),
            );
        }
        release_step(tape, &[step.logits, step.alpha, step.context, old_h, old_c]);
        if let Some(g) = step.gate {
            tape.release(g);
        }
    }
    scored
}

/// Beam search of width k for one image (features: [1, S, f]): keeps the k most probable
/// partial sentences by Σ log p; a hypothesis that writes `<EOS>` is finished. Stops when
/// k are finished or after max_len words, and returns the finished one with the highest
/// score (an unfinished one only if none finished). Ties go to the earlier candidate
/// (lower beam, then lower token id), so the result is deterministic.
///
/// A hypothesis is its last word, kept in a tree: each word points at the word before
/// it (`Word::parent`), and its attention row sits in one arena. Extending a hypothesis
/// adds one word instead of copying the whole sentence, which would copy every kept
/// sentence at every step (docs/performance.md); the sentence is read back at the end.
pub fn beam_search<T: Float>(
    decoder: &Decoder,
    tape: &mut Tape<'_, T>,
    features: Var,
    cfg: &DecodeConfig,
    width: usize,
) -> Sentence {
    assert!(width >= 1, "beam width must be at least 1");
    assert_eq!(tape.shape(features).dim(0), 1, "beam search decodes one image at a time");
    let vocab = decoder.cfg.vocab;
    let start = decoder.start(tape, features);
    let weights = decoder.decoding_weights(tape, width);
    let mut state = start;
    let mut tree = Tree::default();
    // The hypotheses: their last word (None before the first) and Σ log p, summed as
    // `Sentence::score` sums (from the same start, in the same order).
    let empty_score: f64 = std::iter::empty::<f64>().sum();
    let mut live: Vec<(Option<usize>, f64)> = vec![(None, empty_score)];
    let mut finished: Vec<(Option<usize>, f64)> = Vec::new();
    for t in 0..cfg.max_len {
        let previous: Vec<usize> = live.iter().map(|&(w, _)| w.map_or(cfg.sos, |w| tree.words[w].token)).collect();
        let step = decoder.step(tape, &mut state, &previous, &weights, cfg.attend);
        tag_step(tape, t, &step);
        let rows = log_softmax_rows(tape.data(step.logits), vocab);
        let s_count = tape.shape(step.alpha).dim(1);
        // Every (beam, token) candidate, best first; stable sort keeps ties in (beam, token) order.
        let mut candidates: Vec<(usize, usize, f64)> = rows
            .iter()
            .enumerate()
            .flat_map(|(b, row)| row.iter().enumerate().map(move |(v, &lp)| (b, v, lp)))
            .collect();
        candidates.sort_by(|x, y| (live[y.0].1 + y.2).total_cmp(&(live[x.0].1 + x.2)));
        let keep = width - finished.len();
        let mut next_live = Vec::new();
        let mut parents = Vec::new();
        for &(b, v, lp) in candidates.iter().take(keep) {
            let alpha = tape.data(step.alpha)[b * s_count..(b + 1) * s_count].iter().map(|a| a.to_f64() as f32);
            let word = tree.push(live[b].0, v, lp, alpha);
            let hypothesis = (Some(word), live[b].1 + lp);
            if v == cfg.eos {
                finished.push(hypothesis);
            } else {
                next_live.push(hypothesis);
                parents.push(b);
            }
        }
        let old = [step.logits, step.alpha, step.context];
        release_step(tape, &old);
        if finished.len() >= width || next_live.is_empty() {
            break;
        }
        // The surviving hypotheses continue from their parents' states.
        state = reorder(tape, &state, &parents);
        live = next_live;
        if t + 1 == cfg.max_len {
            finished.append(&mut live);
        }
    }
    if finished.is_empty() {
        finished = live;
    }
    let (best, _) = finished
        .into_iter()
        .fold(None::<(Option<usize>, f64)>, |best, h| match best {
            Some(b) if b.1 >= h.1 => Some(b),
            _ => Some(h),
        })
        .expect("beam search keeps at least one hypothesis");
    tree.sentence(best)
}

/// The words of every hypothesis beam search made, each pointing at the one before it.
#[derive(Default)]
struct Tree {
    words: Vec<Word>,
    /// The attention rows, one per word, in the order the words were made (all of one
    /// length, the number of regions).
    attention: Vec<f32>,
}

struct Word {
    parent: Option<usize>,
    token: usize,
    log_prob: f64,
}

impl Tree {
    /// Adds `token` after the word `parent` (None: the sentence's first), written with
    /// attention `alpha`; returns the new word's index.
    fn push(&mut self, parent: Option<usize>, token: usize, log_prob: f64, alpha: impl Iterator<Item = f32>) -> usize {
        self.attention.extend(alpha);
        self.words.push(Word { parent, token, log_prob });
        self.words.len() - 1
    }

    /// The sentence that ends at word `last`.
    fn sentence(&self, last: Option<usize>) -> Sentence {
        let mut path = Vec::new();
        let mut at = last;
        while let Some(w) = at {
            path.push(w);
            at = self.words[w].parent;
        }
        path.reverse();
        let regions = self.attention.len() / self.words.len().max(1);
        let row = |w: usize| self.attention[w * regions..(w + 1) * regions].to_vec();
        Sentence {
            tokens: path.iter().map(|&w| self.words[w].token).collect(),
            log_probs: path.iter().map(|&w| self.words[w].log_prob).collect(),
            attention: path.iter().map(|&w| row(w)).collect(),
        }
    }
}

/// The decoder state with its rows gathered by `parents` (the embedding op is a row
/// gather). Every hypothesis attends over the one copy of the image's regions [1, S, d]
/// (the step reads it for every row), so they stay as they are.
fn reorder<T: Float>(tape: &mut Tape<'_, T>, state: &DecoderState, parents: &[usize]) -> DecoderState {
    let h = tape.embedding(state.h, parents);
    let c = tape.embedding(state.c, parents);
    tape.release(state.h);
    tape.release(state.c);
    DecoderState { regions: state.regions, h, c }
}

/// Names a step's values for `ria trace`.
fn tag_step<T: Float>(tape: &mut Tape<'_, T>, t: usize, step: &super::DecoderStep) {
    tape.tag(step.alpha, || format!("decoder.step{t}.attention"));
    tape.tag(step.context, || format!("decoder.step{t}.context"));
    if let Some(g) = step.gate {
        tape.tag(g, || format!("decoder.step{t}.gate"));
    }
    tape.tag(step.h, || format!("decoder.step{t}.hidden"));
    tape.tag(step.c, || format!("decoder.step{t}.cell"));
    tape.tag(step.logits, || format!("decoder.step{t}.logits"));
}

/// Decodes every image of a batch (features: [B, S, f]): greedily when `beam` ≤ 1, else by
/// beam search of that width, one image at a time.
pub fn decode_batch<T: Float>(
    decoder: &Decoder,
    tape: &mut Tape<'_, T>,
    features: Var,
    cfg: &DecodeConfig,
    beam: usize,
) -> Vec<Sentence> {
    if beam <= 1 {
        return greedy(decoder, tape, features, cfg);
    }
    let shape = tape.shape(features).clone();
    let (b, s, f) = (shape.dim(0), shape.dim(1), shape.dim(2));
    let flat = tape.reshape(features, [b, s * f]);
    (0..b)
        .map(|i| {
            let row = tape.embedding(flat, &[i]); // the embedding op gathers row i
            let one = tape.reshape(row, [1, s, f]);
            tape.release(row);
            beam_search(decoder, tape, one, cfg, beam)
        })
        .collect()
}
