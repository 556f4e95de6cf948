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

use super::counterfactual::{map_fidelity, put_estimate, shown, Estimate, FrameOutcome};
use super::runs::{cell_edited_frames, run_variants, CellEdit};
use super::GeneratedReason;
use crate::attribution::{gradcam, input_x_gradient, integrated_gradients, Method, Target};
use crate::data::masks::{mask_bit, ReasonMasks};
use crate::data::reasons::Vocabulary;
use crate::error::Result;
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
fn auc(x: &[f64], p: &[f64]) -> f64 {
    (1..p.len()).map(|i| (x[i] - x[i - 1]) * (p[i] + p[i - 1]) / 2.0).sum()
}

impl MethodTally {
    pub fn new(limit: usize, ig_steps: usize, deletion_steps: usize) -> Self {
        let n = Method::ALL.len();
        MethodTally {
            limit,
            ig_steps,
            deletion_steps,
            scores: vec![Vec::new(); n],
            maps: vec![Vec::new(); n],
            completeness: Vec::new(),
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
                let scores = MethodScores {
                    pointing: est(m, &|s| s.pointing),
                    mass: est(m, &|s| s.mass),
                    deletion_auc: est(m, &|s| s.deletion),
                    insertion_auc: est(m, &|s| s.insertion),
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
            "explanation methods on the first {} frames (95 % intervals over frames)\n{:<22} {:>22} {:>22} {:>22} {:>22} {:>22}\n",
            self.frames, "method", "pointing", "mass", "deletion AUC (low)", "insertion AUC (high)", "Spearman with Δ log p"
        );
        for (name, m) in &self.per_method {
            let cf = m.counterfactual_spearman.as_ref().map_or("–".to_string(), shown);
            s += &format!(
                "{:<22} {:>22} {:>22} {:>22} {:>22} {:>22}\n",
                name,
                shown(&m.pointing),
                shown(&m.mass),
                shown(&m.deletion_auc),
                shown(&m.insertion_auc),
                cf
            );
        }
        s += &format!(
            "integrated gradients at {} points: completeness error median {:.3}, 95th percentile {:.3}; {:.0} % of reasons within 5 %\n",
            self.ig_steps,
            self.ig_completeness_median,
            self.ig_completeness_p95,
            100.0 * self.ig_complete_share
        );
        s
    }

    /// What the comparison shows, figure by figure: the best method, and whether its
    /// interval clears the attention's (or the attention's clears the best other's).
    pub fn verdict(&self) -> String {
        type Figure = fn(&MethodScores) -> Option<&Estimate>;
        let figures: [(&str, bool, Figure); 5] = [
            ("pointing", true, |m| Some(&m.pointing)),
            ("mass in the mask", true, |m| Some(&m.mass)),
            ("deletion AUC", false, |m| Some(&m.deletion_auc)),
            ("insertion AUC", true, |m| Some(&m.insertion_auc)),
            ("Spearman with the counterfactual Δ log p", true, |m| m.counterfactual_spearman.as_ref()),
        ];
        let mut parts = Vec::new();
        for (name, higher, get) in figures {
            let Some(attention) = self.per_method.first().and_then(|(_, m)| get(m)).filter(|e| e.value.is_finite())
            else {
                continue;
            };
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
        format!("Is the model's own attention a better explanation than a post-hoc one? {}.", parts.join("; "))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::data::reasons::ReasonSet;
    use crate::describe::decode_config;
    use crate::models::decode::score;
    use crate::models::Attend;
    use crate::tape::Tape;

    #[test]
    fn the_area_under_a_curve_is_its_trapezoids() {
        assert_eq!(auc(&[0.0, 0.5, 1.0], &[1.0, 0.5, 0.0]), 0.5);
        // Uneven steps: 0.25·(1 + 0.5)/2 + 0.75·(0.5 + 0.1)/2 = 0.1875 + 0.225.
        assert!((auc(&[0.0, 0.25, 1.0], &[1.0, 0.5, 0.1]) - 0.4125).abs() < 1e-12);
        assert_eq!(auc(&[0.0], &[1.0]), 0.0);
    }

    /// The probability of a reason's words on `frame`, the sentence teacher-forced.
    fn probability(
        model: &RiaModel,
        store: &mut ParamStore<f32>,
        frame: Tensor<f32>,
        s: &Sentence,
        g: &GeneratedReason,
    ) -> f64 {
        let vocab = Vocabulary::new(ReasonSet::Six);
        let mut tape = Tape::inference(store);
        let x = tape.input(frame);
        let features = model.encoder.features(&mut tape, x, false);
        let scored = score(
            &model.decoder,
            &mut tape,
            features,
            std::slice::from_ref(&s.tokens),
            &decode_config(&vocab, Attend::Model),
        );
        scored[0].log_probs[g.span.clone()].iter().sum::<f64>().exp()
    }

    /// The attention's scores on one frame recomputed from their definitions: the cells
    /// in the map's order removed from the frame (deletion) or put back into the
    /// mean-colour frame (insertion) at n = 0, 2, 4, 6 of the 2 × 3 grid, the reason's
    /// probability at each, the trapezoids; and pointing and mass on a mask of the left
    /// column for the reasons the label holds.
    #[test]
    fn the_attentions_curves_and_grounding_are_their_definitions() {
        let (model, mut store) = super::super::small_model("mobilenet_v2");
        let vocab = Vocabulary::new(ReasonSet::Six);
        let mut rng = crate::rng::Rng::new(8);
        let frames = Tensor::from_vec([2, 3, 64, 96], (0..2 * 3 * 64 * 96).map(|_| rng.normal() as f32).collect());
        let labels = [[true, false, false, false, false, true], [false, true, false, false, false, false]];
        let tokens: Vec<Vec<usize>> = labels
            .iter()
            .map(|l| {
                let t = vocab.encode(l);
                t[1..=t.iter().position(|&x| x == vocab.eos()).unwrap()].to_vec()
            })
            .collect();
        let sentences = {
            let mut tape = Tape::inference(&mut store);
            let x = tape.input(frames.clone());
            let features = model.encoder.features(&mut tape, x, false);
            score(&model.decoder, &mut tape, features, &tokens, &decode_config(&vocab, Attend::Model))
        };
        let reasons: Vec<Vec<GeneratedReason>> =
            sentences.iter().map(|s| super::super::generated_reasons(&vocab, s)).collect();
        assert_eq!(reasons[0].len(), 2);
        // Reason 0's mask is the left column of cells; reason 5's mask bit is empty.
        let mut bits = vec![0u8; 64 * 96];
        for y in 0..64 {
            for x in 0..32 {
                bits[y * 96 + x] = 1;
            }
        }
        let masks = vec![Some(ReasonMasks { bits, width: 96, height: 64 }), None];
        // The label of frame 0 says reason 0 only: reason 5 is generated but not true.
        let truth: Vec<&[bool]> = vec![&[true, false, false, false, false, false], &labels[1]];
        let batch = Batch { frames: &frames, sentences: &sentences, reasons: &reasons, masks: &masks, truth };
        let mut tally = MethodTally::new(1, 2, 3);
        tally.run(&model, &mut store, &vocab, &batch, 4).unwrap();
        assert_eq!(tally.frames(), 1, "the limit: one frame");
        tally.run(&model, &mut store, &vocab, &batch, 4).unwrap();
        assert_eq!(tally.frames(), 1);
        let frame0 = Tensor::from_vec([1, 3, 64, 96], frames.data[..3 * 64 * 96].to_vec());
        let x = [0.0, 1.0 / 3.0, 2.0 / 3.0, 1.0];
        let (mut deletion, mut insertion) = (0.0, 0.0);
        for g in &reasons[0] {
            let mut order: Vec<usize> = (0..6).collect();
            order.sort_by(|&a, &b| g.pooled[b].total_cmp(&g.pooled[a]).then(a.cmp(&b)));
            let edited = |n: usize, insert: bool| {
                let edit = CellEdit { image: 0, cells: order[..n].to_vec(), insert };
                cell_edited_frames(&frame0, (2, 3), &[edit])
            };
            let full = probability(&model, &mut store, frame0.clone(), &sentences[0], g);
            let d: Vec<f64> = std::iter::once(full)
                .chain([2, 4, 6].map(|n| probability(&model, &mut store, edited(n, false), &sentences[0], g)))
                .collect();
            let i: Vec<f64> = [0, 2, 4]
                .map(|n| probability(&model, &mut store, edited(n, true), &sentences[0], g))
                .into_iter()
                .chain(std::iter::once(full))
                .collect();
            let trapezoids = |p: &[f64]| (1..4).map(|k| (x[k] - x[k - 1]) * (p[k] + p[k - 1]) / 2.0).sum::<f64>();
            deletion += trapezoids(&d);
            insertion += trapezoids(&i);
        }
        let s = tally.scores[0][0];
        assert_eq!(s.deletion.1, 2.0);
        assert!((s.deletion.0 - deletion).abs() < 1e-5, "{} against {deletion}", s.deletion.0);
        assert!((s.insertion.0 - insertion).abs() < 1e-5, "{} against {insertion}", s.insertion.0);
        // Grounding: reason 0 alone (true, with a mask); its mass is the left column's.
        let a = &reasons[0][0].pooled;
        let left = (a[0] + a[3]) as f64 / a.iter().map(|&v| v as f64).sum::<f64>();
        let peak = (0..6).fold(0, |m, i| if a[i] > a[m] { i } else { m });
        assert_eq!(s.mass.1, 1.0);
        assert!((s.mass.0 - left).abs() < 1e-6);
        assert_eq!(s.pointing, ((peak % 3 == 0) as u8 as f64, 1.0));
        assert_eq!(tally.maps[0][0], vec![reasons[0][0].pooled.clone(), reasons[0][1].pooled.clone()]);
        assert_eq!(tally.completeness.len(), 2);
    }

    /// Made-up scores: each figure is Σ num / Σ den over frames, and the completeness
    /// figures are order statistics of the errors.
    #[test]
    fn the_figures_are_the_ratios_and_order_statistics_of_the_scores() {
        let mut t = MethodTally::new(3, 8, 4);
        let s = |p: f64, n: f64| FrameScores {
            pointing: (p, n),
            mass: (0.5 * p, n),
            deletion: (0.2 * n, n),
            insertion: (0.9 * n, n),
        };
        for m in 0..Method::ALL.len() {
            t.scores[m] = vec![s(1.0, 1.0), s(1.0, 3.0)];
            t.maps[m] = vec![vec![], vec![]];
        }
        t.completeness = vec![0.3, 0.01, 0.04, 0.2, 0.0];
        let f = t.figures(&Bootstrap { resamples: 0, seed: 1 }, None);
        assert_eq!(f.frames, 2);
        let (name, a) = &f.per_method[0];
        assert_eq!(name, Method::ALL[0].key());
        assert_eq!((a.pointing.value, a.pointing.count), (0.5, 4));
        assert_eq!(a.mass.value, 0.25);
        assert!((a.deletion_auc.value - 0.2).abs() < 1e-12 && (a.insertion_auc.value - 0.9).abs() < 1e-12);
        assert_eq!(a.counterfactual_spearman, None);
        // Sorted errors 0, 0.01, 0.04, 0.2, 0.3: the median is the third, the 95th
        // percentile the fifth (round(4 · 0.95) = 4), three of five within 5 %.
        assert_eq!((f.ig_completeness_median, f.ig_completeness_p95, f.ig_complete_share), (0.04, 0.3, 0.6));
        t.completeness.clear();
        let f = t.figures(&Bootstrap { resamples: 0, seed: 1 }, Some(&[]));
        assert!(f.ig_completeness_median.is_nan() && f.ig_complete_share == 0.0);
        assert!(f.per_method.iter().all(|(_, m)| m.counterfactual_spearman.is_some()));
        let json = serde_json::to_value(&f).unwrap();
        assert_eq!(json["frames"], 2);
        assert_eq!(json[Method::ALL[0].key()]["pointing_count"], 4);
        assert!(json[Method::ALL[0].key()].get("counterfactual_spearman_ci95").is_some());
        assert_eq!(json["integrated_gradients_steps"], 8);
    }

    fn figures(values: [[f64; 5]; 4], ci: Option<f64>) -> MethodFigures {
        let e = |v: f64| Estimate { value: v, ci95: ci.map(|w| [v - w, v + w]), count: 10 };
        MethodFigures {
            frames: 10,
            per_method: Method::ALL
                .iter()
                .zip(values)
                .map(|(m, v)| {
                    let scores = MethodScores {
                        pointing: e(v[0]),
                        mass: e(v[1]),
                        deletion_auc: e(v[2]),
                        insertion_auc: e(v[3]),
                        counterfactual_spearman: Some(e(v[4])),
                        counterfactual_top_cause: None,
                    };
                    (m.key().to_string(), scores)
                })
                .collect(),
            ig_steps: 32,
            ig_completeness_median: 0.01,
            ig_completeness_p95: 0.04,
            ig_complete_share: 0.97,
        }
    }

    /// The verdict names the best post-hoc method per figure (the lowest deletion AUC,
    /// the highest of the rest) and says whether the intervals separate it from the
    /// attention.
    #[test]
    fn the_verdict_compares_the_attention_with_the_best_other_method_per_figure() {
        let keys: Vec<&str> = Method::ALL.iter().map(|m| m.key()).collect();
        // Attention first: pointing 0.9 against 0.5, 0.7, 0.6; deletion 0.3 against 0.15
        // (best, method 1), 0.4, 0.5.
        let values = [
            [0.9, 0.6, 0.3, 0.8, 0.7],
            [0.5, 0.2, 0.15, 0.95, 0.1],
            [0.7, 0.1, 0.4, 0.5, 0.2],
            [0.6, 0.3, 0.5, 0.6, 0.85],
        ];
        let v = figures(values, Some(0.05)).verdict();
        assert!(
            v.starts_with(
                "Is the model's own attention a better explanation than a post-hoc one? pointing: attention 0.900"
            ),
            "{v}"
        );
        assert!(
            v.contains(&format!(
                "pointing: attention 0.900, best post-hoc ({}) 0.700: the attention is better, beyond the intervals",
                keys[2]
            )),
            "{v}"
        );
        assert!(v.contains(&format!("deletion AUC: attention 0.300, best post-hoc ({}) 0.150: the post-hoc method is better, beyond the intervals", keys[1])), "{v}");
        assert!(v.contains(&format!("insertion AUC: attention 0.800, best post-hoc ({}) 0.950: the post-hoc method is better, beyond the intervals", keys[1])), "{v}");
        assert!(v.contains(&format!("Spearman with the counterfactual Δ log p: attention 0.700, best post-hoc ({}) 0.850: the post-hoc method is better", keys[3])), "{v}");
        // Wide intervals: ahead or behind, within them.
        let v = figures(values, Some(0.5)).verdict();
        assert!(
            v.contains("pointing: attention 0.900, best post-hoc")
                && v.contains("0.700: the attention is ahead, within the intervals"),
            "{v}"
        );
        assert!(v.contains("0.150: the post-hoc method is ahead, within the intervals"), "{v}");
        // No intervals: never "beyond".
        assert!(!figures(values, None).verdict().contains("beyond"));
        // Intervals that touch do not clear: 0.75 − 0.125 = 0.5 + 0.125 (exact in binary).
        let mut touching = values;
        touching[0][0] = 0.75;
        (touching[2][0], touching[3][0]) = (0.25, 0.25);
        let v = figures(touching, Some(0.125)).verdict();
        let expected = format!(
            "pointing: attention 0.750, best post-hoc ({}) 0.500: the attention is ahead, within the intervals",
            keys[1]
        );
        assert!(v.contains(&expected), "{v}");
        let table = figures(values, None).table();
        assert!(table.starts_with("explanation methods on the first 10 frames"));
        assert_eq!(table.lines().count(), 2 + 4 + 1);
        assert!(table.lines().nth(2).unwrap().starts_with(keys[0]));
        assert!(
            table.contains("completeness error median 0.010, 95th percentile 0.040; 97 % of reasons within 5 %"),
            "{table}"
        );
    }
}
