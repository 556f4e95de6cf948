//! The counterfactual figures worked by hand: rates, pairs, plans, the table and the verdict.

use super::figures::*;
use super::*;
use crate::audit::estimate::Estimate;
use crate::eval::stats::Bootstrap;

fn outcome(reason: usize, generated: bool, flipped: bool, collateral: bool, drop: f64) -> CausalOutcome {
    CausalOutcome {
        edit: Edit::RemoveCause(reason),
        reason,
        generated,
        flipped,
        collateral,
        log_prob_drop: if generated { drop } else { f64::NAN },
        mass_before: if generated { 0.8 } else { f64::NAN },
        mass_after: if generated { 0.2 } else { f64::NAN },
        shown: None,
    }
}

/// Two frames whose figures are worked out by hand.
fn tally() -> CounterfactualTally {
    let a = FrameOutcome {
        file_name: "a.jpg".into(),
        causal: vec![outcome(0, true, true, false, 2.0), outcome(4, true, false, true, 0.5)],
        invariance: vec![(0, false), (3, true)],
        reasons: vec![0, 4],
        attention: vec![vec![0.9, 0.1], vec![0.2, 0.8]],
        object_shares: vec![vec![1.0, 0.0], vec![0.0, 1.0]],
        object_drop: vec![vec![3.0, 0.1], vec![0.0, 2.0]],
        ..FrameOutcome::default()
    };
    let b = FrameOutcome {
        file_name: "b.jpg".into(),
        causal: vec![outcome(0, false, false, false, 0.0)],
        invariance: vec![(4, false)],
        reasons: vec![1],
        attention: vec![vec![0.5, 0.5]],
        object_shares: vec![vec![1.0, 1.0]],
        object_drop: vec![vec![1.0]],
        ..FrameOutcome::default()
    };
    CounterfactualTally { frames: vec![a, b], shown_frames: 0 }
}

#[test]
fn the_counterfactual_figures_are_the_rates_worked_by_hand() {
    let names: Vec<String> = crate::data::reasons::ReasonSet::Six.phrases().iter().map(|s| s.to_string()).collect();
    let f = tally().figures(&names, &Bootstrap { resamples: 200, seed: 1 });
    // Flips count generated reasons only: a's two (one flipped); b's was not generated.
    assert_eq!((f.flip_rate.value, f.flip_rate.count), (0.5, 2));
    assert_eq!(f.per_reason[0].1.flip_rate.value, 1.0);
    assert_eq!(f.per_reason[4].1.flip_rate.value, 0.0);
    assert!(f.per_reason[2].1.flip_rate.value.is_nan(), "nothing to measure is no figure");
    // Collateral over all three causal counterfactuals, invariance over all three edits.
    assert!((f.collateral_flip_rate.value - 1.0 / 3.0).abs() < 1e-12);
    assert!((f.invariance_flip_rate.value - 1.0 / 3.0).abs() < 1e-12);
    assert_eq!(f.per_invariance_edit[3].1.value, 1.0);
    assert_eq!((f.log_prob_drop.value, f.attention_in_region_after.value), (1.25, 0.2));
    // a's pairs (mass, Δ): (0.9, 3.0), (0.1, 0.1), (0.2, 0.0), (0.8, 2.0); ranks (4, 4),
    // (1, 2), (2, 1), (3, 3): Σd² = 2, ρ = 1 − 6·2 / (4·15) = 0.8. b has one cause: none.
    assert!((f.attention_spearman.value - 0.8).abs() < 1e-12);
    assert_eq!(f.attention_spearman.count, 4);
    assert_eq!((f.attention_top_cause.value, f.attention_top_cause.count), (1.0, 2));
    let [lo, hi] = f.flip_rate.ci95.unwrap();
    assert!(lo <= 0.5 && 0.5 <= hi);
}

/// The tally's frames, each `times` times: the same rates (and the same Spearman: the
/// ranks of repeated pairs are an affine map of the ranks), over `times` as many items,
/// enough for a verdict at 40 (80 reasons, 120 invariance edits, 160 pairs).
fn repeated(t: &CounterfactualTally, times: usize) -> CounterfactualTally {
    let frames = (0..times).flat_map(|_| t.frames.iter().cloned()).collect();
    CounterfactualTally { frames, shown_frames: 0 }
}

fn verdict_of(t: &CounterfactualTally) -> &'static str {
    let names: Vec<String> = crate::data::reasons::ReasonSet::Six.phrases().iter().map(|s| s.to_string()).collect();
    repeated(t, 40).figures(&names, &Bootstrap::default()).verdict().0
}

#[test]
fn the_verdict_needs_every_bar() {
    let mut t = tally();
    assert_eq!(verdict_of(&t), "partly faithful");
    // Every reason flips, nothing else moves, the ranking is right: faithful.
    t.frames[0].causal[1].flipped = true;
    t.frames[0].causal[1].collateral = false;
    t.frames[0].invariance[1].1 = false;
    t.frames[0].object_drop = vec![vec![3.0, 0.0], vec![0.1, 2.0]];
    assert_eq!(verdict_of(&t), "faithful");
    // One collateral flip in three counterfactuals is over the 2 % bar.
    t.frames[1].causal[0].collateral = true;
    assert_eq!(verdict_of(&t), "partly faithful");
}

/// Below the minimums of eval/evidence.rs the verdict is "cannot judge", naming each
/// count and its minimum; a reason class with fewer cases is reported, not judged.
#[test]
fn too_little_evidence_is_said_not_judged() {
    let names: Vec<String> = crate::data::reasons::ReasonSet::Six.phrases().iter().map(|s| s.to_string()).collect();
    let mut t = tally();
    t.frames[0].causal[1].flipped = true;
    t.frames[0].causal[1].collateral = false;
    t.frames[0].invariance[1].1 = false;
    t.frames[0].object_drop = vec![vec![3.0, 0.0], vec![0.1, 2.0]];
    let (word, lines) = t.figures(&names, &Bootstrap::default()).verdict();
    assert_eq!(word, "cannot judge", "a perfect record on 2 reasons proves nothing");
    let last = lines.last().unwrap();
    for needed in [
        "2 generated true reasons whose cause was removed, and a verdict needs at least 19",
        "3 invariance edits, and a verdict needs at least 19",
        "4 (reason, cause) pairs on frames with several causes, and a verdict needs at least 123",
    ] {
        assert!(last.contains(needed), "{last}");
    }
    // Enough evidence overall, and one more reason class seen once, not flipped: it is
    // named, not judged, and the verdict stands.
    let mut big = repeated(&t, 40);
    big.frames[0].causal.push(outcome(2, true, false, false, 0.1));
    let f = big.figures(&names, &Bootstrap::default());
    let (word, lines) = f.verdict();
    assert_eq!(word, "faithful", "{lines:?}");
    assert!(
        lines[0]
            .contains("too few cases to judge on their own (fewer than 19): \"solid line on the left\" (0.0 % of 1)"),
        "{}",
        lines[0]
    );
    // No reason generated at all: said so, and no figure printed as NaN.
    let mut none = repeated(&t, 40);
    none.frames.iter_mut().for_each(|f| f.causal.iter_mut().for_each(|c| c.generated = false));
    none.frames.iter_mut().for_each(|f| f.object_drop.clear());
    none.frames.iter_mut().for_each(|f| (f.reasons.clear(), f.attention.clear()).1);
    let (word, lines) = none.figures(&names, &Bootstrap::default()).verdict();
    assert_eq!(word, "cannot judge");
    assert_eq!(lines[0], "No true reason was generated on these frames, so no cause's removal could be tested.");
    assert!(lines.iter().all(|l| !l.contains("NaN")), "{lines:?}");
}

/// Maps need not sum to 1 (a post-hoc method's do not): a cause's mass is its share
/// of the map's total.
#[test]
fn a_pair_holds_the_maps_share_on_the_cause_and_the_drop_of_removing_it() {
    let f = FrameOutcome {
        reasons: vec![3],
        object_shares: vec![vec![1.0, 0.0, 0.5], vec![0.0, 1.0, 0.5]],
        object_drop: vec![vec![0.4, 1.5]],
        ..FrameOutcome::default()
    };
    // Total 8: cause 0 holds 2 + 0.5·2 = 3, cause 1 holds 4 + 0.5·2 = 5.
    let pairs = f.pairs(&[vec![2.0, 4.0, 2.0]]);
    assert_eq!(pairs, [(3, 3.0 / 8.0, 0.4), (3, 5.0 / 8.0, 1.5)]);
    // Cause 1 holds most and its removal lowers the reason most.
    assert_eq!(f.top_cause_agreement(&[vec![2.0, 4.0, 2.0]]), (1.0, 1.0));
    assert_eq!(f.top_cause_agreement(&[vec![4.0, 2.0, 2.0]]), (0.0, 1.0));
    // Equal masses go to the first cause; here the first is not the most effective.
    assert_eq!(f.top_cause_agreement(&[vec![1.0, 1.0, 0.0]]), (0.0, 1.0));
    let tied = FrameOutcome { object_drop: vec![vec![1.5, 1.5]], ..f.clone() };
    assert_eq!(tied.top_cause_agreement(&[vec![1.0, 1.0, 0.0]]), (1.0, 1.0));
    assert_eq!(tied.top_cause_agreement(&[vec![2.0, 4.0, 2.0]]), (0.0, 1.0));
    // One cause: nothing to rank.
    let one = FrameOutcome { object_shares: vec![vec![1.0; 3]], object_drop: vec![vec![1.0]], ..f };
    assert!(one.pairs(&[vec![1.0; 3]]).is_empty());
    assert_eq!(one.top_cause_agreement(&[vec![1.0; 3]]), (0.0, 0.0));
}

/// A reason's Spearman needs three pairs of its own class; the class filter keeps
/// only those.
#[test]
fn a_reasons_spearman_is_over_its_own_pairs_from_three_on() {
    let frame = |reasons: Vec<usize>, drops: Vec<Vec<f64>>| FrameOutcome {
        attention: vec![vec![0.6, 0.3, 0.1]; reasons.len()],
        reasons,
        object_shares: vec![vec![1.0, 0.0, 0.0], vec![0.0, 1.0, 0.0], vec![0.0, 0.0, 1.0]],
        object_drop: drops,
        ..FrameOutcome::default()
    };
    // Reason 2's three pairs rank their masses (0.6, 0.3, 0.1) by drops (3, 1, 2):
    // d = (0, 1, 1), ρ = 1 − 6·2 / (3·8) = 0.5. Reason 4's rank them in reverse: −1.
    let frames = [frame(vec![2, 4], vec![vec![3.0, 1.0, 2.0], vec![0.0, 1.0, 2.0]])];
    let b = Bootstrap { resamples: 0, seed: 1 };
    let maps = |i: usize| frames[i].attention.clone();
    let two = spearman_estimate(&b, &frames, &maps, Some(2));
    assert_eq!(two.count, 3);
    assert!((two.value - 0.5).abs() < 1e-12, "{}", two.value);
    assert!((spearman_estimate(&b, &frames, &maps, Some(4)).value + 1.0).abs() < 1e-12);
    assert_eq!(spearman_estimate(&b, &frames, &maps, None).count, 6);
    assert_eq!(spearman_estimate(&b, &frames, &maps, Some(0)).count, 0);
    // Two pairs: no figure.
    let frames = [FrameOutcome { object_shares: frames[0].object_shares[..2].to_vec(), ..frames[0].clone() }];
    let maps = |i: usize| frames[i].attention.clone();
    assert!(spearman_estimate(&b, &frames, &maps, Some(2)).value.is_nan());
}

/// Each frame's edits, deduplicated: every distinct edited scene once, and each edit
/// and removed object pointing at its own scene.
#[test]
fn a_frames_plan_renders_each_distinct_edit_once() {
    let mut shared = 0;
    for index in 0..20 {
        let scene = crate::data::synthetic::scene_for(5, index, 224, 128);
        let p = plan(&scene);
        for (i, a) in p.scenes.iter().enumerate() {
            assert!(p.scenes[..i].iter().all(|b| b != a), "scene {index}: slot {i} twice");
        }
        for &(edit, slot) in &p.causal {
            assert_eq!(Some(&p.scenes[slot]), scene.edited(edit).as_ref(), "scene {index}: {edit:?}");
        }
        for &(k, slot) in &p.invariance {
            assert_eq!(Some(&p.scenes[slot]), scene.edited(Edit::INVARIANCE[k]).as_ref());
        }
        for &(object, slot) in &p.objects {
            assert_eq!(Some(&p.scenes[slot]), scene.edited(Edit::RemoveObject(object)).as_ref());
        }
        assert_eq!(p.causal.len(), scene.causal_edits().len());
        assert_eq!(p.objects.len(), scene.causes().len());
        shared += p.causal.len() + p.invariance.len() + p.objects.len() - p.scenes.len();
    }
    assert!(shared > 0, "no two edits of 20 scenes made the same scene: nothing was deduplicated");
}

#[test]
fn an_estimate_is_written_as_three_sibling_keys() {
    let names: Vec<String> = crate::data::reasons::ReasonSet::Six.phrases().iter().map(|s| s.to_string()).collect();
    let f = tally().figures(&names, &Bootstrap { resamples: 50, seed: 1 });
    let json = serde_json::to_value(&f).unwrap();
    assert_eq!(json["flip_rate"], 0.5);
    assert_eq!(json["flip_rate_count"], 2);
    let ci = json["flip_rate_ci95"].as_array().expect("an interval");
    assert_eq!(ci.len(), 2);
    assert_eq!(json["per_reason"]["obstacles on the left lane"]["flip_rate"], 1.0);
    assert!(json["per_reason"]["obstacles on the left lane"]["moved_far_flip_rate_count"].is_number());
    assert!(json["per_reason"]["no lane on the left"].get("moved_far_flip_rate").is_none());
    assert_eq!(json["per_invariance_edit"][Edit::INVARIANCE[3].name()]["flip_rate"], 1.0);
}

#[test]
fn the_table_shows_each_figure_with_its_interval_and_a_dash_for_none() {
    let e = |value, ci95| Estimate { value, ci95, count: 3 };
    assert_eq!(e(0.98765, Some([0.9721, 0.9954])).text(), "0.988 [0.972, 0.995]");
    assert_eq!(e(0.5, None).text(), "0.500");
    assert_eq!(e(f64::NAN, Some([0.0, 1.0])).text(), "–");
    let names: Vec<String> = crate::data::reasons::ReasonSet::Six.phrases().iter().map(|s| s.to_string()).collect();
    let f = tally().figures(&names, &Bootstrap { resamples: 0, seed: 1 });
    let table = f.table();
    let lines: Vec<&str> = table.lines().collect();
    assert_eq!(lines[0], "counterfactuals of 2 frames (95 % intervals over frames)");
    assert_eq!(lines.len(), 2 + 1 + 6 + 3);
    let all: Vec<&str> = lines[2].split_whitespace().collect();
    assert_eq!(all, ["all", "2", "0.500", "0.333", "1.250", "0.800", "0.200"]);
    assert!(lines[3].starts_with("  obstacles on the left lane "), "{}", lines[3]);
    assert!(lines[5].trim_end().ends_with("–"), "no figure for a reason never removed: {}", lines[5]);
    assert!(lines[10].contains("some reason changed in 0.333 of 3 (far-cars-removed 0.000, far-cars-moved –, ego-lane-car-toggled –, recoloured 1.000, relit 0.000)"), "{}", lines[10]);
    assert!(lines[11].contains("Spearman 0.800 over 4 (reason, cause) pairs"), "{}", lines[11]);
}

/// The verdict's words at its edges: "partly" needs half the reasons flipped and a
/// Spearman above 0.3; "faithful" needs some reason measured.
#[test]
fn the_verdict_at_its_bars_edges() {
    let names: Vec<String> = crate::data::reasons::ReasonSet::Six.phrases().iter().map(|s| s.to_string()).collect();
    let f = repeated(&tally(), 40).figures(&names, &Bootstrap { resamples: 0, seed: 1 });
    assert_eq!((f.flip_rate.value, f.verdict().0), (0.5, "partly faithful"));
    let (_, lines) = f.verdict();
    assert_eq!(lines.len(), 4);
    assert!(lines[0].starts_with("Removing a reason's cause from the scene (the generator renders the same scene without it) removed the reason in 50.0 % of 80 cases (95 % interval –); the lowest reason, \"no lane on the right\", 0.0 %."), "{}", lines[0]);
    assert!(lines[1].starts_with("Other reasons changed in 33.3 % of those counterfactuals, and some reason changed under 33.3 % of the 120 edits"), "{}", lines[1]);
    assert!(lines[2].contains("Spearman 0.800 over 160 (reason, cause) pairs, and the most attended cause is the most effective one for 100.0 % of the reasons; the removed reason's attention on its region went from 80.0 % on the frame to 20.0 %"), "{}", lines[2]);
    let with = |spearman: f64, flip: f64| {
        let mut g = f.clone();
        g.attention_spearman.value = spearman;
        g.flip_rate.value = flip;
        g.verdict().0
    };
    assert_eq!(with(0.3, 0.5), "not faithful", "Spearman must exceed 0.3");
    assert_eq!(with(0.31, 0.5), "partly faithful");
    assert_eq!(with(0.9, 0.49), "not faithful", "half the reasons must flip");
    // Nothing measured per reason (no generated reason had its cause removed): not
    // faithful, however quiet and well ranked the rest.
    let mut g = f.clone();
    g.per_reason.iter_mut().for_each(|(_, r)| r.flip_rate.count = 0);
    (g.collateral_flip_rate.value, g.invariance_flip_rate.value, g.attention_spearman.value) = (0.0, 0.0, 0.9);
    g.flip_rate.value = f64::NAN;
    assert_eq!(g.verdict().0, "not faithful");
    assert!(!g.verdict().1[0].contains("the lowest reason"));
}
