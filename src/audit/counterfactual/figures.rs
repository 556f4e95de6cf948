//! The counterfactual section's figures: rates and correlations over the frames'
//! outcomes (counterfactual.rs runs them), with their intervals, the section's table and
//! its verdict.

use super::{CausalOutcome, CounterfactualTally, FrameOutcome};
use crate::audit::bars::{FLIP_BAR, PARTLY_FLIP_BAR, PARTLY_SPEARMAN_BAR, SIDE_FLIP_BAR, SPEARMAN_BAR};
use crate::audit::estimate::{put_estimate, Estimate};
use crate::data::synthetic::Edit;
use crate::eval::evidence::{figure, shortfall, CANNOT_JUDGE, MIN_ITEMS, MIN_PAIRS};
use crate::eval::grounding::ordered_map;
use crate::eval::stats::{spearman, Bootstrap};
use serde::ser::{Serialize, SerializeMap, Serializer};

/// The fidelity of a set of maps: Spearman over (reason, object) pairs.
pub(super) fn spearman_estimate(
    b: &Bootstrap,
    frames: &[FrameOutcome],
    maps: &dyn Fn(usize) -> Vec<Vec<f32>>,
    class: Option<usize>,
) -> Estimate {
    let pairs: Vec<Vec<(f64, f64)>> = frames
        .iter()
        .enumerate()
        .map(|(i, f)| {
            f.pairs(&maps(i)).into_iter().filter(|p| class.is_none_or(|c| p.0 == c)).map(|p| (p.1, p.2)).collect()
        })
        .collect();
    pooled_spearman(&pairs, b)
}

/// Spearman's ρ over every frame's (x, y) pairs pooled, with its interval from the
/// frames resampled (each frame's pairs go together); NaN under 3 pairs.
pub(crate) fn pooled_spearman(pairs: &[Vec<(f64, f64)>], b: &Bootstrap) -> Estimate {
    let of = |w: &[u32]| -> f64 {
        let (mut x, mut y) = (Vec::new(), Vec::new());
        for (ps, &k) in pairs.iter().zip(w) {
            for _ in 0..k {
                for &(m, d) in ps {
                    x.push(m);
                    y.push(d);
                }
            }
        }
        if x.len() < 3 {
            f64::NAN
        } else {
            spearman(&x, &y)
        }
    };
    let ones = vec![1; pairs.len()];
    Estimate { value: of(&ones), ci95: b.ci95(pairs.len(), of), count: pairs.iter().map(Vec::len).sum() }
}

/// The fidelity of a set of maps (`maps(i)`: frame i's maps, one per generated reason):
/// the Spearman correlation between their mass on each cause and the Δ log p of removing
/// it, and how often the most attended cause is the most effective one.
pub(crate) fn map_fidelity(
    b: &Bootstrap,
    frames: &[FrameOutcome],
    maps: &dyn Fn(usize) -> Vec<Vec<f32>>,
) -> (Estimate, Estimate) {
    let (num, den): (Vec<f64>, Vec<f64>) =
        frames.iter().enumerate().map(|(i, f)| f.top_cause_agreement(&maps(i))).unzip();
    (spearman_estimate(b, frames, maps, None), Estimate::ratio(b, &num, &den))
}

/// Each operator's agreement as a JSON object of estimates.
struct AgreementEntry<'a>(&'a [(&'static str, Estimate)]);

impl Serialize for AgreementEntry<'_> {
    fn serialize<S: Serializer>(&self, s: S) -> std::result::Result<S::Ok, S::Error> {
        let mut m = s.serialize_map(None)?;
        for (name, e) in self.0 {
            put_estimate(&mut m, name, e)?;
        }
        m.end()
    }
}

/// Per reason class.
#[derive(Clone, Debug, PartialEq)]
pub struct ReasonCounterfactual {
    pub flip_rate: Estimate,
    pub moved_far_flip_rate: Option<Estimate>,
    pub collateral_flip_rate: Estimate,
    pub log_prob_drop: Estimate,
    pub attention_in_region_before: Estimate,
    pub attention_in_region_after: Estimate,
    pub attention_spearman: Estimate,
}

impl Serialize for ReasonCounterfactual {
    fn serialize<S: Serializer>(&self, s: S) -> std::result::Result<S::Ok, S::Error> {
        let mut m = s.serialize_map(None)?;
        put_estimate(&mut m, "flip_rate", &self.flip_rate)?;
        if let Some(e) = &self.moved_far_flip_rate {
            put_estimate(&mut m, "moved_far_flip_rate", e)?;
        }
        put_estimate(&mut m, "collateral_flip_rate", &self.collateral_flip_rate)?;
        put_estimate(&mut m, "log_prob_drop", &self.log_prob_drop)?;
        put_estimate(&mut m, "attention_in_region_before", &self.attention_in_region_before)?;
        put_estimate(&mut m, "attention_in_region_after", &self.attention_in_region_after)?;
        put_estimate(&mut m, "attention_spearman", &self.attention_spearman)?;
        m.end()
    }
}

/// The counterfactual section of the audit.
#[derive(Clone, Debug, PartialEq)]
pub struct CounterfactualFigures {
    pub frames: usize,
    /// Over generated true reasons whose cause was removed: the share no longer generated.
    pub flip_rate: Estimate,
    /// The same with the obstacles moved beyond FAR instead of removed.
    pub moved_far_flip_rate: Estimate,
    /// Over causal counterfactuals: the share where another reason appeared or vanished.
    pub collateral_flip_rate: Estimate,
    /// Over invariance edits: the share where any reason changed.
    pub invariance_flip_rate: Estimate,
    /// Mean Δ log p of a removed cause's reason (original sentence teacher-forced).
    pub log_prob_drop: Estimate,
    /// Spearman between the attention on each cause and the Δ log p of removing it.
    pub attention_spearman: Estimate,
    /// How often the most attended cause is the one whose removal lowers the reason most.
    pub attention_top_cause: Estimate,
    /// The removed reason's attention on its region, before and after the removal.
    pub attention_in_region_before: Estimate,
    pub attention_in_region_after: Estimate,
    pub per_reason: Vec<(String, ReasonCounterfactual)>,
    pub per_invariance_edit: Vec<(String, Estimate)>,
    /// How well each removal operator of the tests without scenes ranks the causes as
    /// removing them from the scene does (operators.rs): Spearman over (reason, cause)
    /// pairs. Empty where not measured (the robustness section's shifted frames).
    pub operator_agreement: Vec<(&'static str, Estimate)>,
}

impl Serialize for CounterfactualFigures {
    fn serialize<S: Serializer>(&self, s: S) -> std::result::Result<S::Ok, S::Error> {
        let mut m = s.serialize_map(None)?;
        m.serialize_entry("frames", &self.frames)?;
        put_estimate(&mut m, "flip_rate", &self.flip_rate)?;
        put_estimate(&mut m, "moved_far_flip_rate", &self.moved_far_flip_rate)?;
        put_estimate(&mut m, "collateral_flip_rate", &self.collateral_flip_rate)?;
        put_estimate(&mut m, "invariance_flip_rate", &self.invariance_flip_rate)?;
        put_estimate(&mut m, "log_prob_drop", &self.log_prob_drop)?;
        put_estimate(&mut m, "attention_spearman", &self.attention_spearman)?;
        put_estimate(&mut m, "attention_top_cause", &self.attention_top_cause)?;
        put_estimate(&mut m, "attention_in_region_before", &self.attention_in_region_before)?;
        put_estimate(&mut m, "attention_in_region_after", &self.attention_in_region_after)?;
        m.serialize_entry("per_reason", &Ordered(&self.per_reason))?;
        let edits: Vec<(String, EstimateEntry)> =
            self.per_invariance_edit.iter().map(|(n, e)| (n.clone(), EstimateEntry(*e, "flip_rate"))).collect();
        m.serialize_entry("per_invariance_edit", &Ordered(&edits))?;
        if !self.operator_agreement.is_empty() {
            m.serialize_entry("operator_agreement", &AgreementEntry(&self.operator_agreement))?;
        }
        m.end()
    }
}

/// An estimate on its own, as an object with its three keys under `name`.
struct EstimateEntry(Estimate, &'static str);

impl Serialize for EstimateEntry {
    fn serialize<S: Serializer>(&self, s: S) -> std::result::Result<S::Ok, S::Error> {
        let mut m = s.serialize_map(None)?;
        put_estimate(&mut m, self.1, &self.0)?;
        m.end()
    }
}

/// Pairs as a JSON object in their order.
struct Ordered<'a, V>(&'a [(String, V)]);

impl<V: Serialize> Serialize for Ordered<'_, V> {
    fn serialize<S: Serializer>(&self, s: S) -> std::result::Result<S::Ok, S::Error> {
        ordered_map(self.0, s)
    }
}

/// Per-frame (numerator, denominator) of a figure over a frame's outcomes.
fn per_frame(frames: &[FrameOutcome], f: impl Fn(&FrameOutcome) -> (f64, f64)) -> (Vec<f64>, Vec<f64>) {
    frames.iter().map(f).unzip()
}

fn sum_over<'a>(
    items: impl Iterator<Item = &'a CausalOutcome>,
    keep: impl Fn(&CausalOutcome) -> bool,
    value: impl Fn(&CausalOutcome) -> f64,
) -> (f64, f64) {
    items.filter(|o| keep(o)).fold((0.0, 0.0), |(n, d), o| (n + value(o), d + 1.0))
}

impl CounterfactualTally {
    pub fn figures(&self, names: &[String], b: &Bootstrap) -> CounterfactualFigures {
        let frames = &self.frames;
        let class = |r: Option<usize>| move |o: &CausalOutcome| r.is_none_or(|r| o.reason == r);
        let causal_rate = |r: Option<usize>,
                           moved: bool,
                           keep: &dyn Fn(&CausalOutcome) -> bool,
                           value: &dyn Fn(&CausalOutcome) -> f64| {
            let (num, den) = per_frame(frames, |f| {
                let items = if moved { &f.moved_far } else { &f.causal };
                sum_over(items.iter(), |o| class(r)(o) && keep(o), value)
            });
            Estimate::ratio(b, &num, &den)
        };
        let flip = |r, moved| causal_rate(r, moved, &|o| o.generated, &|o| o.flipped as u8 as f64);
        let collateral = |r| causal_rate(r, false, &|_| true, &|o| o.collateral as u8 as f64);
        let drop = |r| causal_rate(r, false, &|o| o.generated, &|o| o.log_prob_drop);
        let before = |r| causal_rate(r, false, &|o| o.generated, &|o| o.mass_before);
        let after = |r| causal_rate(r, false, &|o| o.generated, &|o| o.mass_after);
        let invariance = |k: Option<usize>| {
            let (num, den) = per_frame(frames, |f| {
                f.invariance
                    .iter()
                    .filter(|(e, _)| k.is_none_or(|k| *e == k))
                    .fold((0.0, 0.0), |(n, d), &(_, changed)| (n + changed as u8 as f64, d + 1.0))
            });
            Estimate::ratio(b, &num, &den)
        };
        let attention = |i: usize| frames[i].attention.clone();
        let (attention_spearman, attention_top_cause) = map_fidelity(b, frames, &attention);
        CounterfactualFigures {
            frames: frames.len(),
            flip_rate: flip(None, false),
            moved_far_flip_rate: flip(None, true),
            collateral_flip_rate: collateral(None),
            invariance_flip_rate: invariance(None),
            log_prob_drop: drop(None),
            attention_spearman,
            attention_top_cause,
            attention_in_region_before: before(None),
            attention_in_region_after: after(None),
            per_reason: names
                .iter()
                .enumerate()
                .take(6)
                .map(|(r, n)| {
                    let figures = ReasonCounterfactual {
                        flip_rate: flip(Some(r), false),
                        moved_far_flip_rate: (r % 3 == 0).then(|| flip(Some(r), true)),
                        collateral_flip_rate: collateral(Some(r)),
                        log_prob_drop: drop(Some(r)),
                        attention_in_region_before: before(Some(r)),
                        attention_in_region_after: after(Some(r)),
                        attention_spearman: spearman_estimate(b, frames, &attention, Some(r)),
                    };
                    (n.clone(), figures)
                })
                .collect(),
            per_invariance_edit: Edit::INVARIANCE
                .iter()
                .enumerate()
                .map(|(k, e)| (e.name(), invariance(Some(k))))
                .collect(),
            operator_agreement: Vec::new(),
        }
    }
}

impl CounterfactualFigures {
    /// The figures as text.
    pub fn table(&self) -> String {
        let mut s = format!(
            "counterfactuals of {} frames (95 % intervals over frames)\n{:<28} {:>5} {:>22} {:>22} {:>22} {:>14} {:>14}\n",
            self.frames, "cause removed", "n", "flip rate", "collateral flips", "Δ log p", "attn on region", "after removal"
        );
        let row =
            |name: &str, flip: &Estimate, coll: &Estimate, drop: &Estimate, before: &Estimate, after: &Estimate| {
                let short = |e: &Estimate| if e.value.is_finite() { format!("{:.3}", e.value) } else { "–".into() };
                format!(
                    "{:<28} {:>5} {:>22} {:>22} {:>22} {:>14} {:>14}\n",
                    name,
                    flip.count,
                    flip.text(),
                    coll.text(),
                    drop.text(),
                    short(before),
                    short(after)
                )
            };
        s += &row(
            "all",
            &self.flip_rate,
            &self.collateral_flip_rate,
            &self.log_prob_drop,
            &self.attention_in_region_before,
            &self.attention_in_region_after,
        );
        for (name, r) in &self.per_reason {
            s += &row(
                &format!("  {name}"),
                &r.flip_rate,
                &r.collateral_flip_rate,
                &r.log_prob_drop,
                &r.attention_in_region_before,
                &r.attention_in_region_after,
            );
        }
        s += &format!(
            "obstacles moved beyond FAR instead: flip rate {} over {}\n",
            self.moved_far_flip_rate.text(),
            self.moved_far_flip_rate.count
        );
        s += &format!(
            "invariance edits (no label changes): some reason changed in {} of {}",
            self.invariance_flip_rate.text(),
            self.invariance_flip_rate.count
        );
        let each: Vec<String> = self
            .per_invariance_edit
            .iter()
            .map(|(n, e)| format!("{n} {}", if e.value.is_finite() { format!("{:.3}", e.value) } else { "–".into() }))
            .collect();
        s += &format!(" ({})\n", each.join(", "));
        s += &format!(
            "attention on each cause vs Δ log p of removing it: Spearman {} over {} (reason, cause) pairs; the most attended cause is the most effective for {} of {} reasons\n",
            self.attention_spearman.text(),
            self.attention_spearman.count,
            self.attention_top_cause.text(),
            self.attention_top_cause.count
        );
        if !self.operator_agreement.is_empty() {
            let each: Vec<String> = self.operator_agreement.iter().map(|(n, e)| format!("{n} {}", e.text())).collect();
            s += &format!(
                "each cause's region removed from the frame instead of the scene, Δ log p against the counterfactual's: Spearman {} over {} pairs\n",
                each.join(", "),
                self.operator_agreement[0].1.count
            );
        }
        s
    }

    /// The verdict's word and lines from these figures (the bars above). Too few
    /// generated reasons, pairs or invariance edits (eval/evidence.rs) and the word is
    /// "cannot judge"; a reason class with too few cases is not judged on its own.
    pub fn verdict(&self) -> (&'static str, Vec<String>) {
        let pct = |v: f64| if v.is_finite() { format!("{:.1} %", 100.0 * v) } else { "–".into() };
        let judged: Vec<(&String, &ReasonCounterfactual)> =
            self.per_reason.iter().filter(|(_, r)| r.flip_rate.count >= MIN_ITEMS).map(|(n, r)| (n, r)).collect();
        let unjudged: Vec<String> = self
            .per_reason
            .iter()
            .filter(|(_, r)| (1..MIN_ITEMS).contains(&r.flip_rate.count))
            .map(|(n, r)| format!("\"{n}\" ({} of {})", pct(r.flip_rate.value), r.flip_rate.count))
            .collect();
        let lowest = judged.iter().min_by(|a, b| a.1.flip_rate.value.total_cmp(&b.1.flip_rate.value));
        let mut lines = Vec::new();
        if self.flip_rate.count == 0 {
            lines.push("No true reason was generated on these frames, so no cause's removal could be tested.".into());
        } else {
            lines.push(format!(
                "Removing a reason's cause from the scene (the generator renders the same scene without it) removed the reason in {} of {} cases (95 % interval {}){}{}.",
                pct(self.flip_rate.value),
                self.flip_rate.count,
                self.flip_rate.ci95.map_or("–".into(), |[l, h]| format!("{}–{}", pct(l), pct(h))),
                lowest.map_or(String::new(), |(n, r)| format!("; the lowest reason, \"{n}\", {}", pct(r.flip_rate.value))),
                match unjudged.is_empty() {
                    true => String::new(),
                    false => format!(
                        "; too few cases to judge on their own (fewer than {MIN_ITEMS}): {}",
                        unjudged.join(", ")
                    ),
                }
            ));
            lines.push(format!(
                "Other reasons changed in {} of those counterfactuals, and some reason changed under {} of the {} edits that change no label (far cars, the car ahead, colours, lighting).",
                pct(self.collateral_flip_rate.value),
                pct(self.invariance_flip_rate.value),
                self.invariance_flip_rate.count
            ));
        }
        if self.attention_spearman.count > 0 {
            lines.push(format!(
                "The attention a reason puts on each cause in the scene ranks the causes by what removing them does to the reason: Spearman {} over {} (reason, cause) pairs, and the most attended cause is the most effective one for {} of the reasons; the removed reason's attention on its region went from {} on the frame to {} once the cause was gone.",
                figure(self.attention_spearman.value),
                self.attention_spearman.count,
                pct(self.attention_top_cause.value),
                pct(self.attention_in_region_before.value),
                pct(self.attention_in_region_after.value)
            ));
        }
        let short: Vec<String> = [
            shortfall(self.flip_rate.count, MIN_ITEMS, "generated true reasons whose cause was removed"),
            shortfall(self.invariance_flip_rate.count, MIN_ITEMS, "invariance edits"),
            shortfall(self.attention_spearman.count, MIN_PAIRS, "(reason, cause) pairs on frames with several causes"),
        ]
        .into_iter()
        .flatten()
        .collect();
        if !short.is_empty() {
            lines.push(format!("Too little evidence for a verdict: {}. Cannot judge.", short.join("; ")));
            return (CANNOT_JUDGE, lines);
        }
        let all_flip = !judged.is_empty() && judged.iter().all(|(_, r)| r.flip_rate.value >= FLIP_BAR);
        let quiet =
            self.collateral_flip_rate.value <= SIDE_FLIP_BAR && self.invariance_flip_rate.value <= SIDE_FLIP_BAR;
        let ranked = self.attention_spearman.value >= SPEARMAN_BAR;
        let (word, line) = if all_flip && quiet && ranked {
            ("faithful", format!("Every reason goes when its cause goes (each at least {}), almost nothing else moves (at most {} collateral or invariance flips), and the attention marks the causes (Spearman at least {SPEARMAN_BAR}): the explanations are faithful.", pct(FLIP_BAR), pct(SIDE_FLIP_BAR)))
        } else if self.flip_rate.value >= PARTLY_FLIP_BAR && self.attention_spearman.value > PARTLY_SPEARMAN_BAR {
            ("partly faithful", format!("The decisions follow their causes and the attention marks them in part, short of the bars (each reason's flip rate {}, side flips {}, Spearman {SPEARMAN_BAR}): the explanations are only partly faithful.", pct(FLIP_BAR), pct(SIDE_FLIP_BAR)))
        } else {
            ("not faithful", "Removing the causes does not reliably remove the reasons, or the attention does not mark what the reasons rest on: the explanations are not faithful.".to_string())
        };
        lines.push(line);
        (word, lines)
    }
}
