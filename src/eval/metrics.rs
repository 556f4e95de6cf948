//! The paper's Table 2 metrics: BLEU-4 over the generated sentences, and F1 scores of
//! the reasons and actions read from them.

use std::collections::HashMap;

/// n-gram counts of a token sequence.
fn ngrams(tokens: &[usize], n: usize) -> HashMap<&[usize], usize> {
    let mut counts = HashMap::new();
    if tokens.len() >= n {
        for g in tokens.windows(n) {
            *counts.entry(g).or_insert(0) += 1;
        }
    }
    counts
}

/// Clipped matches and candidate n-grams of one (candidate, reference) pair, n = 1..=4.
fn matches(candidate: &[usize], reference: &[usize]) -> [(usize, usize); 4] {
    let mut out = [(0, 0); 4];
    for n in 1..=4 {
        let (c, r) = (ngrams(candidate, n), ngrams(reference, n));
        let hit: usize = c.iter().map(|(g, &k)| k.min(*r.get(g).unwrap_or(&0))).sum();
        out[n - 1] = (hit, candidate.len().saturating_sub(n - 1));
    }
    out
}

fn brevity_penalty(candidate_len: usize, reference_len: usize) -> f64 {
    if candidate_len == 0 {
        0.0
    } else if candidate_len > reference_len {
        1.0
    } else {
        (1.0 - reference_len as f64 / candidate_len as f64).exp()
    }
}

/// Sentence-level BLEU-4 against one reference, with Chen & Cherry's (2014) smoothing
/// method 1: an n-gram precision with no match counts as ε / total (ε = 0.1) instead of 0.
/// Equal weights 1/4, brevity penalty as in corpus BLEU.
pub fn sentence_bleu(candidate: &[usize], reference: &[usize]) -> f64 {
    if candidate.is_empty() {
        return 0.0;
    }
    let m = matches(candidate, reference);
    let mut log_sum = 0.0;
    for &(hit, total) in &m {
        let p = if total == 0 {
            // Shorter than n: the precision is undefined; method 1 smooths it like a miss.
            0.1
        } else if hit == 0 {
            0.1 / total as f64
        } else {
            hit as f64 / total as f64
        };
        log_sum += 0.25 * p.ln();
    }
    brevity_penalty(candidate.len(), reference.len()) * log_sum.exp()
}

/// One pair's share of corpus BLEU: clipped matches and candidate n-grams for n = 1..=4
/// and the two lengths (corpus BLEU sums them over pairs, so resampling pairs resamples
/// these).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct BleuCounts {
    pub hits: [usize; 4],
    pub totals: [usize; 4],
    pub candidate_len: usize,
    pub reference_len: usize,
}

impl BleuCounts {
    /// The longest sentence a count may come from, in words: far above any decoder's
    /// limit, and low enough that corpus sums over any resampling cannot overflow.
    pub const MAX_WORDS: usize = 10_000;

    /// Whether these counts can come from a pair of sentences: each order's candidate
    /// n-grams are its length less n − 1, matches are at most those and the
    /// reference's, lengths at most [`Self::MAX_WORDS`] (found by fuzzing: counts read
    /// from an eval JSON near usize::MAX overflowed corpus BLEU's sums).
    pub fn check(&self) -> std::result::Result<(), String> {
        let (c, r) = (self.candidate_len, self.reference_len);
        if c > Self::MAX_WORDS || r > Self::MAX_WORDS {
            return Err(format!("sentence lengths {c} and {r}: over {} words", Self::MAX_WORDS));
        }
        for k in 0..4 {
            let (hits, total) = (self.hits[k], self.totals[k]);
            if total != c.saturating_sub(k) || hits > total || hits > r.saturating_sub(k) {
                return Err(format!(
                    "{}-gram counts {hits} of {total} do not fit sentences of {c} and {r} words",
                    k + 1
                ));
            }
        }
        Ok(())
    }
}

pub fn bleu_counts(candidate: &[usize], reference: &[usize]) -> BleuCounts {
    let m = matches(candidate, reference);
    BleuCounts {
        hits: m.map(|(h, _)| h),
        totals: m.map(|(_, t)| t),
        candidate_len: candidate.len(),
        reference_len: reference.len(),
    }
}

/// Corpus BLEU-4 (Papineni et al.): clipped matches and lengths summed over the corpus.
pub fn corpus_bleu(pairs: &[(Vec<usize>, Vec<usize>)]) -> f64 {
    let counts: Vec<BleuCounts> = pairs.iter().map(|(c, r)| bleu_counts(c, r)).collect();
    corpus_bleu_of(counts.iter().map(|c| (c, 1)))
}

/// Corpus BLEU-4 from pairs' counts, each taken `weight` times.
pub fn corpus_bleu_of<'a>(counts: impl Iterator<Item = (&'a BleuCounts, u32)>) -> f64 {
    let mut hits = [0usize; 4];
    let mut totals = [0usize; 4];
    let (mut c_len, mut r_len) = (0, 0);
    for (c, w) in counts {
        let w = w as usize;
        for n in 0..4 {
            hits[n] += w * c.hits[n];
            totals[n] += w * c.totals[n];
        }
        c_len += w * c.candidate_len;
        r_len += w * c.reference_len;
    }
    if hits.contains(&0) {
        return 0.0;
    }
    let log_sum: f64 = (0..4).map(|n| 0.25 * (hits[n] as f64 / totals[n] as f64).ln()).sum();
    brevity_penalty(c_len, r_len) * log_sum.exp()
}

/// F1 of one set of binary predictions against labels. With no positive in either,
/// nothing was there to find and nothing was claimed: F1 = 1.
pub fn f1(tp: usize, fp: usize, fn_: usize) -> f64 {
    if tp + fp + fn_ == 0 {
        1.0
    } else {
        2.0 * tp as f64 / (2 * tp + fp + fn_) as f64
    }
}

/// Confusion counts per class.
#[derive(Clone, Debug, Default, PartialEq, Eq, serde::Serialize)]
pub struct ClassCounts {
    pub tp: usize,
    pub fp: usize,
    #[serde(rename = "fn")]
    pub fn_: usize,
    pub support: usize,
}

/// The three F1 scores of the paper's Table 2 over multi-label predictions.
#[derive(Clone, Debug, PartialEq, serde::Serialize)]
pub struct F1Scores {
    /// Eq. 6: the mean over images of each image's F1 over its classes.
    pub f1: f64,
    /// Micro F1 over all (image, class) pairs.
    pub micro_f1: f64,
    /// Eq. 7: the mean over classes of each class's F1, over the classes with support
    /// (some true label) in these images; NaN (null in JSON) if none has. A class the
    /// images do not contain has no F1 to speak of: counting it as 1 (nothing to find,
    /// nothing claimed) or as 0 (scikit-learn's choice, with a warning) would move the mean
    /// by what the split happens to lack. Its false positives still count in F1 and micro F1.
    pub mf1: f64,
    /// How many classes mF1 is over.
    pub mf1_classes: usize,
    pub per_class: Vec<ClassCounts>,
    /// Bootstrap 95 % intervals over images (eval/intervals.rs), when computed.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub f1_ci95: Option<[f64; 2]>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub mf1_ci95: Option<[f64; 2]>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub micro_f1_ci95: Option<[f64; 2]>,
}

/// The paper's F1 (eq. 6) and mF1 (eq. 7) of predicted reasons against true ones, one
/// row of flags per image; with BLEU-4, Table 2 from predictions:
///
/// ```
/// use ria::data::reasons::{ReasonSet, Vocabulary};
/// use ria::eval::metrics::{corpus_bleu, f1_scores};
///
/// let vocab = Vocabulary::new(ReasonSet::Six);
/// // Two frames: the first right, the second with one reason missed.
/// let truth = vec![vec![true, false, false, false, true, false], vec![true, true, false, false, false, false]];
/// let predicted = vec![truth[0].clone(), vec![true, false, false, false, false, false]];
/// let f1 = f1_scores(&predicted, &truth);
/// assert!((f1.f1 - (1.0 + 2.0 / 3.0) / 2.0).abs() < 1e-12); // the second frame's F1 is 2/3
/// // BLEU-4 over the sentences the reasons spell, against the labels' sentences.
/// let pairs: Vec<_> = predicted.iter().zip(&truth).map(|(p, t)| (vocab.encode(p), vocab.encode(t))).collect();
/// let bleu = corpus_bleu(&pairs);
/// assert!(bleu > 0.5 && bleu < 1.0, "{bleu}");
/// ```
pub fn f1_scores(predicted: &[Vec<bool>], truth: &[Vec<bool>]) -> F1Scores {
    f1_scores_weighted(predicted, truth, &vec![1; truth.len()])
}

/// `f1_scores` with image i counted `weight[i]` times (a bootstrap resample).
pub fn f1_scores_weighted(predicted: &[Vec<bool>], truth: &[Vec<bool>], weight: &[u32]) -> F1Scores {
    let classes = truth.first().map_or(0, Vec::len);
    let mut per_class = vec![ClassCounts::default(); classes];
    let mut image_f1 = 0.0;
    let mut images = 0usize;
    for ((p, t), &w) in predicted.iter().zip(truth).zip(weight) {
        let w = w as usize;
        if w == 0 {
            continue;
        }
        images += w;
        let (mut tp, mut fp, mut fn_) = (0, 0, 0);
        for c in 0..classes {
            let k = &mut per_class[c];
            match (p[c], t[c]) {
                (true, true) => {
                    tp += 1;
                    k.tp += w;
                }
                (true, false) => {
                    fp += 1;
                    k.fp += w;
                }
                (false, true) => {
                    fn_ += 1;
                    k.fn_ += w;
                }
                _ => {}
            }
            k.support += w * t[c] as usize;
        }
        image_f1 += w as f64 * f1(tp, fp, fn_);
    }
    let n = images.max(1) as f64;
    let (tp, fp, fn_) = per_class.iter().fold((0, 0, 0), |a, k| (a.0 + k.tp, a.1 + k.fp, a.2 + k.fn_));
    let supported: Vec<&ClassCounts> = per_class.iter().filter(|k| k.support > 0).collect();
    let mf1 = if supported.is_empty() {
        f64::NAN
    } else {
        supported.iter().map(|k| f1(k.tp, k.fp, k.fn_)).sum::<f64>() / supported.len() as f64
    };
    F1Scores {
        f1: image_f1 / n,
        micro_f1: f1(tp, fp, fn_),
        mf1,
        mf1_classes: supported.len(),
        per_class,
        f1_ci95: None,
        mf1_ci95: None,
        micro_f1_ci95: None,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn identical_sentences_score_one_and_disjoint_ones_almost_zero() {
        let s = vec![4, 5, 6, 7, 8, 3, 9, 10, 6, 7];
        assert!((sentence_bleu(&s, &s) - 1.0).abs() < 1e-12);
        assert!((corpus_bleu(&[(s.clone(), s.clone())]) - 1.0).abs() < 1e-12);
        let other = vec![11, 12, 13, 14];
        // Every precision is smoothed: (0.1/4 · 0.1/3 · 0.1/2 · 0.1/1)^(1/4) with brevity (1 − 10/4).
        let expected = (1.0f64 - 10.0 / 4.0).exp() * (0.1 / 4.0 * 0.1 / 3.0 * 0.1 / 2.0 * 0.1f64).powf(0.25);
        assert!((sentence_bleu(&other, &s) - expected).abs() < 1e-12);
        assert_eq!(corpus_bleu(&[(other, s)]), 0.0);
    }

    #[test]
    fn bleu_of_a_partial_match_by_hand() {
        // candidate a b c d, reference a b c e: 1-grams 3/4, 2-grams 2/3, 3-grams 1/2, 4-grams 0/1 → ε/1.
        let (c, r) = (vec![1, 2, 3, 4], vec![1, 2, 3, 5]);
        let expected = (0.75f64 * (2.0 / 3.0) * 0.5 * 0.1).powf(0.25);
        assert!((sentence_bleu(&c, &r) - expected).abs() < 1e-12);
    }

    /// A candidate shorter than its reference pays the brevity penalty e^(1 − r/c): the
    /// candidate 1..6 of the reference 1..8 matches every n-gram it has (precisions 6/6,
    /// 5/5, 4/4, 3/3), so its BLEU is the penalty alone, e^(1 − 8/6) = 0.71653; and over
    /// a corpus the lengths are summed first: with a second pair of equal sentences of
    /// length 4, c = 10, r = 12, and the precisions (10/10, 8/8, 6/6, 4/4) give e^(1 − 12/10).
    #[test]
    fn a_short_candidate_pays_the_brevity_penalty() {
        let (c, r): (Vec<usize>, Vec<usize>) = ((1..=6).collect(), (1..=8).collect());
        let penalty = (1.0f64 - 8.0 / 6.0).exp();
        assert!((penalty - 0.716_531).abs() < 1e-6);
        assert!((sentence_bleu(&c, &r) - penalty).abs() < 1e-12);
        assert!((corpus_bleu(&[(c.clone(), r.clone())]) - penalty).abs() < 1e-12);
        let same = vec![9, 10, 11, 12];
        let corpus = corpus_bleu(&[(c, r), (same.clone(), same)]);
        assert!((corpus - (1.0f64 - 12.0 / 10.0).exp()).abs() < 1e-12, "{corpus}");
        // A longer candidate pays none: 1..8 against 1..6 has precisions 6/8, 5/7, 4/6, 3/5.
        let (long, short): (Vec<usize>, Vec<usize>) = ((1..=8).collect(), (1..=6).collect());
        let expected = (6.0f64 / 8.0 * 5.0 / 7.0 * 4.0 / 6.0 * 3.0 / 5.0).powf(0.25);
        assert!((corpus_bleu(&[(long, short)]) - expected).abs() < 1e-12);
    }

    #[test]
    fn f1_scores_follow_the_papers_equations() {
        let truth = vec![vec![true, false, true], vec![false, false, true]];
        let pred = vec![vec![true, true, false], vec![false, false, true]];
        let s = f1_scores(&pred, &truth);
        // Image 1: tp 1, fp 1, fn 1 → 0.5; image 2: tp 1 → 1.0. Eq. 6: 0.75.
        assert!((s.f1 - 0.75).abs() < 1e-12);
        // Micro: tp 2, fp 1, fn 1 → 4/6.
        assert!((s.micro_f1 - 2.0 / 3.0).abs() < 1e-12);
        // Classes: c0 tp 1 → 1; c2 tp 1 fn 1 → 2/3; c1 has no support (one false
        // positive, which F1 and micro F1 count): eq. 7 over c0 and c2, (1 + 2/3) / 2.
        assert!((s.mf1 - (1.0 + 2.0 / 3.0) / 2.0).abs() < 1e-12);
        assert_eq!(s.mf1_classes, 2);
    }

    #[test]
    fn counts_that_no_pair_of_sentences_gives_are_refused() {
        // a b c against a b d e: 1-grams 2 of 3, 2-grams 1 of 2, 3-grams 0 of 1, none of 4.
        let ok = bleu_counts(&[1, 2, 3], &[1, 2, 4, 5]);
        assert_eq!((ok.hits, ok.totals, ok.candidate_len, ok.reference_len), ([2, 1, 0, 0], [3, 2, 1, 0], 3, 4));
        assert_eq!(ok.check(), Ok(()));
        let bad = |c: BleuCounts| c.check().unwrap_err();
        assert_eq!(
            bad(BleuCounts { hits: [4, 1, 0, 0], ..ok }),
            "1-gram counts 4 of 3 do not fit sentences of 3 and 4 words"
        );
        assert!(bad(BleuCounts { totals: [3, 3, 1, 0], ..ok }).starts_with("2-gram counts 1 of 3"));
        assert!(bad(BleuCounts { totals: [3, 2, 1, 1], ..ok }).starts_with("4-gram counts 0 of 1"));
        // More matches than the reference has n-grams: a b c against a b (one 2-gram).
        let short_ref = bleu_counts(&[1, 2, 3], &[1, 2]);
        assert_eq!(short_ref.check(), Ok(()));
        assert!(bad(BleuCounts { hits: [2, 2, 0, 0], ..short_ref }).starts_with("2-gram counts 2 of 2"));
        assert!(bad(BleuCounts { hits: [3, 1, 0, 0], ..short_ref }).starts_with("1-gram counts 3 of 3"));
        let words = BleuCounts::MAX_WORDS;
        let long = |c: usize, r: usize| BleuCounts {
            hits: [0; 4],
            totals: [c, c - 1, c - 2, c - 3],
            candidate_len: c,
            reference_len: r,
        };
        assert_eq!(long(words, words).check(), Ok(()));
        assert_eq!(bad(long(words + 1, 5)), format!("sentence lengths {} and 5: over {words} words", words + 1));
        assert!(bad(long(5, words + 1)).starts_with("sentence lengths 5 and"));
    }

    #[test]
    fn a_weight_counts_a_pair_or_an_image_that_many_times() {
        let pairs = [(vec![1, 2, 3, 4], vec![1, 2, 3, 5]), (vec![6, 7, 8], vec![6, 7, 8, 9, 10])];
        let counts: Vec<BleuCounts> = pairs.iter().map(|(c, r)| bleu_counts(c, r)).collect();
        let twice = corpus_bleu(&[pairs[0].clone(), pairs[0].clone(), pairs[1].clone()]);
        assert_eq!(corpus_bleu_of(counts.iter().zip([2, 1])), twice);
        assert_eq!(corpus_bleu_of(counts.iter().zip([1, 0])), corpus_bleu(&pairs[..1]));
        // By hand, pairs 1 + 2: 1-grams (3 + 3)/(4 + 3), 2-grams (2 + 2)/(3 + 2), 3-grams
        // (1 + 1)/(2 + 1), 4-grams (0 + 0)/(1 + 0): no 4-gram matches, corpus BLEU 0.
        assert_eq!(corpus_bleu(&pairs), 0.0);
        // With pair 1 alone, (3/4 · 2/3 · 1/2 · 0/1): 0 as well; a pair that matches every
        // order: a b c d e against itself and pair 2 (c = 8, r = 10):
        // precisions 8/8, 6/6, 4/4 and 2/2 (pair 2 has no 4-gram), so the brevity penalty
        // alone, e^(1 − 10/8).
        let full = vec![1, 2, 3, 4, 5];
        let corpus = corpus_bleu(&[(full.clone(), full), pairs[1].clone()]);
        let expected = (1.0f64 - 10.0 / 8.0).exp();
        assert!((corpus - expected).abs() < 1e-12, "{corpus} ≠ {expected}");

        let truth = vec![vec![true, false], vec![false, true], vec![true, true]];
        let pred = vec![vec![true, true], vec![false, true], vec![false, false]];
        let repeated = f1_scores(
            &[pred[0].clone(), pred[0].clone(), pred[1].clone()],
            &[truth[0].clone(), truth[0].clone(), truth[1].clone()],
        );
        let weighted = f1_scores_weighted(&pred, &truth, &[2, 1, 0]);
        // Image 1 twice (F1 2/3), image 2 once (1): (2/3 + 2/3 + 1) / 3 = 7/9.
        assert!((weighted.f1 - 7.0 / 9.0).abs() < 1e-12);
        assert_eq!(weighted.per_class, repeated.per_class);
        assert_eq!((weighted.f1, weighted.micro_f1, weighted.mf1), (repeated.f1, repeated.micro_f1, repeated.mf1));
        // Class 0: tp 2 (image 1 twice), support 2; class 1: tp 1, fp 2, support 1.
        assert_eq!(weighted.per_class[0], ClassCounts { tp: 2, fp: 0, fn_: 0, support: 2 });
        assert_eq!(weighted.per_class[1], ClassCounts { tp: 1, fp: 2, fn_: 0, support: 1 });
        // mF1 (1 + 2/4) / 2; micro F1: tp 3, fp 2 → 6/8.
        assert!((weighted.mf1 - 0.75).abs() < 1e-12 && (weighted.micro_f1 - 0.75).abs() < 1e-12);
        // F1 with nothing to find and nothing claimed is 1; otherwise 2·tp / (2·tp + fp + fn).
        assert_eq!((f1(0, 0, 0), f1(0, 1, 0), f1(0, 0, 1), f1(1, 1, 2)), (1.0, 0.0, 0.0, 0.4));
        assert!(f1_scores(&[vec![false]], &[vec![false]]).mf1.is_nan(), "no class with support: no mF1");
    }
}
