//! Evaluating a model on a labelled set: every image decoded greedily, its sentence read
//! back as reasons, actions derived, and the paper's Table 2 columns computed.

use super::baselines::{baselines, Baselines};
use super::grounding::{Grounding, GroundingTally};
use super::metrics::{bleu_counts, corpus_bleu, f1_scores, sentence_bleu, BleuCounts, F1Scores};
use crate::data::bddoia::Sample;
use crate::data::loader::load_images;
use crate::data::masks::{mask_bit, ReasonMasks};
use crate::data::reasons::Vocabulary;
use crate::describe::{DescribeOptions, Explanation};
use crate::dist::{gather, Collective};
use crate::error::Result;
use crate::models::decode::Sentence;
use crate::models::RiaModel;
use crate::params::ParamStore;
use crate::pool::BufferPool;
use crate::tape::Tape;
use serde::Serialize;

/// One frame's prediction and what every Table 2 figure needs of it (so that intervals
/// and paired comparisons can recompute the figures from an eval JSON's frames).
#[derive(Clone, Debug, Serialize, serde::Deserialize)]
pub struct Prediction {
    pub file_name: String,
    pub sentence: String,
    pub reasons: Vec<bool>,
    pub truth: Vec<bool>,
    pub actions: Vec<bool>,
    pub true_actions: Vec<bool>,
    pub malformed: Vec<String>,
    /// The sentence's BLEU-4 against the label's, and its share of corpus BLEU.
    pub bleu4: f64,
    pub bleu_counts: BleuCounts,
    #[serde(skip)]
    pub decoded: Sentence,
}

#[derive(Clone, Debug, Serialize)]
pub struct EvalReport {
    pub images: usize,
    /// 1: greedy decoding; k > 1: beam search of width k.
    pub beam: usize,
    /// Mean sentence-level BLEU-4 (Chen & Cherry smoothing 1), special tokens stripped, `<;>` kept.
    pub bleu4: f64,
    pub corpus_bleu4: f64,
    /// Bootstrap 95 % intervals over images (eval/intervals.rs), when computed; the F1
    /// scores' are theirs.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub bleu4_ci95: Option<[f64; 2]>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub corpus_bleu4_ci95: Option<[f64; 2]>,
    pub reason_names: Vec<String>,
    pub reasons: F1Scores,
    pub action_names: Vec<String>,
    pub actions: F1Scores,
    /// Generated pieces that were no reason's phrase.
    pub malformed: usize,
    pub grounding: Option<Grounding>,
    /// What predictors that never look at the images score on these frames' labels.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub baselines: Option<Baselines>,
    pub predictions: Vec<Prediction>,
}

/// Tokens BLEU compares: the sentence without `<SOS>`, `<EOS>` and `<NULL>`, `<;>` kept.
fn bleu_tokens(tokens: &[usize], vocab: &Vocabulary) -> Vec<usize> {
    tokens
        .iter()
        .copied()
        .skip_while(|&t| t == vocab.sos())
        .take_while(|&t| t != vocab.eos())
        .filter(|&t| t != vocab.null())
        .collect()
}

/// Decodes every sample (greedily, or by beam search of width `beam`), `batch` frames at
/// a time, and computes the report.
pub fn evaluate(
    model: &RiaModel,
    store: &mut ParamStore<f32>,
    samples: &[Sample],
    vocab: &Vocabulary,
    batch: usize,
    beam: usize,
) -> Result<EvalReport> {
    evaluate_on(model, store, samples, vocab, batch, beam, &crate::dist::Single)
}

/// `evaluate` with its batches shared out over `dist`'s ranks (each batch computed as
/// one process computes it, then every rank holds every prediction): the same figures.
pub fn evaluate_on(
    model: &RiaModel,
    store: &mut ParamStore<f32>,
    samples: &[Sample],
    vocab: &Vocabulary,
    batch: usize,
    beam: usize,
    dist: &dyn Collective,
) -> Result<EvalReport> {
    let cfg = &model.cfg;
    let opts = DescribeOptions { beam, ..DescribeOptions::default() };
    let chunks: Vec<&[Sample]> = samples.chunks(batch.max(1)).collect();
    let mut pool = BufferPool::for_inference();
    let pieces = gather(dist, chunks.len(), |k| {
        let refs: Vec<&Sample> = chunks[k].iter().collect();
        let images = load_images(&refs, cfg.image_h, cfg.image_w)?;
        let mut tape = Tape::inference(store);
        tape.set_pool(pool.hand_over());
        let x = tape.input(images);
        let sentences = sentences(model.describe(&mut tape, x, vocab, &opts));
        pool = tape.into_pool();
        Ok(sentences)
    })?;
    let mut predictions = Vec::with_capacity(samples.len());
    for (chunk, sentences) in chunks.iter().zip(pieces) {
        let refs: Vec<&Sample> = chunk.iter().collect();
        predictions.extend(predict(&refs, vocab, explanations(vocab, sentences)));
    }
    report(predictions, samples, vocab, cfg.feature_size(), beam)
}

/// Explanations' sentences: what ranks exchange (the rest of an explanation follows from them).
pub fn sentences(explanations: Vec<Explanation>) -> Vec<Sentence> {
    explanations.into_iter().map(|e| e.sentence).collect()
}

/// The explanations of `sentences`, read back.
pub fn explanations(vocab: &Vocabulary, sentences: Vec<Sentence>) -> Vec<Explanation> {
    sentences.into_iter().map(|s| Explanation::new(vocab, s)).collect()
}

/// The samples' predictions from their explanations.
pub fn predict(samples: &[&Sample], vocab: &Vocabulary, explanations: Vec<Explanation>) -> Vec<Prediction> {
    samples
        .iter()
        .zip(explanations)
        .map(|(s, e)| Prediction {
            file_name: s.file_name.clone(),
            sentence: e.text,
            true_actions: vocab.set.actions(&s.reasons),
            actions: e.actions,
            reasons: e.reasons,
            truth: s.reasons.clone(),
            malformed: e.malformed,
            bleu4: f64::NAN,
            bleu_counts: BleuCounts::default(),
            decoded: e.sentence,
        })
        .collect()
}

/// The paper's Table 2 columns, the per-class table and grounding from the predictions
/// of `samples` (in order); `grid` is the feature map's h × w.
pub fn report(
    mut predictions: Vec<Prediction>,
    samples: &[Sample],
    vocab: &Vocabulary,
    grid: (usize, usize),
    beam: usize,
) -> Result<EvalReport> {
    let (grid_h, grid_w) = grid;
    let pairs: Vec<(Vec<usize>, Vec<usize>)> = predictions
        .iter()
        .zip(samples)
        .map(|(p, s)| (bleu_tokens(&p.decoded.tokens, vocab), bleu_tokens(&vocab.encode(&s.reasons), vocab)))
        .collect();
    for (p, (c, r)) in predictions.iter_mut().zip(&pairs) {
        p.bleu4 = sentence_bleu(c, r);
        p.bleu_counts = bleu_counts(c, r);
    }
    let bleu4 = predictions.iter().map(|p| p.bleu4).sum::<f64>() / pairs.len().max(1) as f64;

    // Grounding: every correctly generated reason of an image that has masks.
    let reason_names: Vec<String> = vocab.set.phrases().iter().map(|s| s.to_string()).collect();
    let mut tally = GroundingTally::new(reason_names.len());
    let mut any_mask = false;
    for (frame, (p, s)) in predictions.iter().zip(samples).enumerate() {
        let Some(mask_path) = &s.mask else { continue };
        any_mask = true;
        let masks = ReasonMasks::load(mask_path)?;
        add_generated_grounding(&mut tally, frame, &masks, vocab, &p.decoded, &s.reasons, (grid_h, grid_w));
    }
    let grounding = any_mask.then(|| tally.summary(&reason_names));

    let pred_reasons: Vec<Vec<bool>> = predictions.iter().map(|p| p.reasons.clone()).collect();
    let true_reasons: Vec<Vec<bool>> = predictions.iter().map(|p| p.truth.clone()).collect();
    let pred_actions: Vec<Vec<bool>> = predictions.iter().map(|p| p.actions.clone()).collect();
    let true_actions: Vec<Vec<bool>> = predictions.iter().map(|p| p.true_actions.clone()).collect();
    Ok(EvalReport {
        images: predictions.len(),
        beam,
        bleu4,
        corpus_bleu4: corpus_bleu(&pairs),
        bleu4_ci95: None,
        corpus_bleu4_ci95: None,
        reason_names,
        reasons: f1_scores(&pred_reasons, &true_reasons),
        action_names: vocab.set.action_names().iter().map(|s| s.to_string()).collect(),
        actions: f1_scores(&pred_actions, &true_actions),
        malformed: predictions.iter().map(|p| p.malformed.len()).sum(),
        grounding,
        baselines: None,
        predictions,
    })
}

impl EvalReport {
    /// The blind baselines of these frames' labels, the constants chosen on `train`'s
    /// (eval/baselines.rs).
    pub fn attach_baselines(&mut self, vocab: &Vocabulary, train: &[Vec<bool>], draws: usize, seed: u64) {
        let truth: Vec<Vec<bool>> = self.predictions.iter().map(|p| p.truth.clone()).collect();
        self.baselines = Some(baselines(vocab.set, train, &truth, draws, seed));
    }

    /// BLEU-4, reasons F1, reasons mF1, actions F1, actions mF1: the figures the blind
    /// baselines have too.
    pub fn five(&self) -> [f64; 5] {
        [self.bleu4, self.reasons.f1, self.reasons.mf1, self.actions.f1, self.actions.mf1]
    }

    /// The blind baselines beneath the model's row, in its columns, and the model's
    /// margin over the best of them.
    fn baseline_rows(&self, b: &Baselines) -> String {
        // The five figures in the model row's columns (corpus BLEU and micro F1 blank).
        let row = |name: &str, f: [String; 5]| {
            let [b4, f1, mf1, af1, amf1] = f;
            format!("{name:<16} {b4:>8} {:>8} {f1:>8} {mf1:>8} {:>8} {af1:>8} {amf1:>8}\n", "", "")
        };
        let show = |v: f64| if v.is_finite() { format!("{v:.3}") } else { "–".into() };
        let mut s = String::from("blind baselines (labels only: what never looking at the image scores):\n");
        for (name, figures) in b.rows() {
            s += &row(name, figures.five().map(show));
        }
        let (ours, best) = (self.five(), b.best());
        let margin = |k: usize| {
            let d = ours[k] - best[k];
            if d.is_finite() {
                format!("{d:+.3}")
            } else {
                "–".into()
            }
        };
        s + &row("ria − best", std::array::from_fn(margin))
    }

    /// The paper's Table 2 layout, then the per-class table and grounding.
    pub fn table(&self) -> String {
        let mut s = String::new();
        s += &format!("{} images\n\n", self.images);
        s += &format!(
            "{:<16} {:>8} {:>8} {:>8} {:>8} {:>8} {:>8} {:>8}\n",
            "", "BLEU-4", "corpus", "F1", "mF1", "microF1", "act F1", "act mF1"
        );
        let show = |v: f64| if v.is_finite() { format!("{v:.3}") } else { "–".into() };
        s += &format!(
            "{:<16} {:>8} {:>8} {:>8} {:>8} {:>8} {:>8} {:>8}\n",
            "ria",
            show(self.bleu4),
            show(self.corpus_bleu4),
            show(self.reasons.f1),
            show(self.reasons.mf1),
            show(self.reasons.micro_f1),
            show(self.actions.f1),
            show(self.actions.mf1)
        );
        let ci = |c: Option<[f64; 2]>| c.map_or("–".to_string(), |[lo, hi]| format!("{lo:.3}–{hi:.3}"));
        if self.bleu4_ci95.is_some() {
            s += &format!(
                "  95 % intervals over frames: BLEU-4 {}, corpus {}, F1 {}, mF1 {}, micro F1 {}, act F1 {}, act mF1 {}\n",
                ci(self.bleu4_ci95),
                ci(self.corpus_bleu4_ci95),
                ci(self.reasons.f1_ci95),
                ci(self.reasons.mf1_ci95),
                ci(self.reasons.micro_f1_ci95),
                ci(self.actions.f1_ci95),
                ci(self.actions.mf1_ci95)
            );
        }
        if let Some(b) = &self.baselines {
            s += &self.baseline_rows(b);
        }
        s += "\n";
        s += &format!("{:<30} {:>7} {:>6} {:>6} {:>6} {:>7}\n", "class", "support", "tp", "fp", "fn", "F1");
        for (names, scores) in [(&self.reason_names, &self.reasons), (&self.action_names, &self.actions)] {
            for (n, k) in names.iter().zip(&scores.per_class) {
                let f1 = match k.support {
                    0 => "no support".to_string(),
                    _ => format!("{:.3}", super::metrics::f1(k.tp, k.fp, k.fn_)),
                };
                s += &format!("{:<30} {:>7} {:>6} {:>6} {:>6} {:>10}\n", n, k.support, k.tp, k.fp, k.fn_, f1);
            }
        }
        let unsupported = self.reasons.per_class.len() - self.reasons.mf1_classes + self.actions.per_class.len()
            - self.actions.mf1_classes;
        if unsupported > 0 {
            s += "(mF1 is over the classes with support in these images; a class with none has no F1)\n";
        }
        if self.malformed > 0 {
            s += &format!("\n{} generated pieces were no reason's phrase (counted as no reason)\n", self.malformed);
        }
        if let Some(g) = &self.grounding {
            s += "\n";
            s += &g.table("attention grounding, correctly generated reasons");
        }
        s
    }
}

/// Judges every correctly generated reason of one sentence whose mask exists: its words'
/// maps against the mask (grounding.rs).
pub fn add_generated_grounding(
    tally: &mut GroundingTally,
    frame: usize,
    masks: &ReasonMasks,
    vocab: &Vocabulary,
    sentence: &Sentence,
    truth: &[bool],
    grid: (usize, usize),
) {
    for (r, span) in vocab.reason_spans(&sentence.tokens) {
        let Some(bit) = mask_bit(vocab.set, r).filter(|&b| truth[r] && masks.has(b)) else { continue };
        let maps: Vec<&[f32]> = sentence.attention[span].iter().map(Vec::as_slice).collect();
        tally.add(frame, r, &maps, &masks.cell_shares(bit, grid.0, grid.1));
    }
}
