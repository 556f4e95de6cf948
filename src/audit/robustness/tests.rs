use super::*;
use crate::audit::tests::{data, shipped};
use crate::audit::{audit, AuditConfig, AuditInputs, AuditReport};
use crate::data::bddoia::{load_split, LoadOptions};
use crate::data::reasons::ReasonSet;
use crate::data::synthetic::load_scenes;

#[test]
fn max_sensitivity_is_the_largest_relative_change_over_the_words() {
    let before = vec![vec![0.5f32, 0.5, 0.0], vec![1.0, 0.0, 0.0]];
    assert_eq!(max_sensitivity(&before, &before), 0.0);
    // Word 0: ‖(0.5, −0.5, 0)‖ / ‖(0.5, 0.5, 0)‖ = 1; word 1: ‖(−0.5, 0.5, 0)‖ / 1 = √0.5.
    let after = vec![vec![0.0f32, 1.0, 0.0], vec![0.5, 0.5, 0.0]];
    assert!((max_sensitivity(&before, &after) - 1.0).abs() < 1e-12);
    assert!((max_sensitivity(&before[1..], &after[1..]) - 0.5f64.sqrt()).abs() < 1e-7);
}

/// A reason counts for stability only when it is true and generated on both frames; its
/// maps are compared by Spearman's ρ of the pooled maps and by the word maps' change.
#[test]
fn stability_compares_the_true_reasons_generated_before_and_after() {
    let reason = |reason, span: std::ops::Range<usize>, pooled: Vec<f32>| GeneratedReason {
        reason,
        span,
        pooled,
        log_prob: 0.0,
    };
    let before = [reason(0, 0..2, vec![0.1, 0.2, 0.7]), reason(3, 3..5, vec![0.6, 0.3, 0.1])];
    let maps_before =
        vec![vec![0.1, 0.2, 0.7], vec![0.1, 0.2, 0.7], vec![0.0; 3], vec![0.6, 0.3, 0.1], vec![0.6, 0.3, 0.1]];
    // After: reason 0 with its ranks reversed and at another place in the sentence;
    // reason 3 is gone; reason 4 (false) is new.
    let after = [reason(4, 0..2, vec![0.3, 0.3, 0.4]), reason(0, 3..5, vec![0.7, 0.2, 0.1])];
    let maps_after =
        vec![vec![0.3, 0.3, 0.4], vec![0.3, 0.3, 0.4], vec![0.0; 3], vec![0.7, 0.2, 0.1], vec![0.7, 0.2, 0.1]];
    let truth = [true, false, false, true, false, false];
    let (stable, sensitive) = stability(&before, &after, (&maps_before, &maps_after), &truth);
    assert_eq!(stable, (-1.0, 1.0), "one reason compared, its ranks reversed");
    let change = ((0.6f64.powi(2) * 2.0) / (0.01 + 0.04 + 0.49)).sqrt();
    assert!((sensitive.0 - change).abs() < 1e-6 && sensitive.1 == 1.0, "{sensitive:?} against {change}");
}

fn audited(shifts: &str, frames: usize) -> AuditReport {
    let opts = LoadOptions { set: ReasonSet::Six, missing_images: Default::default(), require_reason: true };
    let mut samples = load_split(data(), "test", &opts).unwrap().samples;
    samples.truncate(frames);
    let scenes = load_scenes(data()).unwrap().expect("scenes.jsonl");
    let (_, model, mut store) = shipped("demo.safetensors");
    let vocab = Vocabulary::new(ReasonSet::Six);
    let cfg = AuditConfig {
        bootstrap: Bootstrap { resamples: 50, seed: 1 },
        methods_frames: 0,
        sanity_frames: 0,
        shifts: Shift::parse_list(shifts).unwrap(),
        ..AuditConfig::default()
    };
    let inputs = AuditInputs { scenes: Some(&scenes), ..AuditInputs::default() };
    audit(&model, &mut store, &samples, &vocab, &cfg, inputs).unwrap()
}

/// The test data is filmed at 128 × 224 and stored at JPEG quality 92: filmed again at
/// that size or stored at that quality it is the same frames, so every figure is the
/// audit's own, the maps are the same (ρ = 1, no change). A blur of 3 pixels changes the
/// frames: the maps move.
#[test]
fn a_shift_that_changes_nothing_changes_no_figure_and_a_blur_moves_the_maps() {
    let report = audited("size=128x224,jpeg=92,blur=3", 4);
    let r = report.robustness.as_ref().expect("the section");
    let names: Vec<&str> = r.0.iter().map(|(n, _)| n.as_str()).collect();
    assert_eq!(names, ["size=128x224", "jpeg=92", "blur=3"]);
    // The audit's own counterfactual figures, less what the shifted frames do not measure
    // (the removal operators' agreement).
    let mut own = report.counterfactual.clone().unwrap();
    own.operator_agreement.clear();
    let own = &own;
    for (name, f) in &r.0[..2] {
        assert_eq!(f.reasons_f1.value, report.reasons_f1, "{name}");
        assert_eq!(f.reasons_f1.count, 4, "{name}");
        // As JSON, where a figure over nothing (NaN, which equals nothing) is null.
        let json = |c: &CounterfactualFigures| serde_json::to_value(c).unwrap();
        assert_eq!(json(&f.counterfactual), json(own), "{name}: the counterfactual figures are the audit's");
        assert_eq!(f.map_stability.value, 1.0, "{name}");
        assert_eq!(f.max_sensitivity.value, 0.0, "{name}");
        assert_eq!(f.unstable_rate.value, 0.0, "{name}: no reason changes");
        let warned = report.warned_frames.unwrap() as f64 / 4.0;
        assert_eq!(f.warning_rate.value, warned, "{name}: the same frames, the same warnings");
        assert!(f.map_stability.count > 0, "{name}: some reason compared");
    }
    let blur = &r.0[2].1;
    assert!(blur.map_stability.value < 1.0 && blur.max_sensitivity.value > 0.0, "{blur:?}");
    let json = serde_json::to_value(&report).unwrap();
    for key in [
        "reasons_f1",
        "flip_rate",
        "collateral_flip_rate",
        "invariance_flip_rate",
        "attention_spearman",
        "map_stability",
        "max_sensitivity",
    ] {
        for suffix in ["", "_ci95", "_count"] {
            assert!(
                json["robustness"]["blur=3"].get(format!("{key}{suffix}")).is_some(),
                "robustness.blur=3.{key}{suffix}"
            );
        }
    }
    assert!(report.table().contains("robustness: the audited scenes filmed again"));
    assert!(report.verdict.lines.iter().any(|l| l.contains("Filmed under")), "{:?}", report.verdict);
}

#[test]
fn shifts_without_scenes_are_refused() {
    let opts = LoadOptions { set: ReasonSet::Six, missing_images: Default::default(), require_reason: true };
    let samples = load_split(data(), "test", &opts).unwrap().samples;
    let (_, model, mut store) = shipped("demo.safetensors");
    let cfg = AuditConfig { shifts: Shift::parse_list("blur=1").unwrap(), ..AuditConfig::default() };
    let vocab = Vocabulary::new(ReasonSet::Six);
    let e = audit(&model, &mut store, &samples[..1], &vocab, &cfg, AuditInputs::default()).unwrap_err();
    assert!(e.to_string().contains("--shifts") && e.to_string().contains("scenes.jsonl"), "{e}");
}
