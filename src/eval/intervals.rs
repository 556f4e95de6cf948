//! How far Table 2's figures can be trusted: bootstrap 95 % intervals over frames, and
//! paired comparisons of two evaluations of the same frames (eval/stats.rs has the
//! bootstrap).
//!
//! Every figure is recomputed from the frames' records (`Prediction`: each frame's
//! reasons, labels, actions, BLEU-4 and share of corpus BLEU), with frame i counted as
//! often as a resample draws it. A paired comparison resamples the frames once for both
//! evaluations, so what the two have in common (a hard frame is hard for both) cancels:
//! the interval of the difference is narrower than the two intervals side by side.

use super::evidence::{CANNOT_JUDGE, MIN_FRAMES};
use super::metrics::{corpus_bleu_of, f1_scores_weighted};
use super::report::{EvalReport, Prediction};
use super::stats::{percentile, Bootstrap};
use crate::error::{Error, Result};
use rayon::prelude::*;
use serde::Serialize;

/// The figures every evaluation has, in order (their JSON keys).
pub const FIGURES: [&str; 8] = [
    "bleu4",
    "corpus_bleu4",
    "reasons.f1",
    "reasons.mf1",
    "reasons.micro_f1",
    "actions.f1",
    "actions.mf1",
    "actions.micro_f1",
];

/// The eight figures of the frames, frame i counted `w[i]` times.
pub fn figures(frames: &[Prediction], w: &[u32]) -> [f64; 8] {
    let total: u32 = w.iter().sum();
    let bleu = frames.iter().zip(w).map(|(p, &k)| k as f64 * p.bleu4).sum::<f64>() / total.max(1) as f64;
    let corpus = corpus_bleu_of(frames.iter().zip(w).map(|(p, &k)| (&p.bleu_counts, k)));
    let column = |f: fn(&Prediction) -> &Vec<bool>| -> Vec<Vec<bool>> { frames.iter().map(|p| f(p).clone()).collect() };
    let reasons = f1_scores_weighted(&column(|p| &p.reasons), &column(|p| &p.truth), w);
    let actions = f1_scores_weighted(&column(|p| &p.actions), &column(|p| &p.true_actions), w);
    [bleu, corpus, reasons.f1, reasons.mf1, reasons.micro_f1, actions.f1, actions.mf1, actions.micro_f1]
}

/// Every figure's values over the bootstrap's resamples: [figure][resample].
fn resampled(frames: &[Prediction], b: &Bootstrap) -> Vec<Vec<f64>> {
    let runs: Vec<[f64; 8]> =
        (0..b.resamples).into_par_iter().map(|k| figures(frames, &b.weights(frames.len(), k))).collect();
    (0..8).map(|f| runs.iter().map(|r| r[f]).collect()).collect()
}

/// The 2.5th and 97.5th percentiles of the finite values.
fn interval(values: &[f64]) -> Option<[f64; 2]> {
    let mut v: Vec<f64> = values.iter().copied().filter(|x| x.is_finite()).collect();
    if v.is_empty() {
        return None;
    }
    v.sort_by(f64::total_cmp);
    Some([percentile(&v, 0.025), percentile(&v, 0.975)])
}

/// Sets every figure's interval in the report.
pub fn attach_intervals(report: &mut EvalReport, b: &Bootstrap) {
    if report.predictions.is_empty() || b.resamples == 0 {
        return;
    }
    let per = resampled(&report.predictions, b);
    let ci = |f: usize| interval(&per[f]);
    report.bleu4_ci95 = ci(0);
    report.corpus_bleu4_ci95 = ci(1);
    (report.reasons.f1_ci95, report.reasons.mf1_ci95, report.reasons.micro_f1_ci95) = (ci(2), ci(3), ci(4));
    (report.actions.f1_ci95, report.actions.mf1_ci95, report.actions.micro_f1_ci95) = (ci(5), ci(6), ci(7));
    if let Some(g) = report.grounding.as_mut() {
        g.attach_intervals(b);
    }
}

/// One figure of two evaluations of the same frames.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Difference {
    pub figure: &'static str,
    pub a: f64,
    pub b: f64,
    /// a − b on every frame, its 95 % interval over paired resamples, and the share of
    /// resamples in which a's figure is the higher.
    pub difference: f64,
    pub difference_ci95: Option<[f64; 2]>,
    pub a_higher_share: f64,
    /// "a is higher", "b is higher", "no difference shown" (the interval holds 0), or
    /// "cannot judge" (fewer frames than `evidence::MIN_FRAMES`).
    pub verdict: &'static str,
}

/// `other`'s frames in `reference`'s order, matched by file name: the same frames with
/// the same labels, or an error naming what differs.
fn aligned(reference: &[Prediction], other: &[Prediction]) -> Result<Vec<Prediction>> {
    let by_name: std::collections::HashMap<&str, &Prediction> =
        other.iter().map(|p| (p.file_name.as_str(), p)).collect();
    if reference.len() != other.len() || reference.iter().any(|p| !by_name.contains_key(p.file_name.as_str())) {
        let missing: Vec<&str> =
            reference.iter().map(|p| p.file_name.as_str()).filter(|f| !by_name.contains_key(f)).take(3).collect();
        return Err(Error::new(format!(
            "the two evaluations are not of the same frames ({} and {} frames; in the first only: {})",
            reference.len(),
            other.len(),
            if missing.is_empty() { "none".to_string() } else { missing.join(", ") }
        )));
    }
    reference
        .iter()
        .map(|p| {
            let q = by_name[p.file_name.as_str()];
            if p.truth != q.truth {
                return Err(Error::new(format!("{}: the two evaluations give it different labels", p.file_name)));
            }
            Ok(q.clone())
        })
        .collect()
}

/// Evaluations of the same frames by several models (a setting trained with several
/// seeds): every one in the first's frame order.
#[derive(Clone, Debug)]
pub struct Runs(Vec<Vec<Prediction>>);

impl Runs {
    pub fn new(runs: &[Vec<Prediction>]) -> Result<Runs> {
        let Some(first) = runs.first() else { return Err(Error::new("no evaluation to compare")) };
        Ok(Runs(runs.iter().map(|r| aligned(first, r)).collect::<Result<_>>()?))
    }

    fn frames(&self) -> usize {
        self.0[0].len()
    }

    /// The mean over the runs of each figure, frame i counted `w[i]` times in every run.
    pub fn mean_figures(&self, w: &[u32]) -> [f64; 8] {
        let mut sum = [0.0; 8];
        for run in &self.0 {
            for (s, v) in sum.iter_mut().zip(figures(run, w)) {
                *s += v;
            }
        }
        sum.map(|s| s / self.0.len() as f64)
    }

    /// Each figure's mean over the runs and its 95 % interval over frames (the frames
    /// resampled once for all runs: the uncertainty of the seed mean due to the test
    /// frames; the spread over seeds is the runs' own).
    pub fn seed_mean(&self, b: &Bootstrap) -> ([f64; 8], [Option<[f64; 2]>; 8]) {
        let point = self.mean_figures(&vec![1; self.frames()]);
        if b.resamples == 0 || self.frames() == 0 {
            return (point, [None; 8]);
        }
        let runs: Vec<[f64; 8]> =
            (0..b.resamples).into_par_iter().map(|k| self.mean_figures(&b.weights(self.frames(), k))).collect();
        (point, std::array::from_fn(|f| interval(&runs.iter().map(|r| r[f]).collect::<Vec<f64>>())))
    }
}

/// Every figure of `a` against `b`, the frames resampled together.
pub fn compare(a: &[Prediction], b: &[Prediction], boot: &Bootstrap) -> Result<Vec<Difference>> {
    compare_runs(&Runs::new(&[a.to_vec()])?, &Runs::new(&[b.to_vec()])?, boot)
}

/// Every figure's seed mean of `a` against `b`'s, on the same frames resampled together.
pub fn compare_runs(a: &Runs, b: &Runs, boot: &Bootstrap) -> Result<Vec<Difference>> {
    // b's runs in a's frame order.
    let b = Runs(b.0.iter().map(|r| aligned(&a.0[0], r)).collect::<Result<_>>()?);
    let ones = vec![1; a.frames()];
    let (fa, fb) = (a.mean_figures(&ones), b.mean_figures(&ones));
    let runs: Vec<([f64; 8], [f64; 8])> = (0..boot.resamples)
        .into_par_iter()
        .map(|k| {
            let w = boot.weights(a.frames(), k);
            (a.mean_figures(&w), b.mean_figures(&w))
        })
        .collect();
    Ok((0..8)
        .map(|f| {
            let diffs: Vec<f64> = runs.iter().map(|(x, y)| x[f] - y[f]).collect();
            let ci = interval(&diffs);
            let higher = runs.iter().filter(|(x, y)| x[f] > y[f]).count() as f64 / runs.len().max(1) as f64;
            let verdict = match ci {
                _ if a.frames() < MIN_FRAMES => CANNOT_JUDGE,
                Some([lo, _]) if lo > 0.0 => "a is higher",
                Some([_, hi]) if hi < 0.0 => "b is higher",
                _ => "no difference shown",
            };
            Difference {
                figure: FIGURES[f],
                a: fa[f],
                b: fb[f],
                difference: fa[f] - fb[f],
                difference_ci95: ci,
                a_higher_share: higher,
                verdict,
            }
        })
        .collect())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::eval::metrics::bleu_counts;

    fn frames(n: usize, wrong_every: usize) -> Vec<Prediction> {
        (0..n)
            .map(|i| {
                let truth = vec![i % 2 == 0, i % 3 == 0, true];
                let mut reasons = truth.clone();
                if wrong_every > 0 && i % wrong_every == 0 {
                    reasons[0] = !reasons[0];
                }
                let (c, r) =
                    (vec![1, 2, 3, 4, 5], if reasons == truth { vec![1, 2, 3, 4, 5] } else { vec![1, 2, 9, 4, 5] });
                Prediction {
                    file_name: format!("f{i}"),
                    sentence: String::new(),
                    actions: vec![reasons[0], reasons[2]],
                    true_actions: vec![truth[0], truth[2]],
                    reasons,
                    truth,
                    malformed: Vec::new(),
                    repeated: Vec::new(),
                    bleu4: crate::eval::metrics::sentence_bleu(&c, &r),
                    bleu_counts: bleu_counts(&c, &r),
                    warning: None,
                    decoded: Default::default(),
                }
            })
            .collect()
    }

    #[test]
    fn an_evaluation_compared_with_itself_differs_by_exactly_zero() {
        let a = frames(60, 4);
        for d in compare(&a, &a, &Bootstrap { resamples: 200, seed: 3 }).unwrap() {
            assert_eq!(d.difference, 0.0, "{}", d.figure);
            assert_eq!(d.difference_ci95, Some([0.0, 0.0]), "{}", d.figure);
            assert_eq!(d.a_higher_share, 0.0);
            assert_eq!(d.verdict, "no difference shown");
        }
    }

    #[test]
    fn a_better_model_is_said_to_be_better_only_where_the_interval_clears_zero() {
        let (good, bad) = (frames(400, 0), frames(400, 3));
        let diffs = compare(&good, &bad, &Bootstrap::default()).unwrap();
        let f1 = diffs.iter().find(|d| d.figure == "reasons.f1").unwrap();
        assert!(f1.difference > 0.0 && f1.verdict == "a is higher", "{f1:?}");
        // Every resample holds wrong frames of the second model and none of the first.
        assert_eq!(f1.a_higher_share, 1.0);
        // The reversed comparison says the opposite.
        let back = compare(&bad, &good, &Bootstrap::default()).unwrap();
        let back_f1 = back.iter().find(|d| d.figure == "reasons.f1").unwrap();
        assert_eq!((back_f1.verdict, back_f1.a_higher_share), ("b is higher", 0.0));
        // On 24 frames, whatever each verdict is, it is the interval's.
        for d in compare(&frames(24, 0), &frames(24, 3), &Bootstrap::default()).unwrap() {
            let clears = d.difference_ci95.is_some_and(|[lo, hi]| lo > 0.0 || hi < 0.0);
            assert_eq!(clears, d.verdict != "no difference shown", "{d:?}");
            assert!((0.0..=1.0).contains(&d.a_higher_share), "{d:?}");
        }
    }

    /// Below `evidence::MIN_FRAMES` frames no comparison is judged, however far apart
    /// the figures: on one frame every resample is that frame, and its "interval" is a point.
    #[test]
    fn too_few_frames_cannot_be_judged() {
        for n in [1, 18] {
            for d in compare(&frames(n, 0), &frames(n, 1), &Bootstrap::default()).unwrap() {
                assert_eq!(d.verdict, "cannot judge", "{n} frames: {d:?}");
            }
        }
        let diffs = compare(&frames(19, 0), &frames(19, 1), &Bootstrap::default()).unwrap();
        assert!(diffs.iter().any(|d| d.verdict == "a is higher"), "19 frames, every one of B's wrong: {diffs:?}");
    }

    #[test]
    fn intervals_hold_the_figure_and_are_the_same_on_any_thread_count() {
        let frames = frames(80, 5);
        let b = Bootstrap { resamples: 300, seed: 7 };
        let on = |threads| {
            let pool = rayon::ThreadPoolBuilder::new().num_threads(threads).build().unwrap();
            pool.install(|| resampled(&frames, &b))
        };
        let (one, three) = (on(1), on(3));
        assert_eq!(one, three);
        let point = figures(&frames, &vec![1; frames.len()]);
        for f in 0..8 {
            let [lo, hi] = interval(&one[f]).unwrap();
            assert!(lo <= point[f] + 1e-12 && point[f] <= hi + 1e-12, "{}: {} outside {lo}–{hi}", FIGURES[f], point[f]);
        }
    }

    #[test]
    fn frames_that_differ_are_refused_by_name() {
        let (a, mut b) = (frames(5, 0), frames(5, 0));
        b[2].file_name = "other".into();
        let err = compare(&a, &b, &Bootstrap::default()).unwrap_err().to_string();
        assert!(err.contains("not of the same frames") && err.contains("f2"), "{err}");
        // One frame more in the second: its names cover the first's, but it is refused.
        let longer = frames(6, 0);
        let err = compare(&a, &longer, &Bootstrap::default()).unwrap_err().to_string();
        assert!(err.contains("(5 and 6 frames; in the first only: none)"), "{err}");
        // The same names with other labels.
        let mut relabelled = frames(5, 0);
        relabelled[3].truth[1] = !relabelled[3].truth[1];
        let err = compare(&a, &relabelled, &Bootstrap::default()).unwrap_err().to_string();
        assert_eq!(err, "f3: the two evaluations give it different labels");
    }

    #[test]
    fn a_frame_drawn_k_times_counts_as_k_copies_of_it() {
        let all = frames(6, 2);
        let w = [3, 0, 1, 2, 0, 1];
        let copies: Vec<Prediction> =
            all.iter().zip(w).flat_map(|(p, k)| std::iter::repeat_n(p.clone(), k as usize)).collect();
        let (weighted, repeated) = (figures(&all, &w), figures(&copies, &vec![1; copies.len()]));
        for f in 0..8 {
            assert!((weighted[f] - repeated[f]).abs() < 1e-12, "{}: {} ≠ {}", FIGURES[f], weighted[f], repeated[f]);
        }
        // BLEU-4 is the frames' mean: frames 0, 2 and 4 (wrong) score the partial match,
        // the others 1; drawn 3, 1 and 0 times of 7: (4 · bleu + 3) / 7.
        let partial = all[0].bleu4;
        assert!(partial < 1.0 && all[1].bleu4 == 1.0);
        assert!((weighted[0] - (4.0 * partial + 3.0) / 7.0).abs() < 1e-12);
        // Two runs' mean figures are the mean of each run's.
        let other = frames(6, 3);
        let runs = Runs::new(&[all.clone(), other.clone()]).unwrap();
        let (a, b, mean) = (figures(&all, &w), figures(&other, &w), runs.mean_figures(&w));
        for f in 0..8 {
            assert!((mean[f] - (a[f] + b[f]) / 2.0).abs() < 1e-12, "{}", FIGURES[f]);
        }
        assert_eq!(runs.seed_mean(&Bootstrap { resamples: 0, seed: 1 }).1, [None; 8], "no resamples: no interval");
    }

    #[test]
    fn a_seed_mean_lies_between_its_runs_and_its_interval_holds_it() {
        let (good, bad) = (frames(200, 0), frames(200, 3));
        // The second run lists its frames in another order: they are matched by name.
        let mut shuffled = bad.clone();
        shuffled.reverse();
        let runs = Runs::new(&[good.clone(), shuffled]).unwrap();
        let b = Bootstrap { resamples: 300, seed: 1 };
        let (mean, ci) = runs.seed_mean(&b);
        let ones = vec![1; 200];
        let (g, w) = (figures(&good, &ones), figures(&bad, &ones));
        for f in 0..8 {
            assert!((mean[f] - (g[f] + w[f]) / 2.0).abs() < 1e-12, "{}", FIGURES[f]);
            let [lo, hi] = ci[f].unwrap();
            assert!(lo <= mean[f] + 1e-12 && mean[f] <= hi + 1e-12, "{}", FIGURES[f]);
        }
        // Two seeds of a setting against themselves: exactly zero.
        for d in compare_runs(&runs, &runs, &b).unwrap() {
            assert_eq!((d.difference, d.difference_ci95), (0.0, Some([0.0, 0.0])), "{}", d.figure);
        }
        assert!(Runs::new(&[]).is_err());
    }

    #[test]
    fn every_figure_of_a_report_gets_its_interval() {
        let (_, mut r) = crate::eval::report::tests::three_frames();
        attach_intervals(&mut r, &Bootstrap { resamples: 0, seed: 1 });
        assert_eq!((r.bleu4_ci95, r.reasons.f1_ci95), (None, None), "no resamples: no interval");
        let b = Bootstrap { resamples: 400, seed: 3 };
        attach_intervals(&mut r, &b);
        let per = resampled(&r.predictions, &b);
        let got = [
            r.bleu4_ci95,
            r.corpus_bleu4_ci95,
            r.reasons.f1_ci95,
            r.reasons.mf1_ci95,
            r.reasons.micro_f1_ci95,
            r.actions.f1_ci95,
            r.actions.mf1_ci95,
            r.actions.micro_f1_ci95,
        ];
        for f in 0..8 {
            assert_eq!(got[f], interval(&per[f]), "{}", FIGURES[f]);
            let [lo, hi] = got[f].unwrap();
            assert!(lo < hi, "{}: three different frames give a spread, {lo}–{hi}", FIGURES[f]);
        }
        // Frame 0 scores 1 on reasons F1, frame 2 scores 0: the interval lies between
        // and holds the figure, 5/9.
        let [lo, hi] = r.reasons.f1_ci95.unwrap();
        assert!((0.0..=5.0 / 9.0).contains(&lo) && (5.0 / 9.0..=1.0).contains(&hi), "{lo}–{hi}");
        let mut empty = r.clone();
        empty.predictions.clear();
        empty.bleu4_ci95 = None;
        attach_intervals(&mut empty, &b);
        assert_eq!(empty.bleu4_ci95, None, "no frames: no interval");
    }
}
