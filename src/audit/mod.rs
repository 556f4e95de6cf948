//! `ria audit`: is an explanation faithful? Three families of figures, each defined with
//! its source in docs/explain.md:
//!
//! 1. Grounding (needs reason masks): pointing game and attention mass inside the mask,
//!    pooled per reason and per word (eval/grounding.rs), over the correctly generated
//!    reasons and with the ground-truth sentence teacher-forced.
//! 2. Decoding interventions (no masks needed): the sentence decoded again with the
//!    attention uniform, permuted across regions, or with a zero context
//!    (`models::Attend`): reasons F1 and each reason's log-probability, against the
//!    model's own attention.
//! 3. Pixel interventions (pixels.rs): a generated reason's most attended cells (the
//!    fewest holding half its pooled attention) replaced by the frame's mean colour,
//!    against as many random cells: the share of reasons that disappear; and deletion
//!    curves (cells removed in attention order vs random order).
//!
//! One batch of frames at a time: load, encode once, decode, then every intervention on
//! the same encoded regions; the pixel interventions encode their modified frames.

mod pixels;
mod report;

pub use report::{AuditReport, DecodingFigures, DeletionFigures, PixelFigures, ReasonAudit};

use crate::data::bddoia::Sample;
use crate::data::loader::load_images;
use crate::data::masks::{mask_bit, ReasonMasks};
use crate::data::reasons::Vocabulary;
use crate::error::Result;
use crate::eval::grounding::{mean_map, GroundingTally};
use crate::eval::report::add_generated_grounding;
use crate::models::decode::{greedy, score, DecodeConfig, Sentence};
use crate::models::{Attend, RiaModel};
use crate::params::ParamStore;
use crate::tape::{Tape, Var};
use pixels::PixelTally;
use report::{DecodingTally, ImageAudit};

/// How the audit runs.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct AuditConfig {
    /// Frames encoded together.
    pub batch: usize,
    /// Seeds the permutation of `Attend::Permuted` and every random choice of cells.
    pub seed: u64,
    /// Points of each deletion curve after the first (the cells removed at point i are
    /// round(i·S / steps)); at most S.
    pub deletion_steps: usize,
    /// The masked cells are the fewest, most attended first, holding this share of a
    /// reason's pooled attention (0.5: half, the documented test).
    pub mask_share: f64,
}

impl Default for AuditConfig {
    fn default() -> Self {
        AuditConfig { batch: 16, seed: 2022, deletion_steps: 16, mask_share: 0.5 }
    }
}

/// The three decoding interventions, in report order.
pub const DECODING: [(&str, Attend); 3] =
    [("uniform", Attend::Uniform), ("permuted", Attend::Permuted { seed: 0 }), ("zero_context", Attend::ZeroContext)];

/// One generated reason of one frame, as the pixel interventions and the report see it.
#[derive(Clone, Debug)]
pub struct GeneratedReason {
    pub reason: usize,
    pub span: std::ops::Range<usize>,
    /// The mean of its words' attention maps: [S].
    pub pooled: Vec<f32>,
    /// Σ log p of its words in the generated sentence.
    pub log_prob: f64,
}

/// Audits a model on labelled frames.
pub fn audit(
    model: &RiaModel,
    store: &mut ParamStore<f32>,
    samples: &[Sample],
    vocab: &Vocabulary,
    cfg: &AuditConfig,
) -> Result<AuditReport> {
    let names: Vec<String> = vocab.set.phrases().iter().map(|s| s.to_string()).collect();
    let decode =
        DecodeConfig { sos: vocab.sos(), eos: vocab.eos(), max_len: vocab.sentence_len() + 4, attend: Attend::Model };
    let grid = model.cfg.feature_size();
    let mut generated = GroundingTally::new(names.len());
    let mut teacher_forced = GroundingTally::new(names.len());
    let mut any_mask = false;
    let mut decoding: Vec<DecodingTally> = DECODING.iter().map(|_| DecodingTally::new(names.len())).collect();
    let mut pixel = PixelTally::new(names.len(), grid.0 * grid.1, cfg.deletion_steps, cfg.mask_share);
    let mut base = DecodingTally::new(names.len());
    let mut images = Vec::with_capacity(samples.len());
    for (chunk_index, chunk) in samples.chunks(cfg.batch.max(1)).enumerate() {
        let refs: Vec<&Sample> = chunk.iter().collect();
        let frames = load_images(&refs, model.cfg.image_h, model.cfg.image_w)?;
        let masks: Vec<Option<ReasonMasks>> = crate::data::loader::load_masks(&refs)?;
        let mut tape = Tape::inference(store);
        let x = tape.input(frames.clone());
        let regions = model.encoder.regions(&mut tape, x, false);
        let sentences = greedy(&model.decoder, &mut tape, regions, &decode);
        let labels: Vec<Vec<usize>> = chunk.iter().map(|s| label_tokens(vocab, &s.reasons)).collect();
        let gt = score(&model.decoder, &mut tape, regions, &labels, &decode);
        for (k, sample) in chunk.iter().enumerate() {
            base.add_sentence(vocab, &sentences[k], &sample.reasons, None);
            let Some(m) = &masks[k] else { continue };
            any_mask = true;
            add_generated_grounding(&mut generated, m, vocab, &sentences[k], &sample.reasons, grid);
            add_teacher_forced_grounding(&mut teacher_forced, m, vocab, &gt[k], grid);
        }
        for ((_, attend), tally) in DECODING.iter().zip(&mut decoding) {
            let attend = match attend {
                Attend::Permuted { .. } => Attend::Permuted { seed: cfg.seed },
                other => *other,
            };
            run_decoding_intervention(model, &mut tape, regions, vocab, &decode, attend, &sentences, chunk, tally);
        }
        drop(tape);
        let reasons: Vec<Vec<GeneratedReason>> = sentences.iter().map(|s| generated_reasons(vocab, s)).collect();
        let first = chunk_index * cfg.batch.max(1);
        let per_image = pixel.run(model, store, vocab, &decode, &frames, &sentences, &reasons, first, cfg)?;
        for (k, sample) in chunk.iter().enumerate() {
            images.push(ImageAudit::new(
                sample,
                vocab,
                &sentences[k],
                &reasons[k],
                &per_image[k],
                masks[k].as_ref(),
                grid,
            ));
        }
    }
    let grounding = any_mask.then(|| (generated.summary(&names), teacher_forced.summary(&names)));
    Ok(AuditReport::assemble(&names, samples.len(), &base, grounding, &decoding, &pixel, images))
}

/// A label as the sentence teacher forcing scores: without `<SOS>`, up to its `<EOS>`.
fn label_tokens(vocab: &Vocabulary, reasons: &[bool]) -> Vec<usize> {
    let label = vocab.encode(reasons);
    let end = label.iter().position(|&t| t == vocab.eos()).map_or(label.len(), |p| p + 1);
    label[1..end].to_vec()
}

/// Every reason of the ground-truth sentence whose mask exists, judged with the attention
/// the decoder writes its words with when the sentence is teacher-forced.
fn add_teacher_forced_grounding(
    tally: &mut GroundingTally,
    masks: &ReasonMasks,
    vocab: &Vocabulary,
    scored: &Sentence,
    grid: (usize, usize),
) {
    for (r, span) in vocab.reason_spans(&scored.tokens) {
        let Some(bit) = mask_bit(vocab.set, r).filter(|&b| masks.has(b)) else { continue };
        let maps: Vec<&[f32]> = scored.attention[span].iter().map(Vec::as_slice).collect();
        tally.add(r, &maps, &masks.cell_shares(bit, grid.0, grid.1));
    }
}

/// The reasons a sentence states, each with its pooled attention and log-probability.
pub fn generated_reasons(vocab: &Vocabulary, sentence: &Sentence) -> Vec<GeneratedReason> {
    vocab
        .reason_spans(&sentence.tokens)
        .into_iter()
        .map(|(reason, span)| {
            let maps: Vec<&[f32]> = sentence.attention[span.clone()].iter().map(Vec::as_slice).collect();
            GeneratedReason {
                reason,
                pooled: mean_map(&maps),
                log_prob: sentence.log_probs[span.clone()].iter().sum(),
                span,
            }
        })
        .collect()
}

/// One decoding intervention on one batch: decoded again (for F1) and the generated
/// sentences scored again (for each reason's log-probability), attending as `attend` says.
#[allow(clippy::too_many_arguments)]
fn run_decoding_intervention(
    model: &RiaModel,
    tape: &mut Tape<'_, f32>,
    regions: Var,
    vocab: &Vocabulary,
    decode: &DecodeConfig,
    attend: Attend,
    sentences: &[Sentence],
    chunk: &[Sample],
    tally: &mut DecodingTally,
) {
    let cfg = DecodeConfig { attend, ..*decode };
    let redecoded = greedy(&model.decoder, tape, regions, &cfg);
    let tokens: Vec<Vec<usize>> = sentences.iter().map(|s| s.tokens.clone()).collect();
    let rescored = score(&model.decoder, tape, regions, &tokens, &cfg);
    for (k, sample) in chunk.iter().enumerate() {
        tally.add_sentence(vocab, &redecoded[k], &sample.reasons, Some((&sentences[k], &rescored[k])));
    }
}
