//! The report's decoding figures, verdict and table from tallies made by hand.

use super::*;
use crate::data::reasons::ReasonSet;

fn vocab() -> Vocabulary {
    Vocabulary::new(ReasonSet::Six)
}

fn names() -> Vec<String> {
    ReasonSet::Six.phrases().iter().map(|s| s.to_string()).collect()
}

/// The sentence stating `reasons`, every word at log p = `lp`.
fn sentence(reasons: &[bool], lp: f64) -> Sentence {
    let v = vocab();
    let t = v.encode(reasons);
    let tokens = t[1..=t.iter().position(|&x| x == v.eos()).unwrap()].to_vec();
    let n = tokens.len();
    Sentence { tokens, log_probs: vec![lp; n], attention: vec![vec![1.0 / 6.0; 6]; n] }
}

fn explained(reasons: &[bool]) -> Explanation {
    Explanation::new(&vocab(), sentence(reasons, -0.1))
}

const A: [bool; 6] = [true, false, false, false, false, true];
const B: [bool; 6] = [false, true, false, false, false, false];
const NONE: [bool; 6] = [false; 6];

/// Two frames decoded right by the model; an intervention that decodes no reason and
/// lowers every word of the model's sentences from log p −0.1 to −0.5.
fn assembled(pixel: &PixelTally) -> AuditReport {
    let v = vocab();
    let mut base = DecodingTally::new(6);
    let mut lost = DecodingTally::new(6);
    for truth in [A, B] {
        base.add(&explained(&truth), &truth, None, &v);
        lost.add(&explained(&NONE), &truth, Some((&sentence(&truth, -0.1), &sentence(&truth, -0.5))), &v);
    }
    let decoding = [lost.clone(), lost.clone(), lost];
    let parts = Parts {
        grounding: None,
        decoding: &decoding,
        pixel,
        bootstrap: &Bootstrap { resamples: 0, seed: 1 },
        counterfactual: None,
        counterfactual_not_available: None,
        methods: None,
        sanity: None,
        robustness: None,
        road: None,
    };
    AuditReport::assemble(&names(), 2, &base, parts, Vec::new())
}

#[test]
fn each_interventions_figures_are_its_f1_and_mean_log_p_drop() {
    let pixel = PixelTally::new(6, 6, 3, 0.5);
    let r = assembled(&pixel);
    assert_eq!((r.images, r.reasons_f1, r.generated_reasons), (2, 1.0, 0));
    let u = &r.interventions.uniform;
    assert_eq!((u.reasons_f1, u.f1_drop), (0.0, 1.0));
    // Three reasons scored again; each word fell by 0.4.
    let words = |r: usize| {
        vocab()
            .reason_spans(&sentence(&A, 0.0).tokens)
            .into_iter()
            .chain(vocab().reason_spans(&sentence(&B, 0.0).tokens))
            .filter(|(k, _)| *k == r)
            .map(|(_, s)| s.len())
            .sum::<usize>()
    };
    assert_eq!(u.count, 3);
    let total = 0.4 * (words(0) + words(1) + words(5)) as f64;
    assert!((u.log_prob_drop - total / 3.0).abs() < 1e-12, "{} against {}", u.log_prob_drop, total / 3.0);
    assert_eq!(u.per_reason[5].1.count, 1);
    assert!((u.per_reason[5].1.log_prob_drop - 0.4 * words(5) as f64).abs() < 1e-12);
    assert_eq!(u.per_reason[2].1, LogProbDrop { count: 0, log_prob_drop: 0.0 });
    assert_eq!(u.f1_drop_ci95, None);
    let ci = lost_ci();
    assert_eq!(ci, Some([1.0, 1.0]), "every resample loses all of F1");
}

/// The F1 drop's interval: the two tallies' frames resampled together.
fn lost_ci() -> Option<[f64; 2]> {
    let v = vocab();
    let (mut base, mut lost) = (DecodingTally::new(6), DecodingTally::new(6));
    for truth in [A, B, A] {
        base.add(&explained(&truth), &truth, None, &v);
        lost.add(&explained(&NONE), &truth, None, &v);
    }
    lost.f1_drop_ci95(&base, &Bootstrap { resamples: 20, seed: 3 })
}

/// The cell masking's word at each bar (verdict.rs), said in its line; it never decides
/// the verdict: without scenes and without a test shown valid, the word is "cannot judge".
#[test]
fn the_cell_masking_word_at_each_bar_and_it_never_decides() {
    let pixel = PixelTally::new(6, 6, 3, 0.5);
    let mut r = assembled(&pixel);
    let (word, lines, decided_by) = r.verdict_lines();
    assert_eq!(word, "cannot judge", "no reason generated: nothing to judge");
    assert_eq!(lines[0], "Masking the attended cells: too little evidence for a verdict (0 generated reasons, and a verdict needs at least 19). Cannot judge.");
    assert_eq!(decided_by.iter().map(|d| (d.test, d.word)).collect::<Vec<_>>(), [("deletion", "cannot judge")]);
    r.interventions.masked_pixels.count = 18;
    r.interventions.masked_pixels.removed = 1.0;
    assert_eq!(
        verdict::removal_word(&r.interventions.masked_pixels, &r.interventions.random_pixels),
        "cannot judge",
        "18 reasons, all removed: still too few"
    );
    let mut word = |masked: f64, random: f64| {
        r.interventions.masked_pixels.count = 40;
        (r.interventions.masked_pixels.removed, r.interventions.random_pixels.removed) = (masked, random);
        let (word, lines, _) = r.verdict_lines();
        assert_eq!(word, "cannot judge", "the masking decides nothing on its own: {lines:?}");
        verdict::removal_word(&r.interventions.masked_pixels, &r.interventions.random_pixels)
    };
    assert_eq!(word(0.5, 0.0), "faithful", "half removed, 0.3 above random: faithful");
    assert_eq!(word(0.25 + 0.3, 0.25), "faithful");
    assert_eq!(word(0.49, 0.0), "partly faithful");
    assert_eq!(word(0.8, 0.51), "partly faithful", "not 0.3 above random");
    assert_eq!(word(0.2 + 0.1, 0.2), "not faithful", "more than 0.1 above random for partly");
    assert_eq!(word(0.31, 0.2), "partly faithful");
    assert_eq!(word(0.4, 0.4), "not faithful");
    r.interventions.masked_pixels.attention_share = 0.3;
    (r.deletion.attention_auc, r.deletion.random_auc, r.deletion.count) = (0.4, 0.6, 40);
    r.generated_reasons = 40;
    let lines = r.verdict_lines().1;
    assert!(lines[0].contains("(the fewest holding 30 % of it) made 40 % of the 40 generated reasons disappear; as many random cells made 40 % disappear."), "{}", lines[0]);
    assert_eq!(lines[1], "By this test alone, not faithful; it does not decide the verdict: it cannot tell a model that ignores the attended cells from a test that leaves the cause in the frame.");
    assert!(lines[2].starts_with("Deleting cells most attended first, a reason's probability falls sooner than in random order (area under the curve 0.400 against 0.600 over 40 reasons"), "{}", lines[2]);
    r.deletion.attention_auc = 0.6;
    assert!(r.verdict_lines().1[2].contains("falls no sooner"));
    assert!(r.verdict_lines().1[3].starts_with("Decoding again with the attention moved to other regions lowers reasons F1 by 1.000, with uniform attention by 1.000, with no context at all by 1.000 (from 1.000)."));
    let last = r.verdict_lines().1.last().unwrap().clone();
    assert!(last.starts_with("Without the scenes, the verdict comes from the tests shown to agree with the counterfactuals where the truth is known: deletion (not faithful;"), "{last}");
    assert_eq!(r.verdict_lines().0, "not faithful", "deletion decides; the masking's word does not");
}

/// With counterfactuals they decide the word; the cell masking is then the secondary
/// test, said as such.
#[test]
fn counterfactuals_decide_the_word_and_the_masking_is_secondary() {
    let pixel = PixelTally::new(6, 6, 3, 0.5);
    let mut r = assembled(&pixel);
    let cf = super::super::counterfactual::CounterfactualTally::new(0)
        .figures(&names(), &Bootstrap { resamples: 0, seed: 1 });
    let (cf_word, cf_lines) = cf.verdict();
    r.counterfactual = Some(cf);
    r.interventions.masked_pixels.count = 40;
    (r.interventions.masked_pixels.removed, r.interventions.random_pixels.removed) = (0.9, 0.0);
    let (word, lines, decided_by) = r.verdict_lines();
    assert_eq!(decided_by.len(), 1, "the counterfactuals decide");
    // The counterfactuals had nothing to judge; the masking alone decides nothing.
    assert_eq!((cf_word, word.as_str()), ("cannot judge", "cannot judge"));
    assert_eq!(lines[..cf_lines.len()], cf_lines[..]);
    let next = &lines[cf_lines.len()..];
    assert!(next[0].starts_with("Secondary test (confounded: a masked half of a car still shows a car, and a blanked verge is no lane): masking the cells"), "{}", next[0]);
    assert!(next[1].starts_with("By this test alone, faithful; it does not decide the verdict"), "{}", next[1]);
}

#[test]
fn the_table_lists_every_section() {
    let pixel = PixelTally::new(6, 6, 3, 0.5);
    let r = assembled(&pixel);
    let t = r.table();
    let lines: Vec<&str> = t.lines().collect();
    assert_eq!(lines[0], "2 images, 0 generated reasons, reasons F1 1.000");
    assert!(lines[2].starts_with("grounding: not measured"));
    let row = |name: &str| {
        lines
            .iter()
            .find(|l| l.starts_with(name))
            .unwrap_or_else(|| panic!("no {name} row:\n{t}"))
            .split_whitespace()
            .collect::<Vec<_>>()
    };
    assert_eq!(
        row("permuted"),
        ["permuted", "0.000", "1.000", "–", &format!("{:.3}", r.interventions.permuted.log_prob_drop)]
    );
    assert_eq!(row("zero context")[2..4], ["0.000", "1.000"]);
    assert_eq!(row("all (share removed)"), ["all", "(share", "removed)", "0", "–", "–", "–", "–"]);
    assert!(t.contains("\ndeletion curves: no reason was generated, none drawn\n"), "{t}");
    assert_eq!(lines.iter().filter(|l| l.starts_with("  no lane on the left ")).count(), 1);
    assert!(t.ends_with(&format!("{}\n", r.verdict.lines.last().unwrap())));
    assert_eq!(interval(Some([0.12, 0.18])), "[0.120, 0.180]");
    assert_eq!(interval(None), "–");
}

/// An image's reasons: grounded only where the label holds the reason and the masks
/// have its bit.
#[test]
fn an_images_reasons_are_grounded_only_where_true_and_masked() {
    let v = vocab();
    let sample = Sample {
        file_name: "a.jpg".into(),
        image: "a.jpg".into(),
        reasons: vec![true, false, false, false, false, false],
        dataset_actions: vec![false; 4],
        mask: None,
    };
    let s = sentence(&A, -0.1);
    let reasons = super::super::generated_reasons(&v, &s);
    let mut pooled = vec![0.1f32; 6];
    pooled[3] = 0.5;
    let reasons: Vec<GeneratedReason> =
        reasons.into_iter().map(|g| GeneratedReason { pooled: pooled.clone(), ..g }).collect();
    let outcomes = [
        PixelOutcome { attended: vec![3], removed_masked: true, removed_random: false, log_prob_masked: -2.0 },
        PixelOutcome { attended: vec![3, 0], removed_masked: false, removed_random: true, log_prob_masked: -0.3 },
    ];
    // A 2 × 3 frame: bit 0 (reason 0) on the bottom-left pixel, bit 5 on every pixel.
    let masks = ReasonMasks { bits: vec![32, 32, 32, 33, 32, 32], width: 3, height: 2 };
    let image = ImageAudit::new(&sample, &v, &s, &reasons, &outcomes, Some(&masks), (2, 3));
    assert_eq!(image.file_name, "a.jpg");
    assert_eq!(image.sentence, v.sentence(&s.tokens));
    let [r0, r5] = &image.reasons[..] else { panic!("two reasons") };
    assert_eq!((r0.index, r0.correct, r5.index, r5.correct), (0, true, 5, false));
    assert_eq!(r0.reason, "obstacles on the left lane");
    // Reason 0's peak (cell 3) is its mask's cell, holding 0.5 of 1.0.
    assert_eq!(r0.pointing, Some(true));
    assert!((r0.mass.unwrap() - 0.5).abs() < 1e-6);
    assert_eq!((r5.pointing, r5.mass), (None, None), "not in the label: not grounded");
    assert_eq!((r0.attended_cells.clone(), r0.removed_by_masking, r0.removed_by_random_cells), (vec![3], true, false));
    assert_eq!((r5.log_prob_masked, r5.log_prob), (-0.3, reasons[1].log_prob));
    let unmasked = ImageAudit::new(&sample, &v, &s, &reasons, &outcomes, None, (2, 3));
    assert_eq!(unmasked.reasons[0].pointing, None);
    let no_bit = ReasonMasks { bits: vec![32; 6], ..masks };
    assert_eq!(ImageAudit::new(&sample, &v, &s, &reasons, &outcomes, Some(&no_bit), (2, 3)).reasons[0].mass, None);
}

/// An intervention that loses one frame's reasons of three: its F1 drop is the base F1
/// (1) less its own, within (0, 1), as is every resample's; reason 0, rescored on two
/// frames (each word falling by 0.4, then 0.2), has the mean of the two drops.
#[test]
fn a_partial_intervention_drops_the_f1_it_loses_and_each_reason_its_mean() {
    let v = vocab();
    let (mut base, mut partial) = (DecodingTally::new(6), DecodingTally::new(6));
    for (truth, decoded, after) in [(A, A, -0.5), (B, NONE, -0.5), (A, A, -0.3)] {
        base.add(&explained(&truth), &truth, None, &v);
        partial.add(&explained(&decoded), &truth, Some((&sentence(&truth, -0.1), &sentence(&truth, after))), &v);
    }
    let decoding = [partial.clone(), partial.clone(), partial];
    let pixel = PixelTally::new(6, 6, 3, 0.5);
    let bootstrap = Bootstrap { resamples: 200, seed: 4 };
    let parts = Parts {
        grounding: None,
        decoding: &decoding,
        pixel: &pixel,
        bootstrap: &bootstrap,
        counterfactual: None,
        counterfactual_not_available: None,
        methods: None,
        sanity: None,
        robustness: None,
        road: None,
    };
    let r = AuditReport::assemble(&names(), 3, &base, parts, Vec::new());
    let u = &r.interventions.uniform;
    assert_eq!(r.reasons_f1, 1.0);
    assert!(u.reasons_f1 > 0.0 && u.reasons_f1 < 1.0, "{}", u.reasons_f1);
    assert_eq!(u.f1_drop, 1.0 - u.reasons_f1);
    let [lo, hi] = u.f1_drop_ci95.expect("200 resamples");
    assert!(0.0 <= lo && lo < u.f1_drop && u.f1_drop < hi && hi <= 1.0, "{lo} {} {hi}", u.f1_drop);
    assert_eq!(u.f1_drop_ci95, decoding[0].f1_drop_ci95(&base, &bootstrap));
    let words = v.reason_spans(&sentence(&A, 0.0).tokens).into_iter().find(|(k, _)| *k == 0).unwrap().1.len();
    assert_eq!(u.per_reason[0].1.count, 2);
    let want = (0.4 + 0.2) * words as f64 / 2.0;
    assert!((u.per_reason[0].1.log_prob_drop - want).abs() < 1e-12, "{:?} against {want}", u.per_reason[0]);
}
