//! The pixel interventions' plans, and every figure recomputed from its definition.

use super::*;
use crate::audit::tests::{frame_of, trapezoids, FRACTIONS};

#[test]
fn the_masked_cells_are_the_fewest_holding_half_the_attention() {
    let reason = GeneratedReason { reason: 0, span: 0..1, pooled: vec![0.1, 0.3, 0.05, 0.25, 0.2, 0.1], log_prob: 0.0 };
    let p = plan(&reason, 0.5, 1, 0, 0);
    assert_eq!(p.attention_order, vec![1, 3, 4, 0, 5, 2]);
    assert_eq!(p.top, 2, "0.3 + 0.25 ≥ half of 1.0");
    assert_eq!(p.random_cells.len(), 2);
    let mut order = p.random_order.clone();
    order.sort();
    assert_eq!(order, (0..6).collect::<Vec<_>>());
    // Exactly half after two cells: two. The share is of the total, which is 4 here.
    let even = GeneratedReason { pooled: vec![1.0; 4], ..reason.clone() };
    assert_eq!(plan(&even, 0.5, 1, 0, 0).top, 2);
    assert_eq!(plan(&even, 0.7, 1, 0, 0).top, 3);
    assert_eq!(plan(&even, 1.0, 1, 0, 0).top, 4);
    // At least one cell, even for a share of nothing.
    assert_eq!(plan(&even, 1e-9, 1, 0, 0).top, 1);
    // The whole map, when the running sum in attention order never reaches the total
    // summed in cell order: 1 + 2⁻⁶⁰ rounds to 1, but 1024 · 2⁻⁶⁰ + 1 does not. The loop
    // stops at the last cell.
    let mut pooled = vec![2f32.powi(-60); 1024];
    pooled.push(1.0);
    let uneven = GeneratedReason { pooled, ..reason };
    assert_eq!(plan(&uneven, 1.0, 1, 0, 0).top, 1025);
}

/// The random-cell control is random: as many distinct cells as the masked ones,
/// drawn from the whole grid, another draw for another frame, reason or seed. Over
/// 600 frames of a 60-cell grid with 3 cells each, every cell is drawn 30 times in
/// expectation (P(a given cell never) = (57/60)^600 < 1e-13): each is drawn 10 to 55
/// times here. Drawing the first cells instead, or the attention's, fails it.
#[test]
fn the_random_cells_are_drawn_from_the_whole_grid() {
    let mut pooled = vec![0.45f32 / 57.0; 60];
    pooled[..3].copy_from_slice(&[0.3, 0.15, 0.1]);
    let reason = GeneratedReason { reason: 0, span: 0..1, pooled, log_prob: 0.0 };
    let top = plan(&reason, 0.5, 7, 0, 0).top;
    assert_eq!(top, 3, "0.3 + 0.15 < 0.5 ≤ 0.3 + 0.15 + 0.1");
    let mut drawn = [0usize; 60];
    for frame in 0..600 {
        let cells = plan(&reason, 0.5, 7, frame, 0).random_cells;
        let mut distinct = cells.clone();
        distinct.sort();
        distinct.dedup();
        assert_eq!((cells.len(), distinct.len()), (top, top), "frame {frame}: {cells:?}");
        for c in cells {
            drawn[c] += 1;
        }
    }
    assert!(drawn.iter().all(|&n| (10..=55).contains(&n)), "cells drawn unevenly: {drawn:?}");
    let cells = |seed, frame, j| plan(&reason, 0.5, seed, frame, j).random_cells;
    assert_ne!(cells(7, 0, 0), cells(7, 1, 0), "two frames drew the same cells");
    assert_ne!(cells(7, 0, 0), cells(8, 0, 0), "two seeds drew the same cells");
    assert_ne!(cells(7, 0, 0), cells(7, 0, 1), "two reasons drew the same cells");
    assert_eq!(cells(7, 3, 1), cells(7, 3, 1), "the same frame, reason and seed draw the same cells");
}

/// One frame of `frames` edited, scored and decoded again: (the reason is gone, Σ log p of
/// its words).
fn again(
    model: &RiaModel,
    store: &mut ParamStore<f32>,
    frame: &Tensor<f32>,
    cells: &[usize],
    sentence: &Sentence,
    r: &GeneratedReason,
) -> (bool, f64) {
    use crate::describe::{decode_config, DescribeOptions};
    use crate::models::{decode::score, Attend};
    let vocab = Vocabulary::new(crate::data::reasons::ReasonSet::Six);
    let edited = cell_edited_frames(frame, model.cfg.feature_size(), &[CellEdit::removed(0, cells.to_vec())]);
    let mut tape = crate::tape::Tape::inference(store);
    let x = tape.input(edited);
    let features = model.encoder.features(&mut tape, x, false);
    let decoded = model.describe_features(&mut tape, features, &vocab, &DescribeOptions::default());
    let scored = score(
        &model.decoder,
        &mut tape,
        features,
        std::slice::from_ref(&sentence.tokens),
        &decode_config(&vocab, Attend::Model),
    );
    (!decoded[0].reasons[r.reason], scored[0].log_probs[r.span.clone()].iter().sum())
}

/// What the figures are made of, recomputed edit by edit.
struct Recomputed {
    /// Per frame (0 and 1 are not in the batch): count, masked and random removals,
    /// attention and random deletion areas.
    per_frame: [[f64; 5]; 4],
    /// Per reason: count, masked and random removals, masked and random log-p drops,
    /// attention and random deletion areas.
    per_reason: [[f64; 7]; 6],
    /// Σ of the attention and of the random deletion curves.
    curves: [[f64; 4]; 2],
    cells: usize,
}

impl Recomputed {
    /// Column `k` of `per_reason` summed over the reasons.
    fn total(&self, k: usize) -> f64 {
        self.per_reason.iter().map(|r| r[k]).sum()
    }
}

/// Each reason's masked and random cells removed from its frame (frames 2 and 3 of the
/// audit), the frame decoded and scored again, and its deletion curves, checked against
/// `outcomes` and the tally's per-frame sums as it goes.
fn recompute(
    model: &RiaModel,
    store: &mut ParamStore<f32>,
    frames: &Tensor<f32>,
    sentences: &[Sentence],
    reasons: &[Vec<GeneratedReason>],
    tally: &PixelTally,
    outcomes: &[Vec<PixelOutcome>],
) -> Recomputed {
    let mut e = Recomputed { per_frame: [[0.0; 5]; 4], per_reason: [[0.0; 7]; 6], curves: [[0.0; 4]; 2], cells: 0 };
    // The model must care about the cells for the comparisons to mean anything.
    let mut spread = 0.0f64;
    for b in 0..2 {
        let frame = frame_of(frames, b);
        let mut sums = [0.0; 5];
        for (j, r) in reasons[b].iter().enumerate() {
            let p = plan(r, 0.5, 11, 2 + b, j);
            let (gone, lp) = again(model, store, &frame, &p.attention_order[..p.top], &sentences[b], r);
            let (random_gone, random_lp) = again(model, store, &frame, &p.random_cells, &sentences[b], r);
            let o = &outcomes[b][j];
            assert_eq!(o.attended, p.attention_order[..p.top]);
            assert_eq!((o.removed_masked, o.removed_random), (gone, random_gone), "frame {b} reason {j}");
            assert!((o.log_prob_masked - lp).abs() < 1e-4, "{} against {lp}", o.log_prob_masked);
            let curve = |order: &[usize], store: &mut ParamStore<f32>| -> Vec<f64> {
                let after = [9, 19, 28].map(|n| again(model, store, &frame, &order[..n], &sentences[b], r).1.exp());
                std::iter::once(r.log_prob.exp()).chain(after).collect()
            };
            let (a, z) = (curve(&p.attention_order, store), curve(&p.random_order, store));
            spread = spread.max(a[0] - a[3]).max(r.log_prob - lp);
            e.cells += p.top;
            e.curves[0].iter_mut().zip(&a).for_each(|(c, v)| *c += v);
            e.curves[1].iter_mut().zip(&z).for_each(|(c, v)| *c += v);
            let (g, rg) = (gone as u8 as f64, random_gone as u8 as f64);
            let terms = [1.0, g, rg, r.log_prob - lp, r.log_prob - random_lp, trapezoids(&a), trapezoids(&z)];
            e.per_reason[r.reason].iter_mut().zip(terms).for_each(|(s, t)| *s += t);
            let terms = [1.0, g, rg, trapezoids(&a), trapezoids(&z)];
            sums.iter_mut().zip(terms).for_each(|(s, t)| *s += t);
        }
        let f = tally.frames[2 + b];
        assert_eq!((f.count, f.masked_removed, f.random_removed), (sums[0], sums[1], sums[2]), "frame {b}");
        assert!((f.attention_auc - sums[3]).abs() < 1e-5 && (f.random_auc - sums[4]).abs() < 1e-5, "frame {b}");
        e.per_frame[2 + b] = sums;
    }
    assert!(spread > 0.1, "removing cells barely changes the reasons' probabilities ({spread})");
    e
}

/// Every figure of two frames recomputed from its definition (`recompute`), on the demo
/// model and two generated test frames: the deletion curves at n = 9, 19, 28 of the
/// 4 × 7 grid and their trapezoids; the sums, means and per-frame tallies the figures are
/// made of, and their intervals over the frames.
#[test]
fn every_pixel_figure_is_its_definition() {
    let (_, model, mut store) = super::super::tests::shipped("demo.safetensors");
    let vocab = Vocabulary::new(crate::data::reasons::ReasonSet::Six);
    let frames = super::super::tests::two_frames();
    // Reason 0 on both frames: a per-reason mean over two.
    let labels = [[true, false, false, false, false, true], [true, false, true, false, false, false]];
    let sentences = super::super::tests::labels_scored(&model, &mut store, &frames, &labels);
    let reasons: Vec<Vec<GeneratedReason>> =
        sentences.iter().map(|s| super::super::generated_reasons(&vocab, s)).collect();
    let cfg = AuditConfig { batch: 3, deletion_steps: 3, seed: 11, ..AuditConfig::default() };
    let mut tally = PixelTally::new(6, 28, 3, 0.5);
    let outcomes = tally.run(&model, &mut store, &vocab, &frames, &sentences, &reasons, 2, &cfg).unwrap();
    assert_eq!(outcomes.iter().map(Vec::len).collect::<Vec<_>>(), [2, 2]);
    let e = recompute(&model, &mut store, &frames, &sentences, &reasons, &tally, &outcomes);
    assert_eq!(tally.frames.len(), 4);
    assert_eq!(tally.frames[1].count, 0.0, "frames 0 and 1 are not in this batch");
    assert_eq!(e.per_reason.map(|r| r[0]), [2.0, 0.0, 1.0, 0.0, 0.0, 1.0]);
    compare_figures(&tally, &e);
}

/// The tally's figures against their recomputation: means over the four reasons, per
/// reason, and the intervals as the bootstrap of the recomputed per-frame sums.
fn compare_figures(tally: &PixelTally, e: &Recomputed) {
    let names: Vec<String> = crate::data::reasons::ReasonSet::Six.phrases().iter().map(|s| s.to_string()).collect();
    let boot = Bootstrap { resamples: 200, seed: 1 };
    // Log-probabilities to 1e-4, probabilities and their areas to 1e-5 (f32 scores).
    let within = |tol: f64| {
        move |got: f64, want: f64, what: &str| assert!((got - want).abs() < tol, "{what}: {got} against {want}")
    };
    let (close, closer) = (within(1e-4), within(1e-5));
    let (masked, random) = tally.figures(&names, &boot, false);
    assert_eq!((masked.count, random.count), (4, 4));
    assert_eq!((masked.removed, random.removed), (e.total(1) / 4.0, e.total(2) / 4.0));
    close(masked.log_prob_drop, e.total(3) / 4.0, "masked log-p drop");
    close(random.log_prob_drop, e.total(4) / 4.0, "random log-p drop");
    assert_eq!((masked.mean_cells, random.mean_cells), (e.cells as f64 / 4.0, e.cells as f64 / 4.0));
    assert_eq!(masked.attention_share, 0.5);
    let interval = |k: usize| {
        let column = |k: usize| e.per_frame.iter().map(|f| f[k]).collect::<Vec<f64>>();
        boot.ratio_ci95(&column(k), &column(0)).expect("200 resamples of frames with reasons")
    };
    let near = |got: Option<[f64; 2]>, want: [f64; 2], what: &str| {
        let got = got.unwrap_or_else(|| panic!("{what}: no interval"));
        assert!((got[0] - want[0]).abs() < 1e-5 && (got[1] - want[1]).abs() < 1e-5, "{what}: {got:?} against {want:?}");
    };
    near(masked.removed_ci95, interval(1), "masked removal");
    near(random.removed_ci95, interval(2), "random removal");
    let d = tally.deletion(&names, &boot);
    assert_eq!((d.count, d.fractions.as_slice()), (4, FRACTIONS.as_slice()));
    closer(d.attention_auc, e.total(5) / 4.0, "attention deletion area");
    closer(d.random_auc, e.total(6) / 4.0, "random deletion area");
    for (got, want) in d.attention_curve.iter().zip(e.curves[0]).chain(d.random_curve.iter().zip(e.curves[1])) {
        closer(*got, want / 4.0, "a deletion curve's point");
    }
    near(d.attention_auc_ci95, interval(3), "attention deletion area");
    near(d.random_auc_ci95, interval(4), "random deletion area");
    for (k, want) in e.per_reason.iter().enumerate() {
        let c = want[0].max(1.0);
        let (m, z, del) = (&masked.per_reason[k].1, &random.per_reason[k].1, &d.per_reason[k].1);
        assert_eq!((m.count, z.count, del.count), (want[0] as usize, want[0] as usize, want[0] as usize), "reason {k}");
        assert_eq!((m.removed, z.removed), (want[1] / c, want[2] / c), "reason {k}");
        close(m.log_prob_drop, want[3] / c, "masked log-p drop of a reason");
        close(z.log_prob_drop, want[4] / c, "random log-p drop of a reason");
        closer(del.attention_auc, want[5] / c, "attention deletion area of a reason");
        closer(del.random_auc, want[6] / c, "random deletion area of a reason");
    }
}
