//! Evaluating a model on a labelled set: every image decoded greedily, its sentence read
//! back as reasons, actions derived, and the paper's Table 2 columns computed.

use super::grounding::{ground, mean_map, Mask};
use super::metrics::{corpus_bleu, f1_scores, sentence_bleu, F1Scores};
use crate::data::bddoia::Sample;
use crate::data::loader::{load_images, load_mask};
use crate::data::reasons::Vocabulary;
use crate::error::Result;
use crate::models::decode::{decode_batch, DecodeConfig, Sentence};
use crate::models::RiaModel;
use crate::params::ParamStore;
use crate::tape::Tape;
use serde::Serialize;

#[derive(Clone, Debug, Serialize)]
pub struct Prediction {
    pub file_name: String,
    pub sentence: String,
    pub reasons: Vec<bool>,
    pub truth: Vec<bool>,
    pub actions: Vec<bool>,
    pub true_actions: Vec<bool>,
    pub malformed: Vec<String>,
    #[serde(skip)]
    pub decoded: Sentence,
}

#[derive(Clone, Debug, Serialize)]
pub struct ReasonGrounding {
    pub reason: String,
    /// Correctly generated reasons whose mask was checked.
    pub count: usize,
    pub mass: f64,
    pub pointing: f64,
}

#[derive(Clone, Debug, Serialize)]
pub struct Grounding {
    pub count: usize,
    /// Mean share of a reason's attention inside its mask.
    pub mass: f64,
    /// Share of reasons whose attention peak lies on their mask.
    pub pointing: f64,
    pub per_reason: Vec<ReasonGrounding>,
}

#[derive(Clone, Debug, Serialize)]
pub struct EvalReport {
    pub images: usize,
    /// 1: greedy decoding; k > 1: beam search of width k.
    pub beam: usize,
    /// Mean sentence-level BLEU-4 (Chen & Cherry smoothing 1), special tokens stripped, `<;>` kept.
    pub bleu4: f64,
    pub corpus_bleu4: f64,
    pub reason_names: Vec<String>,
    pub reasons: F1Scores,
    pub action_names: Vec<String>,
    pub actions: F1Scores,
    /// Generated pieces that were no reason's phrase.
    pub malformed: usize,
    pub grounding: Option<Grounding>,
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

/// The (start, end) token positions of each reason phrase in a generated sentence.
fn phrase_spans(tokens: &[usize], vocab: &Vocabulary) -> Vec<(usize, usize)> {
    let mut spans = Vec::new();
    let mut start = 0;
    for (i, &t) in tokens.iter().enumerate() {
        if t == vocab.delimiter() || t == vocab.eos() {
            if i > start {
                spans.push((start, i));
            }
            start = i + 1;
        }
        if t == vocab.eos() {
            break;
        }
    }
    spans
}

pub fn evaluate(
    model: &RiaModel,
    store: &mut ParamStore<f32>,
    samples: &[Sample],
    vocab: &Vocabulary,
    batch: usize,
    beam: usize,
) -> Result<EvalReport> {
    let cfg = &model.cfg;
    let decode = DecodeConfig { sos: vocab.sos(), eos: vocab.eos(), max_len: vocab.sentence_len() + 4 };
    let (grid_h, grid_w) = cfg.feature_size();
    let mut predictions = Vec::with_capacity(samples.len());
    for chunk in samples.chunks(batch.max(1)) {
        let refs: Vec<&Sample> = chunk.iter().collect();
        let images = load_images(&refs, cfg.image_h, cfg.image_w)?;
        let mut tape = Tape::inference(store);
        let x = tape.input(images);
        let regions = model.encoder.regions(&mut tape, x, false);
        let sentences = decode_batch(&model.decoder, &mut tape, regions, &decode, beam);
        for (s, decoded) in chunk.iter().zip(sentences) {
            let parsed = vocab.decode(&decoded.tokens);
            predictions.push(Prediction {
                file_name: s.file_name.clone(),
                sentence: vocab.sentence(&decoded.tokens),
                actions: vocab.set.actions(&parsed.reasons),
                true_actions: vocab.set.actions(&s.reasons),
                reasons: parsed.reasons,
                truth: s.reasons.clone(),
                malformed: parsed.malformed,
                decoded,
            });
        }
    }

    let pairs: Vec<(Vec<usize>, Vec<usize>)> = predictions
        .iter()
        .zip(samples)
        .map(|(p, s)| (bleu_tokens(&p.decoded.tokens, vocab), bleu_tokens(&vocab.encode(&s.reasons), vocab)))
        .collect();
    let bleu4 = pairs.iter().map(|(c, r)| sentence_bleu(c, r)).sum::<f64>() / pairs.len().max(1) as f64;

    // Grounding: every correctly generated reason of an image that has masks.
    let reason_names: Vec<String> = vocab.set.phrases().iter().map(|s| s.to_string()).collect();
    let mut per_reason: Vec<(usize, f64, usize)> = vec![(0, 0.0, 0); reason_names.len()];
    let mut any_mask = false;
    for (p, s) in predictions.iter().zip(samples) {
        let Some(mask_path) = &s.mask else { continue };
        any_mask = true;
        let (bits, mw, mh) = load_mask(mask_path)?;
        for (start, end) in phrase_spans(&p.decoded.tokens, vocab) {
            let Some(r) = vocab.decode(&p.decoded.tokens[start..end]).reasons.iter().position(|&b| b) else { continue };
            let mask = Mask { bits: &bits, width: mw, height: mh, bit: r };
            if !s.reasons[r] || mask.is_empty() {
                continue;
            }
            let maps: Vec<&[f32]> = p.decoded.attention[start..end].iter().map(Vec::as_slice).collect();
            let (mass, hit) = ground(&mean_map(&maps), grid_h, grid_w, &mask);
            let e = &mut per_reason[r];
            e.0 += 1;
            e.1 += mass;
            e.2 += hit as usize;
        }
    }
    let grounding = any_mask.then(|| {
        let count: usize = per_reason.iter().map(|e| e.0).sum();
        Grounding {
            count,
            mass: per_reason.iter().map(|e| e.1).sum::<f64>() / count.max(1) as f64,
            pointing: per_reason.iter().map(|e| e.2).sum::<usize>() as f64 / count.max(1) as f64,
            per_reason: reason_names
                .iter()
                .zip(&per_reason)
                .map(|(n, e)| ReasonGrounding {
                    reason: n.clone(),
                    count: e.0,
                    mass: e.1 / e.0.max(1) as f64,
                    pointing: e.2 as f64 / e.0.max(1) as f64,
                })
                .collect(),
        }
    });

    let pred_reasons: Vec<Vec<bool>> = predictions.iter().map(|p| p.reasons.clone()).collect();
    let true_reasons: Vec<Vec<bool>> = predictions.iter().map(|p| p.truth.clone()).collect();
    let pred_actions: Vec<Vec<bool>> = predictions.iter().map(|p| p.actions.clone()).collect();
    let true_actions: Vec<Vec<bool>> = predictions.iter().map(|p| p.true_actions.clone()).collect();
    Ok(EvalReport {
        images: predictions.len(),
        beam,
        bleu4,
        corpus_bleu4: corpus_bleu(&pairs),
        reason_names,
        reasons: f1_scores(&pred_reasons, &true_reasons),
        action_names: vocab.set.action_names().iter().map(|s| s.to_string()).collect(),
        actions: f1_scores(&pred_actions, &true_actions),
        malformed: predictions.iter().map(|p| p.malformed.len()).sum(),
        grounding,
        predictions,
    })
}

impl EvalReport {
    /// The paper's Table 2 layout, then the per-class table and grounding.
    pub fn table(&self) -> String {
        let mut s = String::new();
        s += &format!("{} images\n\n", self.images);
        s += &format!(
            "{:<10} {:>8} {:>8} {:>8} {:>8} {:>8} {:>8} {:>8}\n",
            "", "BLEU-4", "corpus", "F1", "mF1", "microF1", "act F1", "act mF1"
        );
        s += &format!(
            "{:<10} {:>8.3} {:>8.3} {:>8.3} {:>8.3} {:>8.3} {:>8.3} {:>8.3}\n\n",
            "ria",
            self.bleu4,
            self.corpus_bleu4,
            self.reasons.f1,
            self.reasons.mf1,
            self.reasons.micro_f1,
            self.actions.f1,
            self.actions.mf1
        );
        s += &format!("{:<30} {:>7} {:>6} {:>6} {:>6} {:>7}\n", "class", "support", "tp", "fp", "fn", "F1");
        for (names, scores) in [(&self.reason_names, &self.reasons), (&self.action_names, &self.actions)] {
            for (n, k) in names.iter().zip(&scores.per_class) {
                s += &format!(
                    "{:<30} {:>7} {:>6} {:>6} {:>6} {:>7.3}\n",
                    n,
                    k.support,
                    k.tp,
                    k.fp,
                    k.fn_,
                    super::metrics::f1(k.tp, k.fp, k.fn_)
                );
            }
        }
        if self.malformed > 0 {
            s += &format!("\n{} generated pieces were no reason's phrase (counted as no reason)\n", self.malformed);
        }
        if let Some(g) = &self.grounding {
            s += &format!("\nattention grounding over {} correctly generated reasons: mass in mask {:.3}, pointing accuracy {:.3}\n", g.count, g.mass, g.pointing);
            for r in &g.per_reason {
                s += &format!("  {:<28} {:>5} mass {:.3} pointing {:.3}\n", r.reason, r.count, r.mass, r.pointing);
            }
        }
        s
    }
}
