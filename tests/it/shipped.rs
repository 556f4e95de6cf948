//! The shipped model where users run it (docs/explain.md §8–§10): frames filmed at
//! another size and resized by the loader keep its explanations faithful, and on data
//! without scenes.jsonl (the `bdd-oia` preset with the file removed, as a real data set
//! is) the audit says why the counterfactuals are missing, names the tests its verdict
//! rests on with their measured validity, never the masking alone, and reaches the
//! verdict of the same frames audited with their scenes.

use super::common::{fresh_dir as dir, generate, ria, s};
use super::validity::copy_without_scenes;
use serde_json::Value;
use std::path::Path;

const SHIPPED: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/weights/demo.safetensors");

fn audited(data: &Path, json: &Path, extra: &[&str]) -> (Value, String) {
    let mut args = vec!["audit", "--weights", SHIPPED, "--data", s(data), "--json", s(json), "--force"];
    args.extend(["--methods-count", "0", "--sanity-count", "0"]);
    args.extend(extra);
    let (ok, out, err) = ria(&args);
    assert!(ok, "{out}{err}");
    (serde_json::from_str(&std::fs::read_to_string(json).unwrap()).unwrap(), out)
}

/// Seed 4711's scenes at 180 × 320, `ria generate`'s default size: the model trained at
/// 128 × 224 on fixed-camera frames called these "only partly faithful" (flip 0.947,
/// collateral flips 5.2 % on these 60 frames); the shipped model keeps every bar.
#[test]
fn a_resampled_frame_keeps_the_shipped_models_explanations_faithful() {
    let data = generate("shipped-resampled", 400, "180x320", 4711);
    let (a, out) = audited(&data, &data.join("audit.json"), &["--road-count", "0"]);
    let c = &a["counterfactual"];
    assert_eq!(a["faithfulness"], "faithful", "{out}");
    for (key, at_least, at_most) in
        [("flip_rate", 0.95, 1.0), ("collateral_flip_rate", 0.0, 0.02), ("invariance_flip_rate", 0.0, 0.02)]
    {
        let v = c[key].as_f64().unwrap();
        assert!((at_least..=at_most).contains(&v), "{key} {v}");
    }
    for (reason, r) in c["per_reason"].as_object().unwrap() {
        assert!(r["flip_rate"].as_f64().unwrap() >= 0.95, "{reason}: {}", r["flip_rate"]);
    }
    assert!(a["warned_frames"].as_u64().unwrap() <= 2, "resampled frames are familiar: {}", a["warned_frames"]);
    std::fs::remove_dir_all(data).unwrap();
}

/// The preset's 158 test scenes of seed 4711, docs/explain.md §10's stand-in: there the
/// counterfactuals say "partly faithful" and so do ROAD and deletion, capped (29 % of
/// the frames warned). On a smaller sample of the same preset (600 scenes, 87 test
/// frames) the counterfactuals say "not faithful" (Spearman 0.251, under its bar of 0.3)
/// and the tests without scenes still "partly": they cannot see where the attention lies
/// against the causes, and the docs say so.
#[test]
#[ignore = "about three minutes on two cores: cargo test --release -- --ignored without_scenes"]
fn without_scenes_the_verdict_rests_on_the_tests_shown_valid_and_agrees_with_the_scenes() {
    let full = dir("shipped-bdd");
    let (ok, out, err) =
        ria(&["generate", "--out", s(&full), "--count", "1100", "--preset", "bdd-oia", "--seed", "4711"]);
    assert!(ok, "{out}{err}");
    let bare = dir("shipped-bdd-bare");
    copy_without_scenes(&full, &bare);
    let road = ["--road-count", "45"];
    let (with, _) = audited(&full, &full.join("audit.json"), &road);
    let (without, out) = audited(&bare, &full.join("audit-bare.json"), &road);

    let why =
        without["counterfactual"]["not_available"].as_str().expect("the counterfactuals say why they are missing");
    assert!(
        why.contains("has no scenes.jsonl (only generated scenes can be re-rendered without their causes)"),
        "{why}"
    );
    assert_eq!(with["verdict"]["decided_by"][0]["test"], "counterfactual");
    let decided = without["verdict"]["decided_by"].as_array().unwrap();
    assert!(!decided.is_empty(), "{out}");
    for d in decided {
        assert_ne!(d["test"], "masking", "the masking never decides");
        let v = &d["validity"];
        assert_eq!(v["verdicts_agreed"], v["models"], "{d}");
        assert!(v["operator_agreement"].as_f64().unwrap() > 0.0, "{d}");
    }
    assert_eq!(without["faithfulness"], with["faithfulness"], "{out}");
    assert!(out.contains("Without the scenes, the verdict comes from the tests shown to agree"), "{out}");
    for d in [full, bare] {
        std::fs::remove_dir_all(d).unwrap();
    }
}
