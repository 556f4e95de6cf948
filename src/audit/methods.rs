//! The method comparison: is the model's own attention a better explanation of its
//! decision than a post-hoc one? The attention and three post-hoc explanations of each
//! generated reason (src/attribution.rs: Grad-CAM, input × gradient, integrated
//! gradients, each of the reason's Σ log p), scored with the same figures:
//! - pointing and mass on the reason masks (correctly generated reasons, as grounding);
//! - deletion AUC: the reason's probability Π p(word) as the first n_i = round(i·S/K)
//!   cells of the map's order are set to the frame's mean colour, i = 0 … K, the area
//!   under it against n_i / S (lower: the map found what the reason rests on sooner);
//! - insertion AUC (RISE's insertion curve, Petsiuk et al. 2018): from the mean-colour
//!   frame, the first n_i cells of the order put back (higher is better);
//! - the counterfactual fidelity of the counterfactual section (Spearman between the
//!   map's mass on each cause and the Δ log p of removing it; the top cause), on
//!   synthetic data.
//!
//! Each figure is a mean over reasons with a bootstrap 95 % interval over frames.

use super::counterfactual::figures::map_fidelity;
use super::counterfactual::FrameOutcome;
use super::estimate::{put_estimate, Estimate};
use super::road::{self, RoadTally};
use super::road_stream;
use super::runs::{cell_edited_frames, run_variants, CellEdit};
use super::GeneratedReason;
use crate::attribution::{gradcam, input_x_gradient, integrated_gradients, Method, Target};
use crate::data::masks::{mask_bit, ReasonMasks};
use crate::data::reasons::Vocabulary;
use crate::error::Result;
use crate::eval::evidence::{shortfall, MIN_ITEMS, MIN_PAIRS};
use crate::eval::grounding::ground;
use crate::eval::stats::{weighted_ratio, Bootstrap};
use crate::models::decode::Sentence;
use crate::models::RiaModel;
use crate::params::ParamStore;
use crate::tensor::Tensor;
use serde::ser::{Serialize, SerializeMap, Serializer};

/// Sums and counts of one method's scores over one frame's reasons.
#[derive(Clone, Copy, Debug, Default)]
struct FrameScores {
    pointing: (f64, f64),
    mass: (f64, f64),
    deletion: (f64, f64),
    insertion: (f64, f64),
}

/// Every frame's scores and maps, per method.
pub(crate) struct MethodTally {
    /// Frames compared (the first ones of the audit).
    pub limit: usize,
    pub ig_steps: usize,
    deletion_steps: usize,
    /// [method][frame]
    scores: Vec<Vec<FrameScores>>,
    /// [method][frame][generated reason]
    maps: Vec<Vec<Vec<Vec<f32>>>>,
    /// Integrated gradients' completeness error of every reason.
    completeness: Vec<f64>,
    /// [method]: each map's ROAD curves (road.rs).
    road: Vec<RoadTally>,
    seed: u64,
}

/// One batch's frames as the comparison needs them.
pub(crate) struct Batch<'a> {
    /// [B, 3, H, W], normalized.
    pub frames: &'a Tensor<f32>,
    pub sentences: &'a [Sentence],
    pub reasons: &'a [Vec<GeneratedReason>],
    pub masks: &'a [Option<ReasonMasks>],
    pub truth: Vec<&'a [bool]>,
}

/// The area under a curve sampled at x (trapezoids).
pub(super) fn auc(x: &[f64], p: &[f64]) -> f64 {
    (1..p.len()).map(|i| (x[i] - x[i - 1]) * (p[i] + p[i - 1]) / 2.0).sum()
}

impl MethodTally {
    pub fn new(limit: usize, ig_steps: usize, deletion_steps: usize, seed: u64) -> Self {
        let n = Method::ALL.len();
        MethodTally {
            limit,
            ig_steps,
            deletion_steps,
            scores: vec![Vec::new(); n],
            maps: vec![Vec::new(); n],
            completeness: Vec::new(),
            road: vec![RoadTally::default(); n],
            seed,
        }
    }

    /// Frames compared so far.
    pub fn frames(&self) -> usize {
        self.scores[0].len()
    }

    /// Scores every method on the batch's frames, up to `limit` frames in all.
    pub fn run(
        &mut self,
        model: &RiaModel,
        store: &mut ParamStore<f32>,
        vocab: &Vocabulary,
        b: &Batch<'_>,
        batch: usize,
    ) -> Result<()> {
        let take = self.limit.saturating_sub(self.frames()).min(b.sentences.len());
        if take == 0 {
            return Ok(());
        }
        let targets: Vec<Target> = (0..take)
            .flat_map(|k| {
                b.reasons[k].iter().map(move |g| Target {
                    frame: k,
                    tokens: b.sentences[k].tokens.clone(),
                    words: g.span.clone().collect(),
                })
            })
            .collect();
        let ig = integrated_gradients(model, store, b.frames, &targets, self.ig_steps);
        self.completeness.extend(ig.iter().map(|g| g.completeness_error()));
        let per_method: Vec<Vec<Vec<f32>>> = vec![
            (0..take).flat_map(|k| b.reasons[k].iter().map(|g| g.pooled.clone())).collect(),
            gradcam(model, store, b.frames, &targets),
            input_x_gradient(model, store, b.frames, &targets),
            ig.into_iter().map(|g| g.map).collect(),
        ];
        let curves = self.curves(model, store, vocab, b, &targets, &per_method, batch)?;
        let first = self.frames();
        for (tally, maps) in self.road.iter_mut().zip(&per_method) {
            let mut road = Vec::with_capacity(maps.len());
            let mut at = 0;
            for k in 0..take {
                for (j, g) in b.reasons[k].iter().enumerate() {
                    let stream = road_stream(self.seed, first + k, j);
                    let tokens = &b.sentences[k].tokens[..];
                    road.push(road::Target { frame: k, tokens, span: g.span.clone(), map: &maps[at], stream });
                    at += 1;
                }
            }
            tally.run(model, store, vocab, b.frames, &road, first, batch)?;
        }
        let grid = model.cfg.feature_size();
        for (m, maps) in per_method.into_iter().enumerate() {
            let mut at = 0;
            for k in 0..take {
                let mut s = FrameScores::default();
                let mut frame_maps = Vec::new();
                for g in &b.reasons[k] {
                    let map = &maps[at];
                    let mask = b.masks[k].as_ref().zip(mask_bit(vocab.set, g.reason)).filter(|(m, bit)| m.has(*bit));
                    if let (Some((masks, bit)), true) = (mask, b.truth[k][g.reason]) {
                        let (mass, hit) = ground(map, &masks.cell_shares(bit, grid.0, grid.1));
                        s.pointing = (s.pointing.0 + hit as u8 as f64, s.pointing.1 + 1.0);
                        s.mass = (s.mass.0 + mass, s.mass.1 + 1.0);
                    }
                    let (deletion, insertion) = curves[m][at];
                    s.deletion = (s.deletion.0 + deletion, s.deletion.1 + 1.0);
                    s.insertion = (s.insertion.0 + insertion, s.insertion.1 + 1.0);
                    frame_maps.push(map.clone());
                    at += 1;
                }
                self.scores[m].push(s);
                self.maps[m].push(frame_maps);
            }
        }
        Ok(())
    }

    /// Every (method, target)'s deletion and insertion AUC.
    #[allow(clippy::too_many_arguments)]
    fn curves(
        &self,
        model: &RiaModel,
        store: &mut ParamStore<f32>,
        vocab: &Vocabulary,
        b: &Batch<'_>,
        targets: &[Target],
        per_method: &[Vec<Vec<f32>>],
        batch: usize,
    ) -> Result<Vec<Vec<(f64, f64)>>> {
        let cells = per_method[0].first().map_or(0, Vec::len);
        let steps = self.deletion_steps.clamp(1, cells.max(1));
        let counts: Vec<usize> = (0..=steps).map(|i| ((i * cells) as f64 / steps as f64).round() as usize).collect();
        let mut edits = Vec::new();
        for maps in per_method {
            for (t, map) in targets.iter().zip(maps) {
                let mut order: Vec<usize> = (0..map.len()).collect();
                order.sort_by(|&x, &y| map[y].total_cmp(&map[x]).then(x.cmp(&y)));
                edits.extend(counts[1..].iter().map(|&n| (t, CellEdit::removed(t.frame, order[..n].to_vec()))));
                edits.extend(counts[..steps].iter().map(|&n| (t, CellEdit::inserted(t.frame, order[..n].to_vec()))));
            }
        }
        let grid = model.cfg.feature_size();
        let runs = run_variants(
            model,
            store,
            vocab,
            &edits,
            batch,
            false,
            |chunk| {
                let e: Vec<CellEdit> = chunk.iter().map(|(_, e)| e.clone()).collect();
                Ok(cell_edited_frames(b.frames, grid, &e))
            },
            |(t, _)| t.tokens.clone(),
        )?;
        let x: Vec<f64> = counts.iter().map(|&n| n as f64 / cells as f64).collect();
        let mut out = vec![Vec::with_capacity(targets.len()); per_method.len()];
        let mut at = 0;
        for method in out.iter_mut() {
            for t in targets {
                let full: f64 = t.words.iter().map(|&k| b.sentences[t.frame].log_probs[k]).sum::<f64>().exp();
                let p = |i: usize| runs[at + i].log_prob(&(t.words[0]..t.words[t.words.len() - 1] + 1)).exp();
                let deletion: Vec<f64> = std::iter::once(full).chain((0..steps).map(p)).collect();
                let insertion: Vec<f64> = (steps..2 * steps).map(p).chain(std::iter::once(full)).collect();
                at += 2 * steps;
                method.push((auc(&x, &deletion), auc(&x, &insertion)));
            }
        }
        Ok(out)
    }

    /// The comparison's figures; with the counterfactual section's frames (the same
    /// frames, in order), each map's fidelity to the causes.
    pub fn figures(&self, b: &Bootstrap, counterfactual: Option<&[FrameOutcome]>) -> MethodFigures {
        let est = |m: usize, f: &dyn Fn(&FrameScores) -> (f64, f64)| {
            let (num, den): (Vec<f64>, Vec<f64>) = self.scores[m].iter().map(f).unzip();
            let ones = vec![1; num.len()];
            Estimate {
                value: weighted_ratio(&ones, &num, &den),
                ci95: b.ratio_ci95(&num, &den),
                count: den.iter().sum::<f64>() as usize,
            }
        };
        let per_method = Method::ALL
            .iter()
            .enumerate()
            .map(|(m, method)| {
                let fidelity = counterfactual.map(|frames| {
                    let frames = &frames[..self.frames().min(frames.len())];
                    map_fidelity(b, frames, &|i| self.maps[m][i].clone())
                });
                let road = self.road[m].figures(b);
                let scores = MethodScores {
                    pointing: est(m, &|s| s.pointing),
                    mass: est(m, &|s| s.mass),
                    deletion_auc: est(m, &|s| s.deletion),
                    insertion_auc: est(m, &|s| s.insertion),
                    road_gap: road.gap,
                    road_morf: road.morf,
                    road_lerf: road.lerf,
                    counterfactual_spearman: fidelity.map(|f| f.0),
                    counterfactual_top_cause: fidelity.map(|f| f.1),
                };
                (method.key().to_string(), scores)
            })
            .collect();
        let mut errors = self.completeness.clone();
        errors.sort_by(f64::total_cmp);
        let at = |q: f64| {
            if errors.is_empty() {
                f64::NAN
            } else {
                errors[((errors.len() - 1) as f64 * q).round() as usize]
            }
        };
        MethodFigures {
            frames: self.frames(),
            per_method,
            ig_steps: self.ig_steps,
            ig_completeness_median: at(0.5),
            ig_completeness_p95: at(0.95),
            ig_complete_share: errors.iter().filter(|&&e| e <= 0.05).count() as f64 / errors.len().max(1) as f64,
        }
    }
}

/// One method's scores.
#[derive(Clone, Debug, PartialEq)]
pub struct MethodScores {
    pub pointing: Estimate,
    pub mass: Estimate,
    pub deletion_auc: Estimate,
    pub insertion_auc: Estimate,
    /// ROAD (road.rs): LeRF − MoRF, and each order's mean probability.
    pub road_gap: Estimate,
    pub road_morf: Estimate,
    pub road_lerf: Estimate,
    pub counterfactual_spearman: Option<Estimate>,
    pub counterfactual_top_cause: Option<Estimate>,
}

impl Serialize for MethodScores {
    fn serialize<S: Serializer>(&self, s: S) -> std::result::Result<S::Ok, S::Error> {
        let mut m = s.serialize_map(None)?;
        put_estimate(&mut m, "pointing", &self.pointing)?;
        put_estimate(&mut m, "mass", &self.mass)?;
        put_estimate(&mut m, "deletion_auc", &self.deletion_auc)?;
        put_estimate(&mut m, "insertion_auc", &self.insertion_auc)?;
        put_estimate(&mut m, "road_gap", &self.road_gap)?;
        put_estimate(&mut m, "road_morf", &self.road_morf)?;
        put_estimate(&mut m, "road_lerf", &self.road_lerf)?;
        if let Some(e) = &self.counterfactual_spearman {
            put_estimate(&mut m, "counterfactual_spearman", e)?;
        }
        if let Some(e) = &self.counterfactual_top_cause {
            put_estimate(&mut m, "counterfactual_top_cause", e)?;
        }
        m.end()
    }
}

/// The comparison: each method's scores over `frames` frames, and how complete the
/// integrated gradients were (|Σ attributions − Δy| / |Δy|: median, 95th percentile, the
/// share within 5 %).
#[derive(Clone, Debug, PartialEq)]
pub struct MethodFigures {
    pub frames: usize,
    pub per_method: Vec<(String, MethodScores)>,
    pub ig_steps: usize,
    pub ig_completeness_median: f64,
    pub ig_completeness_p95: f64,
    pub ig_complete_share: f64,
}

impl Serialize for MethodFigures {
    fn serialize<S: Serializer>(&self, s: S) -> std::result::Result<S::Ok, S::Error> {
        let mut m = s.serialize_map(None)?;
        m.serialize_entry("frames", &self.frames)?;
        for (name, scores) in &self.per_method {
            m.serialize_entry(name, scores)?;
        }
        m.serialize_entry("integrated_gradients_steps", &self.ig_steps)?;
        m.serialize_entry("integrated_gradients_completeness_error_median", &self.ig_completeness_median)?;
        m.serialize_entry("integrated_gradients_completeness_error_p95", &self.ig_completeness_p95)?;
        m.serialize_entry("integrated_gradients_complete_within_5_percent", &self.ig_complete_share)?;
        m.end()
    }
}

impl MethodFigures {
    pub fn table(&self) -> String {
        let mut s = format!(
            "explanation methods on the first {} frames (95 % intervals over frames)\n{:<22} {:>22} {:>22} {:>22} {:>22} {:>22} {:>22}\n",
            self.frames, "method", "pointing", "mass", "deletion AUC (low)", "insertion AUC (high)", "ROAD gap (high)", "Spearman with Δ log p"
        );
        for (name, m) in &self.per_method {
            let cf = m.counterfactual_spearman.as_ref().map_or("–".to_string(), Estimate::text);
            s += &format!(
                "{:<22} {:>22} {:>22} {:>22} {:>22} {:>22} {:>22}\n",
                name,
                m.pointing.text(),
                m.mass.text(),
                m.deletion_auc.text(),
                m.insertion_auc.text(),
                m.road_gap.text(),
                cf
            );
        }
        s += &match self.ig_completeness_median.is_finite() {
            true => format!(
                "integrated gradients at {} points: completeness error median {:.3}, 95th percentile {:.3}; {:.0} % of reasons within 5 %\n",
                self.ig_steps,
                self.ig_completeness_median,
                self.ig_completeness_p95,
                100.0 * self.ig_complete_share
            ),
            false => "integrated gradients: completeness not measured (no reason was explained)\n".to_string(),
        };
        s
    }

    /// What the comparison shows, figure by figure: the best method, and whether its
    /// interval clears the attention's (or the attention's clears the best other's).
    pub fn verdict(&self) -> String {
        type Figure = fn(&MethodScores) -> Option<&Estimate>;
        let figures: [(&str, bool, Figure); 6] = [
            ("pointing", true, |m| Some(&m.pointing)),
            ("mass in the mask", true, |m| Some(&m.mass)),
            ("deletion AUC", false, |m| Some(&m.deletion_auc)),
            ("insertion AUC", true, |m| Some(&m.insertion_auc)),
            ("ROAD gap", true, |m| Some(&m.road_gap)),
            ("Spearman with the counterfactual Δ log p", true, |m| m.counterfactual_spearman.as_ref()),
        ];
        let mut parts = Vec::new();
        for (name, higher, get) in figures {
            let Some(attention) = self.per_method.first().and_then(|(_, m)| get(m)).filter(|e| e.value.is_finite())
            else {
                continue;
            };
            let minimum = if name.starts_with("Spearman") { MIN_PAIRS } else { MIN_ITEMS };
            if let Some(short) = shortfall(attention.count, minimum, "items") {
                parts.push(format!("{name}: cannot judge ({short})"));
                continue;
            }
            let others: Vec<(&String, &Estimate)> = self.per_method[1..]
                .iter()
                .filter_map(|(n, m)| get(m).filter(|e| e.value.is_finite()).map(|e| (n, e)))
                .collect();
            let better = |a: f64, b: f64| if higher { a > b } else { a < b };
            let Some((best_name, best)) =
                others.iter().copied().reduce(|a, b| if better(b.1.value, a.1.value) { b } else { a })
            else {
                continue;
            };
            let clear = |a: &Estimate, b: &Estimate| match (a.ci95, b.ci95) {
                (Some([alo, ahi]), Some([blo, bhi])) => {
                    if higher {
                        alo > bhi
                    } else {
                        ahi < blo
                    }
                }
                _ => false,
            };
            let verdict = if clear(attention, best) {
                "the attention is better, beyond the intervals"
            } else if clear(best, attention) {
                "the post-hoc method is better, beyond the intervals"
            } else if better(attention.value, best.value) {
                "the attention is ahead, within the intervals"
            } else {
                "the post-hoc method is ahead, within the intervals"
            };
            parts.push(format!(
                "{name}: attention {:.3}, best post-hoc ({best_name}) {:.3}: {verdict}",
                attention.value, best.value
            ));
        }
        if parts.is_empty() {
            return format!(
                "Is the model's own attention a better explanation than a post-hoc one? Cannot judge: no figure was measured on the {} frames compared (no reason was generated).",
                self.frames
            );
        }
        format!("Is the model's own attention a better explanation than a post-hoc one? {}.", parts.join("; "))
    }
}

#[cfg(test)]
mod tests;
