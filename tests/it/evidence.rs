//! Too little evidence is said, not judged (src/eval/evidence.rs): the demo trained for
//! one epoch on 60 frames writes no reason, and its audit says "cannot judge" wherever it
//! has nothing to judge, prints no NaN, no "0 % of the 0" and no failed check; two
//! evaluations of one frame cannot be told apart.

use super::common::{fresh_dir as dir, ria, s};

#[test]
fn a_model_that_writes_no_reason_is_not_judged_and_one_frame_tells_nothing() {
    let out_dir = dir("evidence-demo");
    let (ok, out, err) = ria(&["demo", "--out", s(&out_dir), "--count", "60", "--epochs", "1"]);
    assert!(ok, "{out}{err}");
    let audit: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out_dir.join("audit.json")).unwrap()).unwrap();
    assert_eq!(audit["generated_reasons"], 0, "one epoch on 60 frames writes no reason");
    assert_eq!(audit["faithfulness"], "cannot judge");
    assert!(audit["sanity"]["passes"].is_null(), "the sanity checks neither pass nor fail");
    for bad in ["NaN", "0 % of the 0", "Sanity checks fail", "not faithful", "are faithful"] {
        assert!(!out.contains(bad), "the demo printed {bad:?}:\n{out}");
    }
    for said in [
        "No true reason was generated on these frames, so no cause's removal could be tested.",
        "0 generated true reasons whose cause was removed, and a verdict needs at least 19",
        "Masking the attended cells: too little evidence for a verdict (0 generated reasons",
        "Sanity checks: too little evidence for a verdict",
        "deletion curves: no reason was generated, none drawn",
    ] {
        assert!(out.contains(said), "the demo does not say {said:?}:\n{out}");
    }
    let html = std::fs::read_to_string(out_dir.join("report/report.html")).unwrap();
    assert!(html.contains("Attention grounding: not measured") && !html.contains("0.0 % of a reason"), "{html}");

    // One frame evaluated twice: every figure "cannot judge", not "A is higher".
    let data = out_dir.join("data");
    let one = dir("evidence-one");
    std::fs::create_dir_all(&one).unwrap();
    let eval = |weights: &str, name: &str| {
        let json = one.join(name);
        let args = ["eval", "--weights", weights, "--data", s(&data), "--json", s(&json), "--split", "val"];
        let (ok, out, err) = ria(&args);
        assert!(ok, "{out}{err}");
        json
    };
    let run = out_dir.join("run");
    let a = eval(s(&run), "a.json");
    let b = eval(concat!(env!("CARGO_MANIFEST_DIR"), "/weights/demo.safetensors"), "b.json");
    // Cut both evaluations down to their first frame.
    for path in [&a, &b] {
        let mut v: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(path).unwrap()).unwrap();
        v["predictions"].as_array_mut().unwrap().truncate(1);
        std::fs::write(path, v.to_string()).unwrap();
    }
    let (ok, out, err) = ria(&["compare", s(&a), s(&b)]);
    assert!(ok, "{out}{err}");
    assert!(!out.contains("A is higher") && !out.contains("B is higher"), "{out}");
    assert_eq!(out.lines().filter(|l| l.ends_with("cannot judge")).count(), 8, "{out}");
    assert!(out.contains("Too few frames to tell the two apart: 1 frames, and a verdict needs at least 19"), "{out}");
    for d in [out_dir, one] {
        std::fs::remove_dir_all(d).unwrap();
    }
}
