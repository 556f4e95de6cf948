//! ROAD, RemOve And Debias (Rong, Leemann, Borisov, Kasneci and Kasneci, ICML 2022): a
//! removal test that holds on any data. For each generated reason and its map (the
//! attention, or a post-hoc method's), the cells are ranked by the map, and the share q
//! of them is removed, most relevant first (MoRF) or least relevant first (LeRF), for
//! q in [`FRACTIONS`]; removed cells are filled by noisy linear imputation
//! (imputation.rs), not painted one colour, so the removed region's outline tells the
//! model nothing. The model scores its own sentence, teacher-forced, on each frame: the
//! reason's probability Π p(word).
//!
//! A map that marks what the reason rests on makes the reason fall fast in MoRF order
//! and hold in LeRF order. The figures, each a mean over reasons with a bootstrap 95 %
//! interval over frames: `morf` and `lerf`, the mean probability over the fractions, and
//! `gap` = lerf − morf (Rong et al.'s combined score, here undivided).

use super::bars::{GAP_BAR, PARTLY_GAP_BAR};
use super::estimate::{put_estimate, Estimate};
use super::imputation::imputed_frames;
use super::runs::{run_variants, CellEdit};
use crate::data::reasons::Vocabulary;
use crate::error::Result;
use crate::eval::evidence::{shortfall, CANNOT_JUDGE, MIN_ITEMS};
use crate::eval::stats::Bootstrap;
use crate::models::RiaModel;
use crate::params::ParamStore;
use crate::tensor::Tensor;
use serde::ser::{Serialize, SerializeMap, Serializer};

/// The shares of cells removed (Rong et al. use 0.1 … 0.9; every other one of them).
pub const FRACTIONS: [f64; 5] = [0.1, 0.3, 0.5, 0.7, 0.9];

/// One map to test: its frame in the batch, the sentence scored on it (without `<SOS>`),
/// the reason's words in that sentence and their Σ log p on the frame itself, and a
/// stream for its imputation noise (distinct per reason and frame of the whole audit).
pub(crate) struct Target<'a> {
    pub frame: usize,
    pub tokens: &'a [usize],
    pub span: std::ops::Range<usize>,
    pub map: &'a [f32],
    pub stream: u64,
}

/// One frame's reasons, summed: how many, Σ of their mean MoRF and LeRF probabilities.
#[derive(Clone, Copy, Debug, Default)]
struct FrameSums {
    count: f64,
    morf: f64,
    lerf: f64,
}

/// The ROAD curves of every tested map, frame by frame.
#[derive(Clone, Debug, Default)]
pub(crate) struct RoadTally {
    /// Indexed by the frame's place in the audited set.
    frames: Vec<FrameSums>,
    morf_curve: Vec<f64>,
    lerf_curve: Vec<f64>,
    count: usize,
}

/// The cells removed at each fraction, of a map's order (most relevant first for MoRF,
/// least for LeRF; ties go to the lower cell).
fn removals(map: &[f32], most_first: bool) -> Vec<Vec<usize>> {
    let mut order: Vec<usize> = (0..map.len()).collect();
    match most_first {
        true => order.sort_by(|&x, &y| map[y].total_cmp(&map[x]).then(x.cmp(&y))),
        false => order.sort_by(|&x, &y| map[x].total_cmp(&map[y]).then(x.cmp(&y))),
    }
    FRACTIONS.iter().map(|q| order[..(q * map.len() as f64).round() as usize].to_vec()).collect()
}

impl RoadTally {
    /// Frames tested so far.
    pub fn frames(&self) -> usize {
        self.frames.len()
    }

    /// Runs both orders of every target on the batch's frames ([B, 3, H, W], normalized;
    /// frame k is frame `first + k` of the audited set). Returns each target's mean
    /// (MoRF, LeRF) probability.
    #[allow(clippy::too_many_arguments)]
    pub fn run(
        &mut self,
        model: &RiaModel,
        store: &mut ParamStore<f32>,
        vocab: &Vocabulary,
        frames: &Tensor<f32>,
        targets: &[Target<'_>],
        first: usize,
        batch: usize,
    ) -> Result<Vec<(f64, f64)>> {
        let grid = model.cfg.feature_size();
        let mut edits = Vec::new();
        for (t, target) in targets.iter().enumerate() {
            for (o, most_first) in [true, false].into_iter().enumerate() {
                for (q, cells) in removals(target.map, most_first).into_iter().enumerate() {
                    let seed = target.stream ^ ((o * FRACTIONS.len() + q) as u64).wrapping_mul(0xA24B_AED4_963E_E407);
                    edits.push((t, CellEdit::removed(target.frame, cells), seed));
                }
            }
        }
        let runs = run_variants(
            model,
            store,
            vocab,
            &edits,
            batch,
            false,
            |chunk| {
                let e: Vec<(CellEdit, u64)> = chunk.iter().map(|(_, e, s)| (e.clone(), *s)).collect();
                Ok(imputed_frames(frames, grid, &e))
            },
            |(t, _, _)| targets[*t].tokens.to_vec(),
        )?;
        let n = FRACTIONS.len();
        if self.morf_curve.is_empty() {
            (self.morf_curve, self.lerf_curve) = (vec![0.0; n], vec![0.0; n]);
        }
        let mut out = Vec::with_capacity(targets.len());
        for (t, target) in targets.iter().enumerate() {
            let p: Vec<f64> = runs[2 * n * t..2 * n * (t + 1)].iter().map(|r| r.log_prob(&target.span).exp()).collect();
            let (morf, lerf) = (&p[..n], &p[n..]);
            self.morf_curve.iter_mut().zip(morf).for_each(|(s, v)| *s += v);
            self.lerf_curve.iter_mut().zip(lerf).for_each(|(s, v)| *s += v);
            self.count += 1;
            let mean = |v: &[f64]| v.iter().sum::<f64>() / n as f64;
            let frame = first + target.frame;
            if self.frames.len() <= frame {
                self.frames.resize(frame + 1, FrameSums::default());
            }
            let f = &mut self.frames[frame];
            (f.count, f.morf, f.lerf) = (f.count + 1.0, f.morf + mean(morf), f.lerf + mean(lerf));
            out.push((mean(morf), mean(lerf)));
        }
        Ok(out)
    }

    pub fn figures(&self, b: &Bootstrap) -> RoadFigures {
        let den: Vec<f64> = self.frames.iter().map(|f| f.count).collect();
        let ratio = |num: Vec<f64>| Estimate::ratio(b, &num, &den);
        let curve = |c: &[f64]| c.iter().map(|v| v / self.count.max(1) as f64).collect();
        RoadFigures {
            fractions: FRACTIONS.to_vec(),
            morf_curve: curve(&self.morf_curve),
            lerf_curve: curve(&self.lerf_curve),
            morf: ratio(self.frames.iter().map(|f| f.morf).collect()),
            lerf: ratio(self.frames.iter().map(|f| f.lerf).collect()),
            gap: ratio(self.frames.iter().map(|f| f.lerf - f.morf).collect()),
        }
    }
}

/// The ROAD figures of one set of maps.
#[derive(Clone, Debug, PartialEq)]
pub struct RoadFigures {
    pub fractions: Vec<f64>,
    /// The mean probability at each fraction, in each order.
    pub morf_curve: Vec<f64>,
    pub lerf_curve: Vec<f64>,
    pub morf: Estimate,
    pub lerf: Estimate,
    /// LeRF − MoRF: higher, the map ranks the cells by what the reason rests on.
    pub gap: Estimate,
}

impl RoadFigures {
    /// The verdict's word and line on the attention's figures.
    pub fn verdict(&self) -> (&'static str, String) {
        let g = &self.gap;
        if let Some(short) = shortfall(g.count, MIN_ITEMS, "generated reasons") {
            return (CANNOT_JUDGE, format!("ROAD: too little evidence for a verdict ({short}). Cannot judge."));
        }
        let clear = g.ci95.is_some_and(|[lo, _]| lo > 0.0);
        let said = format!(
            "ROAD (removed cells filled by noisy linear imputation): removing the most attended cells leaves a reason a mean probability of {:.3}, removing the least attended {:.3}, a gap of {:.3} {} over {} reasons",
            self.morf.value,
            self.lerf.value,
            g.value,
            g.ci95.map_or("(no interval)".to_string(), |[lo, hi]| format!("[{lo:.3}–{hi:.3}]")),
            g.count
        );
        let (word, tail) = if clear && g.value >= GAP_BAR {
            ("faithful", "the attention ranks the frame by what the reasons rest on")
        } else if clear && g.value > PARTLY_GAP_BAR {
            ("partly faithful", "the attention ranks the frame by what the reasons rest on, in part")
        } else {
            ("not faithful", "the attention's ranking says little about what the reasons rest on")
        };
        (word, format!("{said}: {tail}."))
    }

    /// The figures as a line of text.
    pub fn table(&self) -> String {
        let curve = |c: &[f64]| c.iter().map(|v| format!("{v:.3}")).collect::<Vec<_>>().join(" ");
        format!(
            "ROAD over {} reasons, removed shares {:?}: MoRF {}, LeRF {}, gap {}\n",
            self.gap.count,
            self.fractions,
            curve(&self.morf_curve),
            curve(&self.lerf_curve),
            self.gap.text()
        )
    }
}

impl Serialize for RoadFigures {
    fn serialize<S: Serializer>(&self, s: S) -> std::result::Result<S::Ok, S::Error> {
        let mut m = s.serialize_map(None)?;
        m.serialize_entry("fractions", &self.fractions)?;
        m.serialize_entry("morf_curve", &self.morf_curve)?;
        m.serialize_entry("lerf_curve", &self.lerf_curve)?;
        put_estimate(&mut m, "morf", &self.morf)?;
        put_estimate(&mut m, "lerf", &self.lerf)?;
        put_estimate(&mut m, "gap", &self.gap)?;
        m.end()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::audit::tests::{labels_scored, shipped, two_frames};
    use crate::audit::{generated_reasons, GeneratedReason};
    use crate::data::reasons::ReasonSet;
    use crate::models::decode::score;

    /// Every ROAD figure of two frames recomputed from its definition on the demo model:
    /// each reason's cells ranked, removed by `imputed`, the sentence scored again; the
    /// curves, the means, the gap and its interval as the bootstrap of per-frame sums.
    /// Then the same maps reversed swap the orders, and uniform maps remove the same
    /// cells in both orders: no gap.
    #[test]
    fn every_road_figure_is_its_definition() {
        let (_, model, mut store) = shipped("demo.safetensors");
        let vocab = Vocabulary::new(ReasonSet::Six);
        let frames = two_frames();
        // The two frames' own labels: no lane on the left, and on frame 1 a solid line on
        // the right.
        let labels = [[false, true, false, false, false, false], [false, true, false, false, false, true]];
        let sentences = labels_scored(&model, &mut store, &frames, &labels);
        let reasons: Vec<Vec<GeneratedReason>> = sentences.iter().map(|s| generated_reasons(&vocab, s)).collect();
        let tally = |maps: &dyn Fn(&GeneratedReason) -> Vec<f32>, store: &mut ParamStore<f32>| {
            let owned: Vec<Vec<Vec<f32>>> = reasons.iter().map(|rs| rs.iter().map(maps).collect()).collect();
            let mut targets = Vec::new();
            for (k, rs) in reasons.iter().enumerate() {
                for (j, g) in rs.iter().enumerate() {
                    let (tokens, span, map) = (&sentences[k].tokens[..], g.span.clone(), &owned[k][j][..]);
                    targets.push(Target { frame: k, tokens, span, map, stream: 7 + 10 * k as u64 + j as u64 });
                }
            }
            let mut t = RoadTally::default();
            let means = t.run(&model, store, &vocab, &frames, &targets, 1, 3).unwrap();
            (t, means)
        };
        let (t, means) = tally(&|g| g.pooled.clone(), &mut store);
        // By hand: each target's frames, imputed and scored one at a time.
        let (h, w, len) = (128, 224, 3 * 128 * 224);
        let mut per_frame = [[0.0f64; 3]; 3];
        let mut at = 0;
        for (k, rs) in reasons.iter().enumerate() {
            for (j, g) in rs.iter().enumerate() {
                let mut p = [Vec::new(), Vec::new()];
                for (o, most_first) in [true, false].into_iter().enumerate() {
                    for (q, cells) in removals(&g.pooled, most_first).into_iter().enumerate() {
                        let seed =
                            (7 + 10 * k as u64 + j as u64) ^ ((o * 5 + q) as u64).wrapping_mul(0xA24B_AED4_963E_E407);
                        let removed = super::super::imputation::cell_pixels(&cells, (h, w), (4, 7));
                        let frame = super::super::imputation::imputed(
                            &frames.data[k * len..(k + 1) * len],
                            &removed,
                            (h, w),
                            seed,
                        );
                        let mut tape = crate::tape::Tape::inference(&mut store);
                        let x = tape.input(Tensor::from_vec([1, 3, h, w], frame));
                        let f = model.encoder.features(&mut tape, x, false);
                        let cfg = crate::describe::decode_config(&vocab, crate::models::Attend::Model);
                        let s = score(&model.decoder, &mut tape, f, &[sentences[k].tokens.clone()], &cfg).remove(0);
                        p[o].push(s.log_probs[g.span.clone()].iter().sum::<f64>().exp());
                    }
                }
                let mean = |v: &[f64]| v.iter().sum::<f64>() / 5.0;
                let (morf, lerf) = (mean(&p[0]), mean(&p[1]));
                assert!((means[at].0 - morf).abs() < 1e-5 && (means[at].1 - lerf).abs() < 1e-5, "target {at}");
                at += 1;
                let f = &mut per_frame[1 + k];
                (f[0], f[1], f[2]) = (f[0] + 1.0, f[1] + morf, f[2] + lerf);
            }
        }
        let boot = Bootstrap { resamples: 200, seed: 3 };
        let fig = t.figures(&boot);
        assert_eq!(fig.gap.count, at);
        let total = |c: usize| per_frame.iter().map(|f| f[c]).sum::<f64>() / at as f64;
        assert!((fig.morf.value - total(1)).abs() < 1e-5 && (fig.lerf.value - total(2)).abs() < 1e-5);
        assert!((fig.gap.value - (total(2) - total(1))).abs() < 1e-5);
        let column = |c: usize| per_frame.iter().map(|f| f[c]).collect::<Vec<f64>>();
        let gaps: Vec<f64> = per_frame.iter().map(|f| f[2] - f[1]).collect();
        let want = boot.ratio_ci95(&gaps, &column(0)).unwrap();
        let got = fig.gap.ci95.unwrap();
        assert!((got[0] - want[0]).abs() < 1e-5 && (got[1] - want[1]).abs() < 1e-5, "{got:?} against {want:?}");
        assert!(fig.gap.value > 0.0, "the demo model's attention: removing what it attends hurts more");
        // Reversed maps swap the orders; uniform maps have no order at all.
        let (reversed, _) = tally(&|g| g.pooled.iter().map(|v| -v).collect(), &mut store);
        let r = reversed.figures(&boot);
        assert!((r.gap.value + fig.gap.value).abs() < 0.05, "reversed: {} against {}", r.gap.value, fig.gap.value);
        let (flat, _) = tally(&|g| vec![1.0; g.pooled.len()], &mut store);
        let flat = flat.figures(&boot).gap.value;
        assert!(flat.abs() < 1e-3, "the same cells in both orders, only the noise drawn apart: {flat}");
    }

    #[test]
    fn the_orders_remove_the_most_and_the_least_relevant_cells_first() {
        let map = [0.1f32, 0.4, 0.0, 0.3, 0.2, 0.0, 0.0, 0.0, 0.0, 0.0];
        let morf = removals(&map, true);
        let lerf = removals(&map, false);
        assert_eq!(morf.iter().map(Vec::len).collect::<Vec<_>>(), [1, 3, 5, 7, 9]);
        assert_eq!(morf[1], [1, 3, 4]);
        // Least first: the six zeros (lowest cell first), then 0.1.
        assert_eq!(lerf[1], [2, 5, 6]);
        assert_eq!(lerf[3], [2, 5, 6, 7, 8, 9, 0]);
    }
}
