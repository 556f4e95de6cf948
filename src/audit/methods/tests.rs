//! The method comparison checked against its definitions and hand-made scores.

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
/// mean-colour frame (insertion) at n = 0, 9, 19, 28 of the 4 × 7 grid, the reason's
/// probability at each, the trapezoids; and pointing and mass on a mask of the left
/// column for the reasons the label holds. The demo model on two generated frames.
#[test]
fn the_attentions_curves_and_grounding_are_their_definitions() {
    let (_, model, mut store) = super::super::tests::shipped("demo.safetensors");
    let vocab = Vocabulary::new(ReasonSet::Six);
    let frames = super::super::tests::two_frames();
    // Frame 0 has no lane on its left (true) and no solid line on its right (false).
    let labels = [[false, true, false, false, false, true], [false, true, false, false, false, false]];
    let sentences = super::super::tests::labels_scored(&model, &mut store, &frames, &labels);
    let reasons: Vec<Vec<GeneratedReason>> =
        sentences.iter().map(|s| super::super::generated_reasons(&vocab, s)).collect();
    assert_eq!(reasons[0].len(), 2);
    // Reason 1's mask is the left column of cells; reason 5's mask bit is empty.
    let mut bits = vec![0u8; 128 * 224];
    for y in 0..128 {
        for x in 0..32 {
            bits[y * 224 + x] = 1 << 1;
        }
    }
    let masks = vec![Some(ReasonMasks { bits, width: 224, height: 128 }), None];
    // The label of frame 0 says reason 1 only: reason 5 is generated but not true.
    let truth: Vec<&[bool]> = vec![&[false, true, false, false, false, false], &labels[1]];
    let batch = Batch { frames: &frames, sentences: &sentences, reasons: &reasons, masks: &masks, truth };
    let mut tally = MethodTally::new(1, 2, 3, 1);
    tally.run(&model, &mut store, &vocab, &batch, 4).unwrap();
    assert_eq!(tally.frames(), 1, "the limit: one frame");
    tally.run(&model, &mut store, &vocab, &batch, 4).unwrap();
    assert_eq!(tally.frames(), 1);
    let frame0 = super::super::tests::frame_of(&frames, 0);
    let (mut deletion, mut insertion, mut spread) = (0.0, 0.0, 0.0f64);
    for g in &reasons[0] {
        let mut order: Vec<usize> = (0..28).collect();
        order.sort_by(|&a, &b| g.pooled[b].total_cmp(&g.pooled[a]).then(a.cmp(&b)));
        let edited = |n: usize, insert: bool| {
            let edit = CellEdit { image: 0, cells: order[..n].to_vec(), insert };
            cell_edited_frames(&frame0, (4, 7), &[edit])
        };
        let full = probability(&model, &mut store, frame0.clone(), &sentences[0], g);
        let d: Vec<f64> = std::iter::once(full)
            .chain([9, 19, 28].map(|n| probability(&model, &mut store, edited(n, false), &sentences[0], g)))
            .collect();
        let i: Vec<f64> = [0, 9, 19]
            .map(|n| probability(&model, &mut store, edited(n, true), &sentences[0], g))
            .into_iter()
            .chain(std::iter::once(full))
            .collect();
        deletion += super::super::tests::trapezoids(&d);
        insertion += super::super::tests::trapezoids(&i);
        spread = spread.max(d[0] - d[3]).max(i[3] - i[0]);
    }
    // Measured 0.085 on the shipped model: a figure recomputed on curves that do not move
    // would pass whatever the code computed.
    assert!(spread > 0.05, "removing cells barely changes the reasons' probabilities ({spread})");
    let s = tally.scores[0][0];
    assert_eq!((s.deletion.1, s.insertion.1), (2.0, 2.0));
    assert!((s.deletion.0 - deletion).abs() < 1e-5, "{} against {deletion}", s.deletion.0);
    assert!((s.insertion.0 - insertion).abs() < 1e-5, "{} against {insertion}", s.insertion.0);
    // Grounding: reason 1 alone (true, with a mask); its mass is the left column's.
    let a = &reasons[0][0].pooled;
    let left = (a[0] + a[7] + a[14] + a[21]) as f64 / a.iter().map(|&v| v as f64).sum::<f64>();
    let peak = (0..28).fold(0, |m, i| if a[i] > a[m] { i } else { m });
    assert_eq!(s.mass.1, 1.0);
    assert!((s.mass.0 - left).abs() < 1e-6);
    assert_eq!(s.pointing, ((peak % 7 == 0) as u8 as f64, 1.0));
    assert_eq!(tally.maps[0][0], vec![reasons[0][0].pooled.clone(), reasons[0][1].pooled.clone()]);
    assert_eq!(tally.completeness.len(), 2);
}

/// Made-up scores: each figure is Σ num / Σ den over frames, and the completeness
/// figures are order statistics of the errors.
#[test]
fn the_figures_are_the_ratios_and_order_statistics_of_the_scores() {
    let mut t = MethodTally::new(3, 8, 4, 1);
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
    figures_over(values, ci, 200)
}

fn figures_over(values: [[f64; 5]; 4], ci: Option<f64>, count: usize) -> MethodFigures {
    let e = |v: f64| Estimate { value: v, ci95: ci.map(|w| [v - w, v + w]), count };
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
                    // No ROAD figure: the verdict leaves it out.
                    road_gap: e(f64::NAN),
                    road_morf: e(f64::NAN),
                    road_lerf: e(f64::NAN),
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
    // Attention first: pointing 0.9 against 0.5, 0.7, 0.6; deletion 0.3 against 0.4,
    // 0.15 and 0.15 (the best: method 2, the first of the tied); mass 0.6 against 0.3,
    // 0.1 and 0.3 (method 1, the first of the tied).
    let values = [
        [0.9, 0.6, 0.3, 0.8, 0.7],
        [0.5, 0.3, 0.4, 0.95, 0.1],
        [0.7, 0.1, 0.15, 0.5, 0.2],
        [0.6, 0.3, 0.15, 0.6, 0.85],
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
    assert!(v.contains(&format!("mass in the mask: attention 0.600, best post-hoc ({}) 0.300: the attention is better, beyond the intervals", keys[1])), "{v}");
    assert!(v.contains(&format!("deletion AUC: attention 0.300, best post-hoc ({}) 0.150: the post-hoc method is better, beyond the intervals", keys[2])), "{v}");
    assert!(v.contains(&format!("insertion AUC: attention 0.800, best post-hoc ({}) 0.950: the post-hoc method is better, beyond the intervals", keys[1])), "{v}");
    assert!(v.contains(&format!("Spearman with the counterfactual Δ log p: attention 0.700, best post-hoc ({}) 0.850: the post-hoc method is better", keys[3])), "{v}");
    // Over 18 reasons and pairs, nothing is judged; over 19 reasons and 122 pairs, the
    // pixel figures are and the Spearman is not.
    let v = figures_over(values, Some(0.05), 18).verdict();
    assert!(!v.contains("the attention is") && !v.contains("the post-hoc method is"), "{v}");
    assert!(v.contains("pointing: cannot judge (18 items, and a verdict needs at least 19)"), "{v}");
    let v = figures_over(values, Some(0.05), 122).verdict();
    assert!(
        v.contains("pointing: attention 0.900")
            && v.contains("Δ log p: cannot judge (122 items, and a verdict needs at least 123)"),
        "{v}"
    );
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
    // The same for a lower-is-better figure: deletion 0.5 against 0.25, ± 0.125.
    (touching[0][2], touching[1][2], touching[2][2], touching[3][2]) = (0.5, 0.25, 0.75, 0.75);
    let v = figures(touching, Some(0.125)).verdict();
    let expected = format!(
        "deletion AUC: attention 0.500, best post-hoc ({}) 0.250: the post-hoc method is ahead, within the intervals",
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
