//! The robustness section (`ria audit --shifts`): does an explanation survive the
//! conditions a camera brings? Each audited scene is filmed again under each shift
//! (data/synthetic/shift.rs: another size resized by the loader, brightness, contrast,
//! blur, JPEG quality, sensor noise, pitch) and the model asked again:
//! - its reasons F1 on the shifted frames;
//! - the counterfactual audit of the shifted frames (counterfactual.rs, every edit
//!   filmed under the same shift): flip, collateral and invariance rates, and the
//!   attention–Δ log p Spearman;
//! - the stability of the explanation itself, over the true reasons generated both on
//!   the frame and on its shifted frame: `map_stability`, Spearman's correlation of the
//!   reason's pooled attention map before and after; `max_sensitivity`, Quantus's
//!   MaxSensitivity (Yeh et al., *On the (in)fidelity and sensitivity of explanations*,
//!   NeurIPS 2019) with the shift as the perturbation: ‖α − α′‖₂ / ‖α‖₂, the largest over
//!   the reason's words (each word's map explains that word);
//! - whether the image checks warn where the explanation breaks (crate::stability): the
//!   share of shifted frames warned (`warning_rate`; by the familiarity check alone and
//!   by the stability check alone), beside the share whose reasons the shift changed
//!   (`unstable_rate`).
//!
//! Each figure is a mean over frames' items with its bootstrap 95 % interval over frames.

use super::counterfactual::figures::CounterfactualFigures;
use super::counterfactual::{scene_frames, CounterfactualTally};
use super::estimate::{put_estimate, Estimate};
use super::{generated_reasons, GeneratedReason};
use crate::data::bddoia::Sample;
use crate::data::reasons::Vocabulary;
use crate::data::synthetic::{Scene, Shift};
use crate::describe::{DescribeOptions, Explanation};
use crate::error::Result;
use crate::eval::metrics::f1_scores_weighted;
use crate::eval::stats::{spearman, Bootstrap};
use crate::familiarity::Familiarity;
use crate::models::RiaModel;
use crate::params::ParamStore;
use crate::tape::Tape;
use serde::ser::{Serialize, SerializeMap, Serializer};

/// One shift's tallies, frame by frame.
struct ShiftTally {
    shift: Shift,
    predicted: Vec<Vec<bool>>,
    truth: Vec<Vec<bool>>,
    counterfactual: CounterfactualTally,
    /// Per frame: (Σ over its stable reasons, how many).
    stability: Vec<(f64, f64)>,
    sensitivity: Vec<(f64, f64)>,
    /// Per frame: (warned on the shifted frame, 1), (reasons changed by the shift, 1).
    warned: Vec<(f64, f64)>,
    unstable: Vec<(f64, f64)>,
    /// Per frame: warned by each check alone (familiarity, stability).
    unfamiliar: Vec<(f64, f64)>,
    perturbed: Vec<(f64, f64)>,
}

/// Every shift's tallies.
pub(crate) struct RobustnessTally {
    shifts: Vec<ShiftTally>,
}

impl RobustnessTally {
    pub fn new(shifts: &[Shift]) -> Self {
        let tally = |&shift| ShiftTally {
            shift,
            predicted: Vec::new(),
            truth: Vec::new(),
            counterfactual: CounterfactualTally::new(0),
            stability: Vec::new(),
            sensitivity: Vec::new(),
            warned: Vec::new(),
            unstable: Vec::new(),
            unfamiliar: Vec::new(),
            perturbed: Vec::new(),
        };
        RobustnessTally { shifts: shifts.iter().map(tally).collect() }
    }

    /// One batch of frames (their checked scenes, and the generated reasons of the
    /// model's own explanations of them), filmed under every shift.
    #[allow(clippy::too_many_arguments)]
    pub fn run(
        &mut self,
        model: &RiaModel,
        store: &mut ParamStore<f32>,
        vocab: &Vocabulary,
        chunk: &[Sample],
        scenes: &[&Scene],
        before: &[Explanation],
        reasons: &[Vec<GeneratedReason>],
        familiarity: Option<&Familiarity>,
        batch: usize,
    ) -> Result<()> {
        let (h, w) = (model.cfg.image_h, model.cfg.image_w);
        let seeds: Vec<u64> = chunk.iter().map(|s| crate::stability::seed_of(&s.image)).collect();
        for t in &mut self.shifts {
            let shifted: Vec<Scene> = scenes.iter().map(|s| t.shift.apply(s)).collect();
            let frames = scene_frames(shifted.iter(), h, w)?;
            let own = {
                let mut tape = Tape::inference(store);
                let x = tape.input(frames.clone());
                let features = model.encoder.features(&mut tape, x, false);
                model.describe_features(&mut tape, features, vocab, &DescribeOptions::default())
            };
            // The two checks on the shifted frames, alone and together.
            let unlike = match familiarity {
                Some(f) => f.warnings(model, store, frames.clone()).iter().map(Option::is_some).collect(),
                None => vec![false; chunk.len()],
            };
            let stable = crate::stability::stability(model, store, vocab, &frames, &own, &seeds);
            for k in 0..chunk.len() {
                let one = |b: bool| (b as u8 as f64, 1.0);
                t.unfamiliar.push(one(unlike[k]));
                t.perturbed.push(one(stable[k].is_unstable()));
                t.warned.push(one(unlike[k] || stable[k].is_unstable()));
                t.unstable.push(one(own[k].reasons != before[k].reasons));
            }
            let after: Vec<Vec<GeneratedReason>> = own.iter().map(|e| generated_reasons(vocab, &e.sentence)).collect();
            for (k, sample) in chunk.iter().enumerate() {
                t.predicted.push(own[k].reasons.clone());
                t.truth.push(sample.reasons.clone());
                let maps = (&before[k].sentence.attention[..], &own[k].sentence.attention[..]);
                let (stability, sensitivity) = stability(&reasons[k], &after[k], maps, &sample.reasons);
                t.stability.push(stability);
                t.sensitivity.push(sensitivity);
            }
            let refs: Vec<&Scene> = shifted.iter().collect();
            t.counterfactual.run(model, store, vocab, chunk, &refs, &own, &after, batch)?;
        }
        Ok(())
    }

    /// Every shift's figures, in the order given.
    pub fn figures(&self, names: &[String], b: &Bootstrap) -> RobustnessFigures {
        RobustnessFigures(self.shifts.iter().map(|t| (t.shift.name(), t.figures(names, b))).collect())
    }
}

/// One frame's (Σ map stability, reasons) and (Σ max-sensitivity, reasons) over the true
/// reasons generated both before (`before`) and after the shift (`after`); `maps` are the
/// two sentences' word maps.
fn stability(
    before: &[GeneratedReason],
    after: &[GeneratedReason],
    (maps_before, maps_after): (&[Vec<f32>], &[Vec<f32>]),
    truth: &[bool],
) -> ((f64, f64), (f64, f64)) {
    let (mut stable, mut sensitive) = ((0.0, 0.0), (0.0, 0.0));
    for b in before.iter().filter(|g| truth[g.reason]) {
        let Some(a) = after.iter().find(|g| g.reason == b.reason) else { continue };
        let as_f64 = |m: &[f32]| m.iter().map(|&v| v as f64).collect::<Vec<f64>>();
        let rho = spearman(&as_f64(&b.pooled), &as_f64(&a.pooled));
        if rho.is_finite() {
            stable.0 += rho;
            stable.1 += 1.0;
        }
        sensitive.0 += max_sensitivity(&maps_before[b.span.clone()], &maps_after[a.span.clone()]);
        sensitive.1 += 1.0;
    }
    (stable, sensitive)
}

/// The largest ‖α − α′‖₂ / ‖α‖₂ over a reason's words: `before[i]` and `after[i]` are
/// word i's maps on the frame and on its shifted frame.
pub(crate) fn max_sensitivity(before: &[Vec<f32>], after: &[Vec<f32>]) -> f64 {
    debug_assert_eq!(before.len(), after.len(), "the same reason has the same words");
    let norm = |v: &mut dyn Iterator<Item = f64>| v.map(|x| x * x).sum::<f64>().sqrt();
    before
        .iter()
        .zip(after)
        .map(|(a, b)| {
            let diff = norm(&mut a.iter().zip(b).map(|(&x, &y)| x as f64 - y as f64));
            diff / norm(&mut a.iter().map(|&x| x as f64)).max(1e-30)
        })
        .fold(0.0, f64::max)
}

impl ShiftTally {
    fn figures(&self, names: &[String], b: &Bootstrap) -> ShiftFigures {
        let ratio = |items: &[(f64, f64)]| {
            let (num, den): (Vec<f64>, Vec<f64>) = items.iter().copied().unzip();
            Estimate::ratio(b, &num, &den)
        };
        let f1 = |w: &[u32]| f1_scores_weighted(&self.predicted, &self.truth, w).f1;
        let n = self.truth.len();
        ShiftFigures {
            reasons_f1: Estimate { value: f1(&vec![1; n]), ci95: b.ci95(n, f1), count: n },
            counterfactual: self.counterfactual.figures(names, b),
            map_stability: ratio(&self.stability),
            max_sensitivity: ratio(&self.sensitivity),
            warning_rate: ratio(&self.warned),
            familiarity_warning_rate: ratio(&self.unfamiliar),
            stability_warning_rate: ratio(&self.perturbed),
            unstable_rate: ratio(&self.unstable),
        }
    }
}

/// One shift's figures. In JSON: `reasons_f1`, `flip_rate`, `collateral_flip_rate`,
/// `invariance_flip_rate`, `attention_spearman`, `map_stability`, `max_sensitivity`, each
/// with its `_ci95` and `_count`, then the shifted frames' whole `counterfactual` section.
#[derive(Clone, Debug, PartialEq)]
pub struct ShiftFigures {
    pub reasons_f1: Estimate,
    pub counterfactual: CounterfactualFigures,
    pub map_stability: Estimate,
    pub max_sensitivity: Estimate,
    /// Shifted frames warned by either check (crate::stability), by each alone, and the
    /// share whose reasons the shift changed.
    pub warning_rate: Estimate,
    pub familiarity_warning_rate: Estimate,
    pub stability_warning_rate: Estimate,
    pub unstable_rate: Estimate,
}

impl Serialize for ShiftFigures {
    fn serialize<S: Serializer>(&self, s: S) -> std::result::Result<S::Ok, S::Error> {
        let c = &self.counterfactual;
        let mut map = s.serialize_map(None)?;
        put_estimate(&mut map, "reasons_f1", &self.reasons_f1)?;
        put_estimate(&mut map, "flip_rate", &c.flip_rate)?;
        put_estimate(&mut map, "collateral_flip_rate", &c.collateral_flip_rate)?;
        put_estimate(&mut map, "invariance_flip_rate", &c.invariance_flip_rate)?;
        put_estimate(&mut map, "attention_spearman", &c.attention_spearman)?;
        put_estimate(&mut map, "map_stability", &self.map_stability)?;
        put_estimate(&mut map, "max_sensitivity", &self.max_sensitivity)?;
        put_estimate(&mut map, "warning_rate", &self.warning_rate)?;
        put_estimate(&mut map, "familiarity_warning_rate", &self.familiarity_warning_rate)?;
        put_estimate(&mut map, "stability_warning_rate", &self.stability_warning_rate)?;
        put_estimate(&mut map, "unstable_rate", &self.unstable_rate)?;
        map.serialize_entry("counterfactual", c)?;
        map.end()
    }
}

/// The shifts' figures, in the order given: a JSON object keyed by each shift's name.
#[derive(Clone, Debug, PartialEq)]
pub struct RobustnessFigures(pub Vec<(String, ShiftFigures)>);

impl Serialize for RobustnessFigures {
    fn serialize<S: Serializer>(&self, s: S) -> std::result::Result<S::Ok, S::Error> {
        let mut map = s.serialize_map(Some(self.0.len()))?;
        for (name, figures) in &self.0 {
            map.serialize_entry(name, figures)?;
        }
        map.end()
    }
}

impl RobustnessFigures {
    /// The section as text: a row per shift, with the counterfactual verdict on the
    /// shifted frames (the intervals are in the JSON).
    pub fn table(&self) -> String {
        let mut s = format!(
            "robustness: the audited scenes filmed again under each shift\n{:<18} {:>6} {:>10} {:>9} {:>10} {:>10} {:>8} {:>9} {:>9} {:>8} {:>8}  {}\n",
            "shift", "frames", "reasons F1", "flip rate", "collateral", "invariance", "Spearman", "stability", "max-sens.", "changed", "warned", "verdict"
        );
        for (name, f) in &self.0 {
            let c = &f.counterfactual;
            s += &format!(
                "{:<18} {:>6} {:>10.3} {:>9.3} {:>10.3} {:>10.3} {:>8.3} {:>9.3} {:>9.3} {:>8.3} {:>8.3}  {}\n",
                name,
                f.reasons_f1.count,
                f.reasons_f1.value,
                c.flip_rate.value,
                c.collateral_flip_rate.value,
                c.invariance_flip_rate.value,
                c.attention_spearman.value,
                f.map_stability.value,
                f.max_sensitivity.value,
                f.unstable_rate.value,
                f.warning_rate.value,
                c.verdict().0
            );
        }
        s
    }

    /// The section's verdict line: under which shifts the explanations stay faithful by
    /// the counterfactual bars, and under which they do not.
    pub fn verdict(&self) -> String {
        let (held, broke): (Vec<_>, Vec<_>) =
            self.0.iter().partition(|(_, f)| f.counterfactual.verdict().0 == "faithful");
        let names = |v: &[&(String, ShiftFigures)]| v.iter().map(|(n, _)| n.as_str()).collect::<Vec<_>>().join(", ");
        match (held.is_empty(), broke.is_empty()) {
            (_, true) => format!("Filmed under each of the {} shifts ({}), the explanations stay faithful by the counterfactual bars.", held.len(), names(&held)),
            (true, _) => format!("Filmed under each of the {} shifts ({}), the explanations fall short of the counterfactual bars.", broke.len(), names(&broke)),
            _ => format!("Filmed under the shifts, the explanations stay faithful by the counterfactual bars under {}, and fall short of them under {}.", names(&held), names(&broke)),
        }
    }
}

#[cfg(test)]
mod tests;
