//! Blind baselines: what Table 2's figures are for predictors that never look at the
//! image, from the label files alone. Each predicts a reason set per frame; its actions
//! follow by the same fixed rule as the model's, and its sentence is the label sentence
//! of that set, so every figure is computed as `ria eval` computes the model's.
//!
//! - **all true**: every reason for every frame;
//! - **best constant**: the one reason set with the highest reasons F1 (eq. 6) on the
//!   training split, applied to every frame (all 2⁶ sets tried for the six reasons, ties
//!   going to the lowest bit pattern; for the 21, greedy forward selection: add the reason
//!   that raises F1 most while one does, the lowest-numbered on a tie);
//! - **train mode**: the training split's most frequent reason set (ties: the set with
//!   the lowest bit pattern, reason k as bit k);
//! - **prior sampling**: each reason drawn on its own with its training frequency;
//!   the figures are means over `draws` seeded draws of every frame's prediction (their
//!   spread over draws is reported beside them).

use super::metrics::{f1_scores, sentence_bleu, F1Scores};
use crate::data::reasons::{ReasonSet, Vocabulary};
use crate::rng::Rng;
use serde::Serialize;

/// One baseline's figures, in the eval JSON's shape.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct BaselineFigures {
    pub images: usize,
    pub bleu4: f64,
    pub reasons: BaselineScores,
    pub actions: BaselineScores,
    /// Prior sampling: the draws averaged and each figure's standard deviation over them.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub draws: Option<usize>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub std_over_draws: Option<[f64; 5]>,
}

#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct BaselineScores {
    pub f1: f64,
    pub mf1: f64,
    /// The constant reason set's phrases (the constant baselines).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub set: Option<Vec<String>>,
}

/// Every baseline, in report order.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Baselines {
    pub all_true: BaselineFigures,
    pub best_constant: BaselineFigures,
    pub train_mode: BaselineFigures,
    pub prior_sampling: BaselineFigures,
}

impl Baselines {
    pub fn rows(&self) -> [(&'static str, &BaselineFigures); 4] {
        [
            ("all true", &self.all_true),
            ("best constant", &self.best_constant),
            ("train mode", &self.train_mode),
            ("prior sampling", &self.prior_sampling),
        ]
    }

    /// The best baseline value of each of the five figures (BLEU-4, reasons F1 and mF1,
    /// actions F1 and mF1): what a model's figure is to be read against.
    pub fn best(&self) -> [f64; 5] {
        let mut best = [f64::NEG_INFINITY; 5];
        for (_, b) in self.rows() {
            for (k, v) in b.five().into_iter().enumerate() {
                if v > best[k] {
                    best[k] = v;
                }
            }
        }
        best
    }

    /// The rows as a text table, each figure beside the column names of the eval table.
    pub fn table(&self) -> String {
        let show = |v: f64| if v.is_finite() { format!("{v:.3}") } else { "–".into() };
        let mut s = String::new();
        for (name, b) in self.rows() {
            let f = b.five();
            s += &format!(
                "{:<16} {:>8} {:>8} {:>8} {:>8} {:>8}",
                name,
                show(f[0]),
                show(f[1]),
                show(f[2]),
                show(f[3]),
                show(f[4])
            );
            if let Some(set) = &b.reasons.set {
                s += &format!("   {{{}}}", set.join(", "));
            }
            if let Some(n) = b.draws {
                s += &format!("   (mean of {n} draws)");
            }
            s += "\n";
        }
        s
    }
}

impl BaselineFigures {
    /// BLEU-4, reasons F1, reasons mF1, actions F1, actions mF1.
    pub fn five(&self) -> [f64; 5] {
        [self.bleu4, self.reasons.f1, self.reasons.mf1, self.actions.f1, self.actions.mf1]
    }
}

/// The label sentence's tokens as BLEU compares them (special tokens but `<;>` dropped).
fn sentence(vocab: &Vocabulary, reasons: &[bool]) -> Vec<usize> {
    vocab.encode(reasons).into_iter().filter(|&t| t != vocab.sos() && t != vocab.eos() && t != vocab.null()).collect()
}

/// The figures of per-frame predictions against the truth.
fn figures(vocab: &Vocabulary, predicted: &[Vec<bool>], truth: &[Vec<bool>], set: Option<&[bool]>) -> BaselineFigures {
    let bleu4 =
        predicted.iter().zip(truth).map(|(p, t)| sentence_bleu(&sentence(vocab, p), &sentence(vocab, t))).sum::<f64>()
            / truth.len().max(1) as f64;
    let actions = |r: &[Vec<bool>]| -> Vec<Vec<bool>> { r.iter().map(|x| vocab.set.actions(x)).collect() };
    let (reasons, acts): (F1Scores, F1Scores) =
        (f1_scores(predicted, truth), f1_scores(&actions(predicted), &actions(truth)));
    let phrases =
        |s: &[bool]| vocab.set.phrases().iter().zip(s).filter(|(_, &on)| on).map(|(p, _)| p.to_string()).collect();
    BaselineFigures {
        images: truth.len(),
        bleu4,
        reasons: BaselineScores { f1: reasons.f1, mf1: reasons.mf1, set: set.map(phrases) },
        actions: BaselineScores { f1: acts.f1, mf1: acts.mf1, set: None },
        draws: None,
        std_over_draws: None,
    }
}

/// Reasons F1 (eq. 6) of one constant set on every frame.
fn constant_f1(set: &[bool], truth: &[Vec<bool>]) -> f64 {
    f1_scores(&vec![set.to_vec(); truth.len()], truth).f1
}

/// The constant set with the best reasons F1 on `train`.
fn best_constant(train: &[Vec<bool>], reasons: usize) -> Vec<bool> {
    if reasons <= 12 {
        return (0..1usize << reasons)
            .map(|bits| (0..reasons).map(|k| bits >> k & 1 == 1).collect::<Vec<bool>>())
            .map(|s| (constant_f1(&s, train), s))
            .fold((f64::NEG_INFINITY, Vec::new()), |best, c| if c.0 > best.0 { c } else { best })
            .1;
    }
    let mut set = vec![false; reasons];
    let mut score = constant_f1(&set, train);
    loop {
        let trial = (0..reasons)
            .filter(|&k| !set[k])
            .map(|k| {
                let mut s = set.clone();
                s[k] = true;
                (constant_f1(&s, train), s)
            })
            .fold((f64::NEG_INFINITY, Vec::new()), |best, c| if c.0 > best.0 { c } else { best });
        if trial.0 <= score {
            return set;
        }
        (score, set) = trial;
    }
}

/// The most frequent set (ties: the lowest bit pattern).
fn mode(train: &[Vec<bool>]) -> Vec<bool> {
    let mut counts: std::collections::BTreeMap<Vec<bool>, usize> = std::collections::BTreeMap::new();
    for t in train {
        *counts.entry(t.clone()).or_insert(0) += 1;
    }
    let key = |s: &Vec<bool>| s.iter().enumerate().map(|(k, &b)| (b as u64) << k).sum::<u64>();
    counts.into_iter().max_by(|a, b| a.1.cmp(&b.1).then(key(&b.0).cmp(&key(&a.0)))).map(|(s, _)| s).unwrap_or_default()
}

/// Each figure's mean over the draws and its sample standard deviation (n − 1; 0 for
/// one draw).
fn mean_and_std(runs: &[[f64; 5]]) -> ([f64; 5], [f64; 5]) {
    let mean: [f64; 5] = std::array::from_fn(|k| runs.iter().map(|r| r[k]).sum::<f64>() / runs.len() as f64);
    let std = std::array::from_fn(|k| {
        (runs.iter().map(|r| (r[k] - mean[k]).powi(2)).sum::<f64>() / (runs.len().max(2) - 1) as f64).sqrt()
    });
    (mean, std)
}

/// Every baseline of the evaluated frames' labels `truth`, chosen on `train`'s.
pub fn baselines(set: ReasonSet, train: &[Vec<bool>], truth: &[Vec<bool>], draws: usize, seed: u64) -> Baselines {
    let vocab = Vocabulary::new(set);
    let reasons = set.phrases().len();
    let constant = |s: &[bool]| figures(&vocab, &vec![s.to_vec(); truth.len()], truth, Some(s));
    let all = vec![true; reasons];
    let best = best_constant(train, reasons);
    let frequent = mode(train);
    let prior: Vec<f64> =
        (0..reasons).map(|k| train.iter().filter(|t| t[k]).count() as f64 / train.len().max(1) as f64).collect();
    let runs: Vec<[f64; 5]> = (0..draws.max(1))
        .map(|d| {
            let mut rng =
                Rng::new(ria_kernels::dropout::splitmix64(seed ^ (d as u64 + 1).wrapping_mul(0x9E37_79B9_7F4A_7C15)));
            let predicted: Vec<Vec<bool>> =
                truth.iter().map(|_| prior.iter().map(|&p| rng.next_f64() < p).collect()).collect();
            figures(&vocab, &predicted, truth, None).five()
        })
        .collect();
    let (mean, std) = mean_and_std(&runs);
    let prior_sampling = BaselineFigures {
        images: truth.len(),
        bleu4: mean[0],
        reasons: BaselineScores { f1: mean[1], mf1: mean[2], set: None },
        actions: BaselineScores { f1: mean[3], mf1: mean[4], set: None },
        draws: Some(runs.len()),
        std_over_draws: Some(std),
    };
    Baselines {
        all_true: constant(&all),
        best_constant: constant(&best),
        train_mode: constant(&frequent),
        prior_sampling,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn set(bits: &[usize]) -> Vec<bool> {
        (0..6).map(|k| bits.contains(&k)).collect()
    }

    /// Four frames worked by hand.
    #[test]
    fn the_baselines_of_a_small_label_set_are_the_figures_worked_by_hand() {
        // Training: {1, 4} three times, {0} once. Evaluated: {1, 4}, {1}, {0, 5}, {4}.
        let train = vec![set(&[1, 4]), set(&[1, 4]), set(&[1, 4]), set(&[0])];
        let truth = vec![set(&[1, 4]), set(&[1]), set(&[0, 5]), set(&[4])];
        let b = baselines(ReasonSet::Six, &train, &truth, 50, 1);
        // All true: per frame F1 = 2·tp / (2·tp + fp + fn): 2·2/(4+4) = 0.5, 2/(2+5) = 2/7,
        // 4/(4+4) = 0.5, 2/7. Mean (1 + 4/7) / 4 = 11/28.
        assert!((b.all_true.reasons.f1 - 11.0 / 28.0).abs() < 1e-12);
        // Its classes: 0, 1, 4 and 5 have support: F1 = 2·tp/(2·tp + fp) with tp the support
        // and fp the rest: c0 2/(2+3) = 0.4, c1 4/(4+2) = 2/3, c4 2/3, c5 0.4; c2 and c3 have
        // no support and are left out: mF1 = (0.4 + 2/3 + 2/3 + 0.4) / 4 = 8/15.
        assert!((b.all_true.reasons.mf1 - 8.0 / 15.0).abs() < 1e-12);
        // The training mode and the best constant are both {1, 4} (F1 on train: 0.75 for
        // {1, 4}; {1, 4} beats every other set there). On the evaluated frames: 1, 2/3,
        // 0, 2/3: mean 7/12.
        assert_eq!(
            b.train_mode.reasons.set.as_deref(),
            Some(&["no lane on the left".to_string(), "no lane on the right".to_string()][..])
        );
        assert_eq!(b.best_constant.reasons.set, b.train_mode.reasons.set);
        assert!((b.best_constant.reasons.f1 - 7.0 / 12.0).abs() < 1e-12);
        // Actions of {1, 4}: cannot turn left and right, always. True actions: both, left,
        // both (0 left, 5 right), right: per frame F1 1, 2/3, 1, 2/3 → 5/6.
        assert!((b.best_constant.actions.f1 - 5.0 / 6.0).abs() < 1e-12);
        // The sentence of {1, 4} against the frame's own: identical for frame 1.
        assert!(b.best_constant.bleu4 > 0.25 && b.best_constant.bleu4 < 1.0);
        // Prior sampling: frequencies 1/4 for reason 0, 3/4 for 1 and 4, 0 for 2, 3, 5, so
        // reasons 2, 3 and 5 are never drawn; its mean F1 lies between the worst and best
        // constants' and it says how many draws it averages.
        assert_eq!(b.prior_sampling.draws, Some(50));
        assert!(b.prior_sampling.reasons.f1 > 0.2 && b.prior_sampling.reasons.f1 < 7.0 / 12.0 + 0.05);
    }

    #[test]
    fn greedy_selection_finds_the_best_constant_of_many_reasons() {
        // With 21 reasons: reasons 7 and 15 true in most frames, others rare.
        let mut train = Vec::new();
        for i in 0..40 {
            let mut t = vec![false; 21];
            t[7] = i % 10 != 0;
            t[15] = i % 4 != 0;
            t[i % 21] |= i % 7 == 0;
            train.push(t);
        }
        let best = best_constant(&train, 21);
        assert!(best[7] && best[15], "{best:?}");
        assert_eq!(best.iter().filter(|&&b| b).count(), 2);

        // Frames {}, {0}, {2}, {1}, {4}, {3, 5}, {3, 4}: from {} (F1 1/7), adding 4 scores
        // best (0.238), then 3 (0.310); then 0, 1 and 2 each give 0.314, a tie that goes to
        // the lowest index, 0; then no reason raises it ({0, 1, 3, 4} ties: stop).
        let frames: Vec<Vec<bool>> = [&[][..], &[0], &[2], &[1], &[4], &[3, 5], &[3, 4]]
            .iter()
            .map(|t| (0..21).map(|k| t.contains(&k)).collect())
            .collect();
        let chosen: Vec<usize> = (0..21).filter(|&k| best_constant(&frames, 21)[k]).collect();
        assert_eq!(chosen, vec![0, 3, 4]);
    }

    #[test]
    fn the_best_of_each_figure_and_the_table_show_every_baseline() {
        let train = vec![set(&[1, 4]), set(&[1, 4]), set(&[1, 4]), set(&[0])];
        let truth = vec![set(&[1, 4]), set(&[1]), set(&[0, 5]), set(&[4])];
        let mut b = baselines(ReasonSet::Six, &train, &truth, 50, 1);
        // Reasons F1: all true 11/28, the two constants 7/12, prior sampling below: 7/12.
        assert!((b.best()[1] - 7.0 / 12.0).abs() < 1e-12);
        assert_eq!(b.best()[1], b.best_constant.reasons.f1);
        // Every figure's best is its highest row, whichever row that is.
        for k in 0..5 {
            let max = b.rows().iter().map(|(_, r)| r.five()[k]).fold(f64::NEG_INFINITY, f64::max);
            assert_eq!(b.best()[k], max, "figure {k}");
        }
        // A figure a baseline cannot give (NaN) is never the best.
        b.all_true.bleu4 = f64::NAN;
        b.best_constant.bleu4 = 0.1;
        b.train_mode.bleu4 = 0.3;
        b.prior_sampling.bleu4 = 0.2;
        assert_eq!(b.best()[0], 0.3);

        let table = b.table();
        let lines: Vec<&str> = table.lines().collect();
        assert_eq!(lines.len(), 4);
        assert!(lines[0].starts_with("all true") && lines[0].contains("–"), "{table}");
        assert!(lines[1].starts_with("best constant") && lines[1].contains("0.583"), "{table}");
        assert!(lines[1].ends_with("{no lane on the left, no lane on the right}"), "{table}");
        assert!(lines[2].starts_with("train mode") && lines[2].contains("0.300"), "{table}");
        assert!(lines[3].starts_with("prior sampling") && lines[3].ends_with("(mean of 50 draws)"), "{table}");
    }

    #[test]
    fn six_reasons_are_searched_exhaustively_where_greedy_selection_stops_short() {
        // Training frames {0}, {} and {2, 4, 5}. The empty set scores (0 + 1 + 0) / 3 = 1/3
        // (a frame with no reason, predicted none, has F1 1), and no single reason raises
        // that: {0} gives (1 + 0 + 0) / 3, {2} (0 + 0 + 2/4) / 3. Greedy selection stops at {}.
        // All 64 sets: {0, 2, 4, 5} gives (2/5 + 0 + 6/7) / 3 = 0.419, the best.
        let train = vec![set(&[0]), set(&[]), set(&[2, 4, 5])];
        assert_eq!(best_constant(&train, 6), set(&[0, 2, 4, 5]));
        assert!((constant_f1(&set(&[0, 2, 4, 5]), &train) - (0.4 + 6.0 / 7.0) / 3.0).abs() < 1e-12);
        assert!((constant_f1(&set(&[]), &train) - 1.0 / 3.0).abs() < 1e-12);
        // A tie: on {4, 5} and {1, 4, 5}, both sets score (1 + 4/5) / 2 = 0.9; the lower bit
        // pattern (48 against 50) is chosen.
        let tied = vec![set(&[4, 5]), set(&[1, 4, 5])];
        assert_eq!(constant_f1(&set(&[4, 5]), &tied), constant_f1(&set(&[1, 4, 5]), &tied));
        assert_eq!(best_constant(&tied, 6), set(&[4, 5]));
    }

    #[test]
    fn the_mode_breaks_ties_by_the_lowest_bit_pattern() {
        // {1} and {0} twice each: bit patterns 2 and 1, so {0}.
        assert_eq!(mode(&[set(&[1]), set(&[0]), set(&[0]), set(&[1])]), set(&[0]));
        // {2} (pattern 4) and {0, 1} (pattern 3), once each: {0, 1}; three {5}: {5}.
        assert_eq!(mode(&[set(&[2]), set(&[0, 1])]), set(&[0, 1]));
        assert_eq!(mode(&[set(&[2]), set(&[5]), set(&[5]), set(&[0, 1]), set(&[5])]), set(&[5]));
        assert_eq!(mode(&[]), Vec::<bool>::new());
    }

    #[test]
    fn draws_are_summarized_by_their_mean_and_sample_deviation() {
        // Figure 0 over three draws: 1, 2, 6: mean 3, Σ d² = 4 + 1 + 9 = 14, s = √(14/2).
        let runs = [[1.0, 0.5, 0.0, 0.0, 0.0], [2.0, 0.5, 0.0, 0.0, 0.0], [6.0, 0.5, 0.0, 0.0, 0.0]];
        let (mean, std) = mean_and_std(&runs);
        assert_eq!(mean, [3.0, 0.5, 0.0, 0.0, 0.0]);
        assert!((std[0] - 7f64.sqrt()).abs() < 1e-12 && std[1] == 0.0, "{std:?}");
        // One draw: its figures, no spread.
        assert_eq!(mean_and_std(&runs[..1]), (runs[0], [0.0; 5]));
        // The baselines report it: two draws of a split whose prior is neither 0 nor 1 differ.
        let train = vec![set(&[0]), set(&[1]), set(&[0, 1]), set(&[])];
        let truth: Vec<Vec<bool>> = (0..20).map(|i| set(&[i % 3, 3 + i % 2])).collect();
        let b = baselines(ReasonSet::Six, &train, &truth, 2, 9).prior_sampling;
        assert!(b.std_over_draws.unwrap()[1] > 0.0, "{b:?}");
        assert_eq!(baselines(ReasonSet::Six, &train, &truth, 1, 9).prior_sampling.std_over_draws, Some([0.0; 5]));
        // Frequencies of 1 draw every reason: prior sampling is "all true", exactly; of 1
        // and 0 (reasons 0–2 always, 3–5 never), the constant {0, 1, 2}.
        let every = baselines(ReasonSet::Six, &vec![set(&[0, 1, 2, 3, 4, 5]); 3], &truth, 5, 9);
        assert_eq!(every.prior_sampling.five(), every.all_true.five());
        let left = baselines(ReasonSet::Six, &vec![set(&[0, 1, 2]); 4], &truth, 5, 9);
        assert_eq!(left.prior_sampling.five(), left.train_mode.five());
        assert_eq!(left.train_mode.reasons.set.as_ref().map(Vec::len), Some(3));
    }
}
