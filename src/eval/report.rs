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
    /// Reasons the sentence writes again after their first time (counted once).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub repeated: Vec<String>,
    /// The sentence's BLEU-4 against the label's, and its share of corpus BLEU.
    pub bleu4: f64,
    pub bleu_counts: BleuCounts,
    /// The frame's warning: unlike the model's training frames (`crate::familiarity`), or
    /// an explanation small perturbations change (`crate::stability`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub warning: Option<String>,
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
    /// Reasons written again in the same sentence.
    pub repeated: usize,
    pub grounding: Option<Grounding>,
    /// What predictors that never look at the images score on these frames' labels.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub baselines: Option<Baselines>,
    /// How many frames were warned (each prediction holds its warning): unlike the
    /// training frames, or with an unstable explanation (crate::stability).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub warned_frames: Option<usize>,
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
    evaluate_with_progress(model, store, samples, vocab, batch, beam, dist, None)
}

/// `evaluate_on`, telling `progress` of each batch decoded (on this process).
#[allow(clippy::too_many_arguments)]
pub fn evaluate_with_progress(
    model: &RiaModel,
    store: &mut ParamStore<f32>,
    samples: &[Sample],
    vocab: &Vocabulary,
    batch: usize,
    beam: usize,
    dist: &dyn Collective,
    progress: Option<&dyn crate::progress::Progress>,
) -> Result<EvalReport> {
    let cfg = &model.cfg;
    let opts = DescribeOptions { beam, ..DescribeOptions::default() };
    let chunks: Vec<&[Sample]> = samples.chunks(batch.max(1)).collect();
    let mut pool = BufferPool::for_inference();
    let mut done = 0;
    let pieces = gather(dist, chunks.len(), |k| {
        let refs: Vec<&Sample> = chunks[k].iter().collect();
        let images = load_images(&refs, cfg.image_h, cfg.image_w)?;
        let mut tape = Tape::inference(store);
        tape.set_pool(pool.hand_over());
        let x = tape.input(images);
        let sentences = sentences(model.describe(&mut tape, x, vocab, &opts));
        pool = tape.into_pool();
        done += chunks[k].len();
        if let Some(p) = progress {
            p.advance("frames", done, samples.len());
        }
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
            repeated: e.repeated,
            bleu4: f64::NAN,
            bleu_counts: BleuCounts::default(),
            warning: None,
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
        repeated: predictions.iter().map(|p| p.repeated.len()).sum(),
        grounding,
        baselines: None,
        warned_frames: None,
        predictions,
    })
}

impl EvalReport {
    /// Each frame's warning (the frames `samples`, the report's, in order), `batch` frames
    /// at a time: unlike the training frames `familiarity` describes, or an explanation
    /// that small perturbations change (crate::stability).
    pub fn attach_warnings(
        &mut self,
        model: &RiaModel,
        store: &mut ParamStore<f32>,
        vocab: &Vocabulary,
        samples: &[Sample],
        familiarity: Option<&crate::familiarity::Familiarity>,
        batch: usize,
    ) -> Result<()> {
        let (h, w) = (model.cfg.image_h, model.cfg.image_w);
        let mut warnings = Vec::with_capacity(samples.len());
        for (chunk, predicted) in samples.chunks(batch.max(1)).zip(self.predictions.chunks(batch.max(1))) {
            let refs: Vec<&Sample> = chunk.iter().collect();
            let own: Vec<Explanation> = predicted.iter().map(|p| Explanation::new(vocab, p.decoded.clone())).collect();
            let seeds: Vec<u64> = chunk.iter().map(|s| crate::stability::seed_of(&s.image)).collect();
            let frames = load_images(&refs, h, w)?;
            warnings.extend(crate::stability::warnings(model, store, vocab, familiarity, &frames, &own, &seeds));
        }
        for (p, w) in self.predictions.iter_mut().zip(warnings) {
            p.warning = w;
        }
        self.warned_frames = Some(self.predictions.iter().filter(|p| p.warning.is_some()).count());
        Ok(())
    }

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
        if let Some(n) = self.warned_frames.filter(|&n| n > 0) {
            s += &format!(
                "warning: {n} of the {} frames are unlike the frames the model was trained on or have unstable explanations (each prediction in the JSON holds its warning): their explanations say little\n\n",
                self.images
            );
        }
        if let Some(short) = crate::eval::evidence::shortfall(self.images, crate::eval::evidence::MIN_FRAMES, "frames")
        {
            s += &format!(
                "Too few frames to tell figures apart: {short}; the intervals below are too wide to tell one model from another or from a baseline.\n\n"
            );
        }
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
        if self.repeated > 0 {
            let (n, was) = if self.repeated == 1 { ("1 reason", "was") } else { ("", "were") };
            let n = if n.is_empty() { format!("{} reasons", self.repeated) } else { n.to_string() };
            s += &format!("{n} {was} written again in the same sentence (each counted once)\n");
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

#[cfg(test)]
pub(crate) mod tests {
    use super::*;
    use crate::data::reasons::ReasonSet;

    /// Three frames worked by hand: one sentence right, one with a reason too many, one
    /// malformed ("solid lane"); the vocabulary and the report.
    pub(crate) fn three_frames() -> (Vocabulary, EvalReport) {
        let v = Vocabulary::new(ReasonSet::Six);
        let id = |w: &str| v.tokens.iter().position(|t| t == w).unwrap();
        let set = |bits: &[usize]| (0..6).map(|k| bits.contains(&k)).collect::<Vec<bool>>();
        let sample = |i: usize, truth: &[usize]| Sample {
            file_name: format!("f{i}.jpg"),
            image: format!("f{i}.jpg").into(),
            reasons: set(truth),
            dataset_actions: vec![false; 4],
            mask: None,
        };
        let samples = [sample(0, &[0, 5]), sample(1, &[1]), sample(2, &[3])];
        // What a decoder writes: the label without <SOS>, up to <EOS>.
        let written = |tokens: Vec<usize>| Sentence { log_probs: vec![0.0; tokens.len()], attention: vec![], tokens };
        let spoken = |bits: &[usize]| written(v.encode(&set(bits))[1..].to_vec());
        let sentences = vec![spoken(&[0, 5]), spoken(&[1, 4]), written(vec![id("solid"), id("lane"), v.eos()])];
        let refs: Vec<&Sample> = samples.iter().collect();
        let predictions = predict(&refs, &v, explanations(&v, sentences));
        let r = report(predictions, &samples, &v, (2, 4), 1).unwrap();
        (v, r)
    }

    /// A reason written twice counts once (F1 as if written once) and is counted in
    /// `repeated`, per frame and in the report, and said under the table.
    #[test]
    fn a_repeated_reason_counts_once_and_is_said() {
        let v = Vocabulary::new(ReasonSet::Six);
        let set = |bits: &[usize]| (0..6).map(|k| bits.contains(&k)).collect::<Vec<bool>>();
        let samples = [Sample {
            file_name: "f.jpg".into(),
            image: "f.jpg".into(),
            reasons: set(&[2]),
            dataset_actions: vec![false; 4],
            mask: None,
        }];
        let once = v.encode(&set(&[2]));
        let body: Vec<usize> = once[1..].iter().copied().take_while(|&t| t != v.eos()).collect();
        let mut tokens = body.clone();
        tokens.push(v.delimiter());
        tokens.extend(&body);
        tokens.push(v.eos());
        let sentence = Sentence { log_probs: vec![0.0; tokens.len()], attention: vec![], tokens };
        let refs: Vec<&Sample> = samples.iter().collect();
        let r = report(predict(&refs, &v, explanations(&v, vec![sentence])), &samples, &v, (2, 4), 1).unwrap();
        assert_eq!(r.repeated, 1);
        assert_eq!(r.predictions[0].repeated, vec!["solid line on the left".to_string()]);
        assert_eq!(r.reasons.f1, 1.0, "counted once: the frame's one reason, right");
        assert!(
            r.table().contains("1 reason was written again in the same sentence (each counted once)"),
            "{}",
            r.table()
        );
        let json = serde_json::to_value(&r).unwrap();
        assert_eq!(json["repeated"], 1);
        assert_eq!(json["predictions"][0]["repeated"][0], "solid line on the left");
    }

    #[test]
    fn the_report_of_three_frames_is_the_figures_worked_by_hand() {
        let (v, r) = three_frames();
        let id = |w: &str| v.tokens.iter().position(|t| t == w).unwrap();
        assert_eq!(r.predictions[2].decoded.tokens, vec![id("solid"), id("lane"), v.eos()]);
        assert_eq!((r.images, r.malformed, r.beam), (3, 1, 1));
        assert_eq!(r.predictions[1].sentence, "no lane on the left ; no lane on the right");
        assert_eq!(r.predictions[2].malformed, vec!["solid lane".to_string()]);
        // Reasons per frame: 1, 2·1/(2 + 1) = 2/3, 0 → 5/9. Actions (left: any of 0–2,
        // right: any of 3–5): [T T]/[T T], [T T]/[T F], [F F]/[F T]: 1, 2/3, 0 → 5/9.
        assert!((r.reasons.f1 - 5.0 / 9.0).abs() < 1e-12);
        assert!((r.actions.f1 - 5.0 / 9.0).abs() < 1e-12);
        assert_eq!(r.predictions[1].actions, vec![true, true]);
        assert_eq!(r.predictions[2].true_actions, vec![false, true]);
        // Classes with support: 0, 1, 5 found (F1 1) and 3 missed (0); 4 was claimed once
        // without support, 2 never: mF1 over four classes, 3/4.
        assert_eq!((r.reasons.mf1, r.reasons.mf1_classes), (0.75, 4));
        assert_eq!(r.reason_names[2], "solid line on the left");
        assert_eq!(r.action_names, vec!["cannot turn left", "cannot turn right"]);

        // BLEU-4, `<;>` kept as a token. Frame 0: identical, 1. Frame 1, 11 tokens against
        // the 5 of "no lane on the left": clipped matches 5/11, 4/10, 3/9, 2/8, no
        // brevity penalty. Frame 2, "solid lane" against "solid line on the right": 1/2,
        // 0 of 1 (smoothed to 0.1/1), no 3- or 4-gram (0.1), penalty e^(1 − 5/2).
        let b1 = (5.0f64 / 11.0 * 4.0 / 10.0 * 3.0 / 9.0 * 2.0 / 8.0).powf(0.25);
        let b2 = (1.0f64 - 5.0 / 2.0).exp() * (0.5f64 * 0.1 * 0.1 * 0.1).powf(0.25);
        for (p, want) in r.predictions.iter().zip([1.0, b1, b2]) {
            assert!((p.bleu4 - want).abs() < 1e-12, "{}: {} ≠ {want}", p.file_name, p.bleu4);
        }
        assert!((r.bleu4 - (1.0 + b1 + b2) / 3.0).abs() < 1e-12);
        // Corpus: matches 11 + 5 + 1 of 24, 10 + 4 of 21, 9 + 3 of 18, 8 + 2 of 16; the
        // candidates' 24 tokens against the references' 21: no penalty.
        let corpus = (17.0f64 / 24.0 * 14.0 / 21.0 * 12.0 / 18.0 * 10.0 / 16.0).powf(0.25);
        assert!((r.corpus_bleu4 - corpus).abs() < 1e-12, "{} ≠ {corpus}", r.corpus_bleu4);
        assert_eq!(r.predictions[2].bleu_counts.totals, [2, 1, 0, 0]);
        assert!(r.grounding.is_none(), "no masks: no grounding");
        assert_eq!(r.five(), [r.bleu4, r.reasons.f1, r.reasons.mf1, r.actions.f1, r.actions.mf1]);
    }

    #[test]
    fn the_table_shows_the_three_frames_their_classes_baselines_and_margins() {
        let (v, r) = three_frames();
        let set = |bits: &[usize]| (0..6).map(|k| bits.contains(&k)).collect::<Vec<bool>>();
        let corpus = r.corpus_bleu4;
        let table = r.table();
        assert!(table.starts_with("3 images\n"), "{table}");
        let row = table.lines().find(|l| l.starts_with("ria ")).unwrap();
        let shown: Vec<&str> = row.split_whitespace().skip(1).collect();
        let three = |x: f64| format!("{x:.3}");
        assert_eq!(
            shown,
            [
                three(r.bleu4),
                three(corpus),
                three(5.0 / 9.0),
                three(0.75),
                three(r.reasons.micro_f1),
                three(5.0 / 9.0),
                three(r.actions.mf1)
            ]
        );
        let class = |name: &str| {
            table.lines().find(|l| l.starts_with(name)).unwrap().split_whitespace().rev().take(5).collect::<Vec<_>>()
        };
        // "no lane on the right": support 0, tp 0, fp 1, fn 0, no F1 to speak of.
        assert_eq!(class("no lane on the right"), ["support", "no", "0", "1", "0"]);
        assert_eq!(class("obstacles on the right lane"), ["0.000", "1", "0", "0", "1"]);
        assert!(table.contains("(mF1 is over the classes with support in these images"), "{table}");
        assert!(table.contains("\n1 generated pieces were no reason's phrase"), "{table}");
        assert!(!table.contains("95 % intervals") && !table.contains("blind baselines"), "none attached yet");
        assert!(
            table.contains("Too few frames to tell figures apart: 3 frames, and a verdict needs at least 19"),
            "{table}"
        );

        // With baselines (chosen on a training split of {1} twice and {3}): their rows, then
        // the model's margin over the best of each figure.
        let mut r = r;
        r.attach_baselines(&v, &[set(&[1]), set(&[1]), set(&[3])], 10, 1);
        let b = r.baselines.as_ref().unwrap();
        assert_eq!(b.train_mode.reasons.set, Some(vec!["no lane on the left".to_string()]));
        let best = b.best();
        r.bleu4_ci95 = Some([0.25, 0.75]);
        let table = r.table();
        let margin = table.lines().find(|l| l.starts_with("ria − best")).unwrap();
        let shown: Vec<String> = margin.split_whitespace().skip(3).map(String::from).collect();
        let want: Vec<String> = r.five().iter().zip(best).map(|(o, b)| format!("{:+.3}", o - b)).collect();
        assert_eq!(shown, want, "{table}");
        assert!(table.contains("  95 % intervals over frames: BLEU-4 0.250–0.750, corpus –,"), "{table}");
        for name in ["all true", "best constant", "train mode", "prior sampling"] {
            assert!(table.lines().any(|l| l.starts_with(name)), "{name}: {table}");
        }
    }

    #[test]
    fn a_table_where_every_class_has_support_and_nothing_is_malformed_adds_no_notes() {
        let v = Vocabulary::new(ReasonSet::Six);
        let set = |bits: &[usize]| (0..6).map(|k| bits.contains(&k)).collect::<Vec<bool>>();
        let truths = [[0, 3], [1, 4], [2, 5]];
        let samples: Vec<Sample> = truths
            .iter()
            .enumerate()
            .map(|(i, t)| Sample {
                file_name: format!("f{i}.jpg"),
                image: format!("f{i}.jpg").into(),
                reasons: set(t),
                dataset_actions: vec![false; 4],
                mask: None,
            })
            .collect();
        let sentences = truths
            .iter()
            .map(|t| {
                let tokens = v.encode(&set(t))[1..].to_vec();
                Sentence { log_probs: vec![0.0; tokens.len()], attention: vec![], tokens }
            })
            .collect();
        let refs: Vec<&Sample> = samples.iter().collect();
        let r = report(predict(&refs, &v, explanations(&v, sentences)), &samples, &v, (2, 4), 1).unwrap();
        // Every reason and both actions are true somewhere and found: six and two classes.
        assert_eq!((r.reasons.mf1_classes, r.actions.mf1_classes, r.malformed), (6, 2, 0));
        assert_eq!((r.reasons.mf1, r.actions.mf1), (1.0, 1.0));
        let table = r.table();
        assert!(!table.contains("support in these images"), "{table}");
        assert!(!table.contains("generated pieces"), "{table}");
    }

    #[test]
    fn grounding_judges_the_true_generated_reasons_that_have_a_mask_and_no_others() {
        // A 2 × 4 mask, one cell a pixel: reason 0's bit in cell 0, reason 1's in cell 5;
        // reason 3 has none.
        let mut bits = vec![0u8; 8];
        bits[0] = 1;
        bits[5] = 1 << 1;
        let mut png = Vec::new();
        image::GrayImage::from_raw(4, 2, bits)
            .unwrap()
            .write_to(&mut std::io::Cursor::new(&mut png), image::ImageFormat::Png)
            .unwrap();
        let masks = ReasonMasks::decode(&png, "mask").unwrap();
        let v = Vocabulary::new(ReasonSet::Six);
        // The sentence says reasons 0, 1 and 3, every word looking at cell 0; 0 and 3 are
        // true, 1 is not. Only reason 0 is judged: true, said and masked.
        let said: Vec<bool> = (0..6).map(|k| [0, 1, 3].contains(&k)).collect();
        let tokens = v.encode(&said)[1..].to_vec();
        let mut peak = vec![0.0f32; 8];
        peak[0] = 1.0;
        let sentence = Sentence { log_probs: vec![0.0; tokens.len()], attention: vec![peak; tokens.len()], tokens };
        let truth: Vec<bool> = (0..6).map(|k| [0, 3].contains(&k)).collect();
        let mut tally = GroundingTally::new(6);
        add_generated_grounding(&mut tally, 7, &masks, &v, &sentence, &truth, (2, 4));
        assert_eq!(tally.count(), 1);
        let names: Vec<String> = v.set.phrases().iter().map(|s| s.to_string()).collect();
        let g = tally.summary(&names);
        assert_eq!(g.instances.len(), 1);
        let i = g.instances[0];
        assert_eq!((i.frame, i.reason, i.hit, i.mass), (7, 0, true, 1.0));
    }
}
