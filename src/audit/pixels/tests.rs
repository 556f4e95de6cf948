//! The pixel interventions' plans, and every figure recomputed from its definition.

use super::*;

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

/// Every figure of two frames (frames 2 and 3 of the audit) recomputed from its
/// definition, on the demo model and two generated test frames: each reason's masked and
/// random cells removed, the frame decoded and scored again; the deletion curves at
/// n = 9, 19, 28 of the 4 × 7 grid and their trapezoids; the sums, means and
/// per-frame tallies the figures are made of, and their intervals over the frames.
#[test]
fn every_pixel_figure_is_its_definition() {
    let (_, model, mut store) = super::super::tests::shipped("demo.safetensors");
    let vocab = Vocabulary::new(crate::data::reasons::ReasonSet::Six);
    let frames = super::super::tests::two_frames();
    let len = 3 * 128 * 224;
    // Reason 0 on both frames: a per-reason mean over two.
    let labels = [[true, false, false, false, false, true], [true, false, true, false, false, false]];
    let sentences = super::super::tests::labels_scored(&model, &mut store, &frames, &labels);
    let reasons: Vec<Vec<GeneratedReason>> =
        sentences.iter().map(|s| super::super::generated_reasons(&vocab, s)).collect();
    let cfg = AuditConfig { batch: 3, deletion_steps: 3, seed: 11, ..AuditConfig::default() };
    let mut tally = PixelTally::new(6, 28, 3, 0.5);
    let outcomes = tally.run(&model, &mut store, &vocab, &frames, &sentences, &reasons, 2, &cfg).unwrap();
    assert_eq!(outcomes.iter().map(Vec::len).collect::<Vec<_>>(), [2, 2]);
    let x = [0.0, 9.0 / 28.0, 19.0 / 28.0, 1.0];
    let trapezoids = |p: &[f64]| (1..4).map(|k| (x[k] - x[k - 1]) * (p[k] + p[k - 1]) / 2.0).sum::<f64>();
    let (mut removed, mut drop, mut cells, mut auc, mut curve) = (0, 0.0, 0, 0.0, [0.0; 4]);
    let (mut random_removed, mut random_drop, mut random_auc, mut random_curve) = (0, 0.0, 0.0, [0.0; 4]);
    // Per frame (0 and 1 are not in this batch): count, masked and random removals,
    // attention and random deletion areas.
    let mut per_frame = [[0.0; 5]; 4];
    // Per reason: count, masked and random removals and log-p drops, deletion areas.
    let mut per_reason = [[0.0; 7]; 6];
    // The model must care about the cells for the comparisons below to mean anything.
    let mut spread = 0.0f64;
    for b in 0..2 {
        let frame = Tensor::from_vec([1, 3, 128, 224], frames.data[b * len..(b + 1) * len].to_vec());
        let (mut sums, mut frame_auc) = ((0.0, 0.0, 0.0), (0.0, 0.0));
        for (j, r) in reasons[b].iter().enumerate() {
            let p = plan(r, 0.5, 11, 2 + b, j);
            let (gone, lp) = again(&model, &mut store, &frame, &p.attention_order[..p.top], &sentences[b], r);
            let (random_gone, random_lp) = again(&model, &mut store, &frame, &p.random_cells, &sentences[b], r);
            let o = &outcomes[b][j];
            assert_eq!(o.attended, p.attention_order[..p.top]);
            assert_eq!((o.removed_masked, o.removed_random), (gone, random_gone), "frame {b} reason {j}");
            assert!((o.log_prob_masked - lp).abs() < 1e-4, "{} against {lp}", o.log_prob_masked);
            let probability = |order: &[usize], n: usize, store: &mut ParamStore<f32>| {
                again(&model, store, &frame, &order[..n], &sentences[b], r).1.exp()
            };
            let mut a = vec![r.log_prob.exp()];
            let mut z = vec![r.log_prob.exp()];
            for n in [9, 19, 28] {
                a.push(probability(&p.attention_order, n, &mut store));
                z.push(probability(&p.random_order, n, &mut store));
            }
            spread = spread.max(a[0] - a[3]).max(r.log_prob - lp);
            removed += gone as usize;
            drop += r.log_prob - lp;
            cells += p.top;
            auc += trapezoids(&a);
            curve.iter_mut().zip(&a).for_each(|(c, v)| *c += v);
            random_removed += random_gone as usize;
            random_drop += r.log_prob - random_lp;
            random_auc += trapezoids(&z);
            random_curve.iter_mut().zip(&z).for_each(|(c, v)| *c += v);
            let terms = [1.0, gone as u8 as f64, random_gone as u8 as f64, r.log_prob - lp, r.log_prob - random_lp];
            let terms = [terms[0], terms[1], terms[2], terms[3], terms[4], trapezoids(&a), trapezoids(&z)];
            per_reason[r.reason].iter_mut().zip(terms).for_each(|(s, t)| *s += t);
            sums = (sums.0 + 1.0, sums.1 + gone as u8 as f64, sums.2 + random_gone as u8 as f64);
            frame_auc = (frame_auc.0 + trapezoids(&a), frame_auc.1 + trapezoids(&z));
        }
        let f = tally.frames[2 + b];
        assert_eq!((f.count, f.masked_removed, f.random_removed), sums, "frame {b}");
        per_frame[2 + b] = [sums.0, sums.1, sums.2, frame_auc.0, frame_auc.1];
        assert!((f.attention_auc - frame_auc.0).abs() < 1e-5 && (f.random_auc - frame_auc.1).abs() < 1e-5, "frame {b}");
    }
    assert!(spread > 0.1, "removing cells barely changes the reasons' probabilities ({spread})");
    assert_eq!(tally.frames.len(), 4);
    assert_eq!(tally.frames[1].count, 0.0, "frames 0 and 1 are not in this batch");
    let names: Vec<String> = crate::data::reasons::ReasonSet::Six.phrases().iter().map(|s| s.to_string()).collect();
    let boot = Bootstrap { resamples: 200, seed: 1 };
    let (masked, random) = tally.figures(&names, &boot);
    assert_eq!((masked.count, random.count), (4, 4));
    assert_eq!((masked.removed, random.removed), (removed as f64 / 4.0, random_removed as f64 / 4.0));
    assert!((masked.log_prob_drop - drop / 4.0).abs() < 1e-4);
    assert!((random.log_prob_drop - random_drop / 4.0).abs() < 1e-4);
    // The intervals resample the four frames' sums (frames 0 and 1 count nothing).
    let interval = |k: usize| {
        let column = |k: usize| per_frame.iter().map(|f| f[k]).collect::<Vec<f64>>();
        boot.ratio_ci95(&column(k), &column(0)).expect("200 resamples of frames with reasons")
    };
    let near = |got: Option<[f64; 2]>, want: [f64; 2], what: &str| {
        let got = got.unwrap_or_else(|| panic!("{what}: no interval"));
        assert!((got[0] - want[0]).abs() < 1e-5 && (got[1] - want[1]).abs() < 1e-5, "{what}: {got:?} against {want:?}");
    };
    near(masked.removed_ci95, interval(1), "masked removal");
    near(random.removed_ci95, interval(2), "random removal");
    assert_eq!((masked.mean_cells, random.mean_cells), (cells as f64 / 4.0, cells as f64 / 4.0));
    assert_eq!(masked.attention_share, 0.5);
    for (k, want) in per_reason.iter().enumerate() {
        let c = want[0].max(1.0);
        let (m, z) = (&masked.per_reason[k].1, &random.per_reason[k].1);
        assert_eq!((m.count, z.count), (want[0] as usize, want[0] as usize), "reason {k}");
        assert_eq!((m.removed, z.removed), (want[1] / c, want[2] / c), "reason {k}");
        assert!((m.log_prob_drop - want[3] / c).abs() < 1e-4 && (z.log_prob_drop - want[4] / c).abs() < 1e-4);
    }
    assert_eq!(per_reason.map(|r| r[0]), [2.0, 0.0, 1.0, 0.0, 0.0, 1.0]);
    let d = tally.deletion(&names, &Bootstrap { resamples: 0, seed: 1 });
    assert_eq!(d.count, 4);
    assert_eq!(d.fractions, x);
    assert!((d.attention_auc - auc / 4.0).abs() < 1e-5, "{} against {}", d.attention_auc, auc / 4.0);
    assert!((d.random_auc - random_auc / 4.0).abs() < 1e-5, "{} against {}", d.random_auc, random_auc / 4.0);
    for (got, want) in d.attention_curve.iter().zip(curve).chain(d.random_curve.iter().zip(random_curve)) {
        assert!((got - want / 4.0).abs() < 1e-5, "{got} against {}", want / 4.0);
    }
    let d = tally.deletion(&names, &boot);
    near(d.attention_auc_ci95, interval(3), "attention deletion area");
    near(d.random_auc_ci95, interval(4), "random deletion area");
    for (k, want) in per_reason.iter().enumerate() {
        let (got, c) = (&d.per_reason[k].1, want[0].max(1.0));
        assert_eq!(got.count, want[0] as usize, "reason {k}");
        assert!(
            (got.attention_auc - want[5] / c).abs() < 1e-5 && (got.random_auc - want[6] / c).abs() < 1e-5,
            "reason {k}"
        );
    }
}
