//! The whole pipeline from the command line, on a tiny synthetic set and a tiny model:
//! generate, train (with resume), evaluate, explain; and the errors a user gets.

mod common;

use common::{fresh_dir as dir, ria, s};
use std::path::Path;

const TINY: [&str; 16] = [
    "--arch",
    "mobilenet_v2",
    "--width",
    "0.25",
    "--depth",
    "1",
    "--size",
    "64x96",
    "--hidden",
    "12",
    "--embed",
    "8",
    "--batch-size",
    "8",
    "--optimizer",
    "adam",
];

#[test]
fn generate_train_resume_evaluate_explain() {
    let data = dir("data");
    let (ok, out, err) = ria(&["generate", "--out", s(&data), "--count", "40", "--size", "64x96", "--seed", "5"]);
    assert!(ok, "{out}{err}");
    assert!(out.contains("40 frames") && out.contains("no lane on the left"), "{out}");

    let run = dir("run");
    let mut args = vec!["train", "--data", s(&data), "--out", s(&run), "--epochs", "2", "--gate"];
    args.extend(TINY);
    let (ok, out, err) = ria(&args);
    assert!(ok, "{out}{err}");
    for f in
        ["config.json", "model.safetensors", "best.safetensors", "state.safetensors", "metrics.jsonl", "curves.png"]
    {
        assert!(run.join(f).is_file(), "the run folder has no {f}");
    }
    let lines = |p: &Path| std::fs::read_to_string(p).unwrap().lines().count();
    assert_eq!(lines(&run.join("metrics.jsonl")), 2);
    assert!(err.contains("epoch 2/2: train loss"), "{err}");

    // A new run refuses the folder; --resume continues it to more epochs.
    let (ok, _, err) = ria(&args);
    assert!(!ok && err.contains("--force") && err.contains("--resume"), "{err}");
    let (ok, out, err) = ria(&["train", "--resume", s(&run), "--epochs", "3"]);
    assert!(ok, "{out}{err}");
    assert!(err.contains("resuming at epoch 3"), "{err}");
    assert_eq!(lines(&run.join("metrics.jsonl")), 3);

    // Evaluation prints Table 2 and writes JSON.
    let json = run.join("eval.json");
    let (ok, out, err) = ria(&[
        "eval",
        "--weights",
        s(&run.join("model.safetensors")),
        "--data",
        s(&data),
        "--split",
        "test",
        "--json",
        s(&json),
    ]);
    assert!(ok, "{out}{err}");
    for column in ["BLEU-4", "F1", "mF1", "cannot turn left", "attention grounding"] {
        assert!(out.contains(column), "no {column} in\n{out}");
    }
    let report: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
    assert!(report["reasons"]["f1"].as_f64().is_some() && report["grounding"]["pointing"].as_f64().is_some());
    // Beam search from the command line; a width of 0 is refused.
    let (ok, out, err) = ria(&[
        "eval",
        "--weights",
        s(&run.join("model.safetensors")),
        "--data",
        s(&data),
        "--beam",
        "3",
        "--json",
        s(&json),
    ]);
    assert!(ok && out.contains("BLEU-4"), "{out}{err}");
    let report: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
    assert_eq!(report["beam"], 3);
    let (ok, _, err) =
        ria(&["eval", "--weights", s(&run.join("model.safetensors")), "--data", s(&data), "--beam", "0"]);
    assert!(!ok && err.contains("--beam must be at least 1"), "{err}");

    // Explanations: one figure per image, an HTML report with the labels marked.
    let exp = dir("explain");
    let image = data.join("lastframe/data/synthetic_000001.jpg");
    let (ok, out, err) = ria(&[
        "explain",
        "--weights",
        s(&run.join("model.safetensors")),
        "--data",
        s(&data),
        "--count",
        "3",
        "--out",
        s(&exp),
        s(&image),
    ]);
    assert!(ok, "{out}{err}");
    let html = std::fs::read_to_string(exp.join("report.html")).unwrap();
    assert_eq!(html.matches("<figure>").count(), 4);
    let figures = std::fs::read_dir(&exp)
        .unwrap()
        .filter(|e| e.as_ref().unwrap().path().extension().is_some_and(|x| x == "png"))
        .count();
    assert_eq!(figures, 4);
    assert!(out.contains("synthetic_000001.jpg:"), "{out}");
    let (ok, _, err) = ria(&["explain", "--weights", s(&run.join("model.safetensors")), "--out", s(&exp), s(&image)]);
    assert!(!ok && err.contains("exists: pass --force"), "{err}");
    for d in [data, run, exp] {
        std::fs::remove_dir_all(d).unwrap();
    }
}

#[test]
fn bad_settings_are_refused_with_a_clear_message() {
    let data = dir("bad-data");
    assert!(ria(&["generate", "--out", s(&data), "--count", "6", "--size", "64x96"]).0);
    let out = dir("bad-run");
    let cases: [(&[&str], &str); 7] = [
        (&["--batch-size", "0"], "--batch-size 0: must be at least 1"),
        (&["--batch-size", "-3"], "--batch-size -3: must be at least 1"),
        (&["--epochs", "0"], "--epochs 0: must be at least 1"),
        (&["--lr", "-0.1"], "--lr -0.1: the learning rate must be positive"),
        (&["--arch", "vgg"], "unknown architecture \"vgg\""),
        (&["--optimizer", "rmsprop"], "--optimizer rmsprop"),
        (&["--size", "10x10"], "expected HEIGHTxWIDTH"),
    ];
    for (extra, expect) in cases {
        let mut args = vec!["train", "--data", s(&data), "--out", s(&out)];
        args.extend(extra);
        let (ok, _, err) = ria(&args);
        assert!(!ok && err.contains(expect), "{extra:?}: {err}");
    }
    let (ok, _, err) = ria(&["train", "--data", "/no/such/folder", "--out", s(&out), "--force"]);
    assert!(!ok && err.contains("/no/such/folder/train_25k_images_actions.json: missing"), "{err}");
    let (ok, _, err) = ria(&["eval", "--weights", "/no/model.safetensors", "--data", s(&data)]);
    assert!(!ok && err.contains("/no/model.safetensors"), "{err}");
    let (ok, _, err) = ria(&["generate", "--out", s(&data), "--count", "6"]);
    assert!(!ok && err.contains("not empty: pass --force"), "{err}");
    std::fs::remove_dir_all(&data).unwrap();
    let _ = std::fs::remove_dir_all(&out);
}

#[test]
fn a_frozen_encoder_trains_the_decoder_alone_on_cached_features() {
    let data = dir("frozen-data");
    assert!(ria(&["generate", "--out", s(&data), "--count", "30", "--size", "64x96", "--seed", "8"]).0);
    let tensors = |run: &Path| -> Vec<(String, Vec<f32>)> {
        ria::weights::read_tensors(&run.join("model.safetensors"))
            .unwrap()
            .into_iter()
            .map(|(n, t)| (n, t.data))
            .collect()
    };
    let mut runs = Vec::new();
    for epochs in ["1", "2"] {
        let run = dir(&format!("frozen-{epochs}"));
        let mut args = vec!["train", "--data", s(&data), "--out", s(&run), "--epochs", epochs, "--freeze-encoder"];
        args.extend(TINY);
        let (ok, out, err) = ria(&args);
        assert!(ok, "{out}{err}");
        assert!(err.contains("feature cache:"), "{err}");
        assert!(run.join("cache/train_00000.safetensors").is_file(), "no feature shard");
        runs.push(run);
    }
    let (one, two) = (tensors(&runs[0]), tensors(&runs[1]));
    let mut decoder_moved = false;
    for ((name, a), (_, b)) in one.iter().zip(&two) {
        if name.starts_with("encoder.") {
            assert_eq!(a, b, "{name} changed although the encoder is frozen");
        } else if a != b {
            decoder_moved = true;
        }
    }
    assert!(decoder_moved, "the decoder did not train");
    for d in runs.into_iter().chain([data]) {
        std::fs::remove_dir_all(d).unwrap();
    }
}
