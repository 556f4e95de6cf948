//! The audit's figures: tallies collected batch by batch, then one report with stable
//! JSON keys (docs/explain.md lists them), a text table and a verdict in plain words.

use super::counterfactual::figures::CounterfactualFigures;
use super::counterfactual::ShownCounterfactual;
use super::estimate::interval;
use super::methods::MethodFigures;
use super::pixels::{DeletionFigures, PixelFigures, PixelOutcome, PixelTally};
use super::road::RoadFigures;
use super::robustness::RobustnessFigures;
use super::sanity::SanityFigures;
use super::verdict::{self, Decider};
use super::{GeneratedReason, DECODING};
use crate::data::bddoia::Sample;
use crate::data::masks::{mask_bit, ReasonMasks};
use crate::data::reasons::Vocabulary;
use crate::describe::Explanation;
use crate::eval::evidence::{shortfall, MIN_ITEMS};
use crate::eval::grounding::{ground, ordered_map, Grounding};
use crate::eval::metrics::{f1_scores, f1_scores_weighted};
use crate::eval::stats::Bootstrap;
use crate::models::decode::Sentence;
use serde::Serialize;

/// Reasons F1 of decoded sentences, and how far each generated reason's log-probability
/// fell when its sentence was scored again under an intervention.
#[derive(Clone, Debug)]
pub(crate) struct DecodingTally {
    predicted: Vec<Vec<bool>>,
    truth: Vec<Vec<bool>>,
    /// Per reason class: (reasons scored, Σ drop of log p).
    drops: Vec<(usize, f64)>,
}

impl DecodingTally {
    pub fn new(reasons: usize) -> Self {
        DecodingTally { predicted: Vec::new(), truth: Vec::new(), drops: vec![(0, 0.0); reasons] }
    }

    /// A frame decoded (under the intervention, or not), and with `rescored` the original
    /// sentence and its scores under the intervention.
    pub fn add(
        &mut self,
        decoded: &Explanation,
        truth: &[bool],
        rescored: Option<(&Sentence, &Sentence)>,
        vocab: &Vocabulary,
    ) {
        self.predicted.push(decoded.reasons.clone());
        self.truth.push(truth.to_vec());
        if let Some((original, again)) = rescored {
            for (r, span) in vocab.reason_spans(&original.tokens) {
                let before: f64 = original.log_probs[span.clone()].iter().sum();
                let after: f64 = again.log_probs[span].iter().sum();
                self.drops[r].0 += 1;
                self.drops[r].1 += before - after;
            }
        }
    }

    pub fn f1(&self) -> f64 {
        f1_scores(&self.predicted, &self.truth).f1
    }

    /// The interval of `base`'s F1 minus this one's, the frames resampled together.
    pub fn f1_drop_ci95(&self, base: &DecodingTally, b: &Bootstrap) -> Option<[f64; 2]> {
        b.ci95(self.predicted.len(), |w| {
            f1_scores_weighted(&base.predicted, &base.truth, w).f1
                - f1_scores_weighted(&self.predicted, &self.truth, w).f1
        })
    }
}

#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize)]
pub struct LogProbDrop {
    pub count: usize,
    pub log_prob_drop: f64,
}

/// A decoding intervention: reasons F1 when decoding under it, its drop from the model's
/// own, and the mean drop of a generated reason's log-probability (its words' Σ log p).
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct DecodingFigures {
    pub reasons_f1: f64,
    pub f1_drop: f64,
    /// Frames resampled together for the model's own decoding and this one.
    pub f1_drop_ci95: Option<[f64; 2]>,
    pub count: usize,
    pub log_prob_drop: f64,
    #[serde(serialize_with = "ordered_map")]
    pub per_reason: Vec<(String, LogProbDrop)>,
}

#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Interventions {
    pub uniform: DecodingFigures,
    pub permuted: DecodingFigures,
    pub zero_context: DecodingFigures,
    pub masked_pixels: PixelFigures,
    pub random_pixels: PixelFigures,
    /// The same cells blurred instead of greyed (the blurring test).
    pub blurred_pixels: PixelFigures,
    pub random_blurred_pixels: PixelFigures,
}

impl Interventions {
    /// The decoding interventions' table: reasons F1, its drop and interval, Δ log p.
    pub fn decoding_table(&self) -> String {
        let mut s = format!(
            "{:<14} {:>10} {:>8} {:>18} {:>14}\n",
            "decoding with", "reasons F1", "drop", "drop 95 % interval", "log p drop"
        );
        for (name, f) in
            [("uniform", &self.uniform), ("permuted", &self.permuted), ("zero context", &self.zero_context)]
        {
            s += &format!(
                "{:<14} {:>10.3} {:>8.3} {:>18} {:>14.3}\n",
                name,
                f.reasons_f1,
                f.f1_drop,
                interval(f.f1_drop_ci95),
                f.log_prob_drop
            );
        }
        s
    }
}

/// Grounding over the correctly generated reasons (its figures at the top level) and
/// with the ground-truth sentences teacher-forced.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct AuditGrounding {
    #[serde(flatten)]
    pub generated: Grounding,
    pub teacher_forced: Grounding,
}

/// One generated reason of one frame.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct ReasonAudit {
    pub reason: String,
    #[serde(skip)]
    pub index: usize,
    /// The frame's label has this reason.
    pub correct: bool,
    /// The pooled attention map: [S].
    #[serde(skip)]
    pub pooled: Vec<f32>,
    /// The cells masked (most attended first).
    pub attended_cells: Vec<usize>,
    pub removed_by_masking: bool,
    pub removed_by_random_cells: bool,
    pub log_prob: f64,
    pub log_prob_masked: f64,
    /// With a mask: the pooled map's pointing and mass.
    pub pointing: Option<bool>,
    pub mass: Option<f64>,
}

#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct ImageAudit {
    pub file_name: String,
    pub sentence: String,
    pub reasons: Vec<ReasonAudit>,
    /// The frame's warning for being unlike the training frames, when checked.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub warning: Option<String>,
}

impl ImageAudit {
    pub(crate) fn new(
        sample: &Sample,
        vocab: &Vocabulary,
        sentence: &Sentence,
        reasons: &[GeneratedReason],
        outcomes: &[PixelOutcome],
        masks: Option<&ReasonMasks>,
        grid: (usize, usize),
    ) -> Self {
        let reasons = reasons
            .iter()
            .zip(outcomes)
            .map(|(g, o)| {
                let grounded = masks
                    .zip(mask_bit(vocab.set, g.reason))
                    .filter(|(m, bit)| sample.reasons[g.reason] && m.has(*bit))
                    .map(|(m, bit)| ground(&g.pooled, &m.cell_shares(bit, grid.0, grid.1)));
                ReasonAudit {
                    reason: vocab.set.phrases()[g.reason].to_string(),
                    index: g.reason,
                    correct: sample.reasons[g.reason],
                    pooled: g.pooled.clone(),
                    attended_cells: o.attended.clone(),
                    removed_by_masking: o.removed_masked,
                    removed_by_random_cells: o.removed_random,
                    log_prob: g.log_prob,
                    log_prob_masked: o.log_prob_masked,
                    pointing: grounded.map(|(_, hit)| hit),
                    mass: grounded.map(|(mass, _)| mass),
                }
            })
            .collect();
        ImageAudit {
            file_name: sample.file_name.clone(),
            sentence: vocab.sentence(&sentence.tokens),
            reasons,
            warning: None,
        }
    }
}

#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct AuditReport {
    pub images: usize,
    /// Reasons F1 (eq. 6) of the model's own greedy decoding.
    pub reasons_f1: f64,
    /// Reasons the model generated (the pixel interventions' population).
    pub generated_reasons: usize,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub grounding: Option<AuditGrounding>,
    /// With the scenes of a synthetic data set: what removing each cause did.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub counterfactual: Option<CounterfactualFigures>,
    /// Without scenes, why the counterfactual section is missing: in JSON
    /// `"counterfactual": {"not_available": "…"}`.
    #[serde(rename = "counterfactual", skip_serializing_if = "Option::is_none", serialize_with = "not_available")]
    pub counterfactual_not_available: Option<String>,
    pub interventions: Interventions,
    pub deletion: DeletionFigures,
    /// The attention against post-hoc explanations, on the same figures.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub methods: Option<MethodFigures>,
    /// Whether the attention maps survive randomizing the model (Adebayo et al.).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub sanity: Option<SanityFigures>,
    /// ROAD on the attention (road.rs): removal by noisy linear imputation, most and
    /// least attended cells first.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub road: Option<RoadFigures>,
    /// With `--shifts`: the counterfactual audit and the explanation's stability with the
    /// scenes filmed under each shift.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub robustness: Option<RobustnessFigures>,
    /// With the model's training-frame statistics: how many frames were warned as
    /// unlike them (each frame's warning is in `per_image`).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub warned_frames: Option<usize>,
    /// The verdict in one word: "faithful", "partly faithful", "not faithful" or
    /// "cannot judge".
    pub faithfulness: String,
    /// What the figures say, in plain words, and the tests the word comes from.
    pub verdict: Verdict,
    pub per_image: Vec<ImageAudit>,
    /// The first frames' counterfactuals, for the report.
    #[serde(skip)]
    pub shown_counterfactuals: Vec<ShownCounterfactual>,
}

/// The verdict: its lines, and the tests that decided its word (verdict.rs). In JSON
/// `verdict.lines` and `verdict.decided_by`.
#[derive(Clone, Debug, Default, PartialEq, Serialize)]
pub struct Verdict {
    pub lines: Vec<String>,
    pub decided_by: Vec<Decider>,
}

/// The audit's sections besides the model's own decoding, as `assemble` takes them.
pub(crate) struct Parts<'a> {
    pub grounding: Option<(Grounding, Grounding)>,
    pub decoding: &'a [DecodingTally],
    pub pixel: &'a PixelTally,
    pub bootstrap: &'a Bootstrap,
    pub counterfactual: Option<(CounterfactualFigures, Vec<ShownCounterfactual>)>,
    pub counterfactual_not_available: Option<String>,
    pub methods: Option<MethodFigures>,
    pub sanity: Option<SanityFigures>,
    pub robustness: Option<RobustnessFigures>,
    pub road: Option<RoadFigures>,
}

impl AuditReport {
    pub(crate) fn assemble(
        names: &[String],
        images: usize,
        base: &DecodingTally,
        parts: Parts<'_>,
        per_image: Vec<ImageAudit>,
    ) -> AuditReport {
        let base_f1 = base.f1();
        let decoding_figures = |t: &DecodingTally| {
            let (count, sum) = t.drops.iter().fold((0, 0.0), |(c, s), &(n, d)| (c + n, s + d));
            DecodingFigures {
                reasons_f1: t.f1(),
                f1_drop: base_f1 - t.f1(),
                f1_drop_ci95: t.f1_drop_ci95(base, parts.bootstrap),
                count,
                log_prob_drop: sum / count.max(1) as f64,
                per_reason: names
                    .iter()
                    .zip(&t.drops)
                    .map(|(n, &(c, d))| (n.clone(), LogProbDrop { count: c, log_prob_drop: d / c.max(1) as f64 }))
                    .collect(),
            }
        };
        let (masked, random) = parts.pixel.figures(names, parts.bootstrap, false);
        let (blurred, random_blurred) = parts.pixel.figures(names, parts.bootstrap, true);
        let interventions = Interventions {
            uniform: decoding_figures(&parts.decoding[0]),
            permuted: decoding_figures(&parts.decoding[1]),
            zero_context: decoding_figures(&parts.decoding[2]),
            masked_pixels: masked,
            random_pixels: random,
            blurred_pixels: blurred,
            random_blurred_pixels: random_blurred,
        };
        debug_assert_eq!(DECODING.len(), 3);
        let (counterfactual, shown) = parts.counterfactual.unzip();
        let mut report = AuditReport {
            images,
            reasons_f1: base_f1,
            generated_reasons: per_image.iter().map(|i| i.reasons.len()).sum(),
            grounding: parts.grounding.map(|(generated, teacher_forced)| AuditGrounding { generated, teacher_forced }),
            counterfactual,
            counterfactual_not_available: parts.counterfactual_not_available,
            interventions,
            deletion: parts.pixel.deletion(names, parts.bootstrap),
            methods: parts.methods,
            sanity: parts.sanity,
            robustness: parts.robustness,
            road: parts.road,
            warned_frames: None,
            faithfulness: String::new(),
            verdict: Verdict::default(),
            per_image,
            shown_counterfactuals: shown.unwrap_or_default(),
        };
        let (word, lines, decided_by) = report.verdict_lines();
        (report.faithfulness, report.verdict) = (word, Verdict { lines, decided_by });
        report
    }

    /// The verdict: what each family of figures says about faithfulness, the word it
    /// comes to and the tests that decide it. With counterfactuals, they decide it
    /// (counterfactual.rs) and the tests without scenes are secondary; without, the
    /// tests shown valid decide (verdict.rs).
    fn verdict_lines(&self) -> (String, Vec<String>, Vec<Decider>) {
        let (m, r) = (&self.interventions.masked_pixels, &self.interventions.random_pixels);
        let mut lines = Vec::new();
        if let Some(why) = &self.counterfactual_not_available {
            lines.push(format!("Counterfactual scenes: not available: {why}."));
        }
        let primary = self.counterfactual.as_ref().map(|c| c.verdict());
        if let Some((_, cf_lines)) = &primary {
            lines.extend(cf_lines.iter().cloned());
        }
        lines.extend(self.pixel_lines(primary.is_some()));
        if let Some(r) = &self.road {
            lines.push(r.verdict().1);
        }
        lines.extend(self.attention_lines());
        if let Some(m) = &self.methods {
            lines.push(m.verdict());
        }
        if let Some(s) = &self.sanity {
            lines.push(s.verdict());
        }
        if let Some(r) = &self.robustness {
            lines.push(r.verdict());
        }
        let (word, decided_by) = match primary {
            Some((w, _)) => (w, vec![Decider { test: "counterfactual", word: w, validity: None }]),
            None => {
                let words = verdict::words(
                    self.road.as_ref(),
                    (&self.interventions.blurred_pixels, &self.interventions.random_blurred_pixels),
                    (m, r),
                    &self.deletion,
                );
                let warned = self.per_image.iter().filter(|i| i.warning.is_some()).count();
                let share = warned as f64 / self.images.max(1) as f64;
                let (w, deciders, line) = verdict::without_scenes(&words, share);
                lines.push(line);
                (w, deciders)
            }
        };
        (word.to_string(), lines, decided_by)
    }

    /// The cell tests' lines: masking (secondary where counterfactuals decide), blurring
    /// and deletion.
    fn pixel_lines(&self, counterfactuals: bool) -> Vec<String> {
        let pct = |v: f64| format!("{:.0} %", 100.0 * v);
        let (m, r) = (&self.interventions.masked_pixels, &self.interventions.random_pixels);
        let held = if m.attention_share == 0.5 { "half of it".to_string() } else { pct(m.attention_share) + " of it" };
        let mut lines = Vec::new();
        let secondary = if counterfactuals {
            "Secondary test (confounded: a masked half of a car still shows a car, and a blanked verge is no lane): m"
        } else {
            "M"
        };
        if m.count > 0 {
            lines.push(format!(
                "{secondary}asking the cells each reason's attention points at (the fewest holding {held}) made {} of the {} generated reasons disappear; as many random cells made {} disappear.",
                pct(m.removed), m.count, pct(r.removed)
            ));
        }
        let too_few = shortfall(m.count, MIN_ITEMS, "generated reasons");
        let masking_word = verdict::removal_word(m, r);
        let masking_line = if let Some(short) = &too_few {
            format!("Masking the attended cells: too little evidence for a verdict ({short}). Cannot judge.")
        } else {
            format!("By this test alone, {masking_word}; it does not decide the verdict: it cannot tell a model that ignores the attended cells from a test that leaves the cause in the frame.")
        };
        lines.push(masking_line);
        let (b, br) = (&self.interventions.blurred_pixels, &self.interventions.random_blurred_pixels);
        if b.count > 0 {
            lines.push(format!(
                "Blurring the same cells instead made {} of the {} generated reasons disappear, as many random cells {} (by this test, {}).",
                pct(b.removed),
                b.count,
                pct(br.removed),
                verdict::removal_word(b, br)
            ));
        }
        let d = &self.deletion;
        if d.count > 0 {
            lines.push(format!(
                "Deleting cells most attended first, a reason's probability falls {} than in random order (area under the curve {:.3} against {:.3} over {} reasons; lower falls sooner).",
                if d.attention_auc < d.random_auc { "sooner" } else { "no sooner" },
                d.attention_auc,
                d.random_auc,
                d.count
            ));
        }
        lines
    }

    /// The lines on where the attention looks: decoding with it moved, and the masks.
    fn attention_lines(&self) -> Vec<String> {
        let pct = |v: f64| format!("{:.0} %", 100.0 * v);
        let mut lines = Vec::new();
        let i = &self.interventions;
        lines.extend((self.generated_reasons > 0).then(|| format!(
            "Decoding again with the attention moved to other regions lowers reasons F1 by {:.3}, with uniform attention by {:.3}, with no context at all by {:.3} (from {:.3}). A decoder that did not use where it looks would lose nothing when its attention is moved.",
            i.permuted.f1_drop, i.uniform.f1_drop, i.zero_context.f1_drop, self.reasons_f1
        )));
        if let Some(g) = self.grounding.as_ref().filter(|g| g.generated.overall.count > 0) {
            lines.push(format!(
                "On the reason masks, the attention's peak lies on the reason's region for {} of the {} correctly generated reasons, and {} of their attention falls inside it ({} and {} with the true sentences teacher-forced).",
                pct(g.generated.overall.pointing),
                g.generated.overall.count,
                pct(g.generated.overall.mass),
                pct(g.teacher_forced.overall.pointing),
                pct(g.teacher_forced.overall.mass)
            ));
        }
        lines
    }

    /// The figures as text: one section after another in the order the report reads
    /// (a list of sections, each a call or a line; splitting it would only scatter it).
    pub fn table(&self) -> String {
        let mut s = format!(
            "{} images, {} generated reasons, reasons F1 {:.3}\n\n",
            self.images, self.generated_reasons, self.reasons_f1
        );
        if let Some(g) = &self.grounding {
            s += &g.generated.table("grounding, correctly generated reasons");
            s += &g.teacher_forced.table("grounding, true sentences teacher-forced");
            s += "\n";
        } else {
            s += "grounding: not measured (the data set has no reason masks: a masks/ folder beside the images, as `ria generate` writes)\n\n";
        }
        if let Some(c) = &self.counterfactual {
            s += &c.table();
            s += "\n";
        }
        if let Some(why) = &self.counterfactual_not_available {
            s += &format!("counterfactuals: not available: {why}\n\n");
        }
        if let Some(m) = &self.methods {
            s += &m.table();
            s += "\n";
        }
        if let Some(m) = &self.sanity {
            s += &m.table();
            s += "\n";
        }
        if let Some(r) = &self.robustness {
            s += &r.table();
            s += "\n";
        }
        let i = &self.interventions;
        s += &i.decoding_table();
        s += &i.masked_pixels.table(&i.random_pixels);
        if let Some(r) = &self.road {
            s += "\n";
            s += &r.table();
        }
        s += "\n";
        s += &self.deletion.table();
        s += "\n";
        for line in &self.verdict.lines {
            s += line;
            s += "\n";
        }
        s
    }
}

/// A missing section as JSON: `{"not_available": why}`.
fn not_available<S: serde::Serializer>(why: &Option<String>, s: S) -> std::result::Result<S::Ok, S::Error> {
    use serde::ser::SerializeMap;
    let mut map = s.serialize_map(Some(1))?;
    map.serialize_entry("not_available", why)?;
    map.end()
}

#[cfg(test)]
mod tests;
