//! Common mistakes, one or more per command, each answered by a message that names the
//! file or flag at fault and what to do: a wrong path, a file of the wrong kind, a
//! checkpoint of the other architecture, an environment variable that is no number,
//! data without masks.

use super::common;

use common::{fresh_dir as dir, ria, s};
use std::path::{Path, PathBuf};

const TINY: [&str; 12] = common::TINY_MODEL;

/// A small data set with masks and a one-epoch MobileNetV2 run on it.
fn data_and_run(name: &str) -> (PathBuf, PathBuf) {
    let data = common::generate(&format!("{name}-data"), 30, "64x96", 4);
    let run = dir(&format!("{name}-run"));
    let mut args = vec!["train", "--data", s(&data), "--out", s(&run), "--epochs", "1"];
    args.extend(TINY);
    let (ok, out, err) = ria(&args);
    assert!(ok, "{out}{err}");
    (data, run)
}

fn refused(args: &[&str], needles: &[&str]) -> String {
    let (ok, out, err) = ria(args);
    assert!(!ok, "`ria {}` succeeded: {out}", args.join(" "));
    for n in needles {
        assert!(err.contains(n), "`ria {}`: {err:?} does not say {n:?}", args.join(" "));
    }
    err
}

#[test]
fn weights_of_the_wrong_kind_say_what_they_are_and_what_to_give() {
    let (data, run) = data_and_run("kinds");
    let state = run.join("state.safetensors");
    refused(&["eval", "--weights", s(&state), "--data", s(&data)], &["a run's training state", "model.safetensors"]);
    let json = run.join("config.json");
    refused(
        &["explain", "--weights", s(&json), s(&data)],
        &["config.json", "not a safetensors file: it begins with text"],
    );
    // A run folder stands for its model.
    let (ok, out, err) = ria(&["eval", "--weights", s(&run), "--data", s(&data)]);
    assert!(ok && out.contains("BLEU-4"), "{out}{err}");
    refused(&["eval", "--weights", s(&data), "--data", s(&data)], &["is a folder without model.safetensors"]);
    refused(
        &["eval", "--weights", s(&run.join("missing.safetensors")), "--data", s(&data)],
        &["missing.safetensors", "No such file"],
    );
    // A MobileNetV2 checkpoint for a ResNet50 run: the same message every time.
    let other = dir("kinds-resnet");
    let mut args = vec!["train", "--data", s(&data), "--out", s(&other), "--epochs", "1", "--weights", s(&run)];
    args.extend([
        "--arch", "resnet50", "--width", "8", "--depth", "1", "--size", "64x96", "--hidden", "12", "--embed", "8",
    ]);
    let first =
        refused(&args, &["this checkpoint's encoder is a MobileNetV2, the model's a ResNet50", "--arch mobilenet_v2"]);
    for _ in 0..3 {
        assert_eq!(refused(&args, &[]), first, "another message on another run");
    }
    assert!(!other.exists(), "a refused run left its folder");
    std::fs::remove_dir_all(&run).unwrap();
    std::fs::remove_dir_all(&data).unwrap();
}

#[test]
fn flags_and_the_environment_are_refused_by_name() {
    let data = common::generate("flags-data", 10, "64x96", 2);
    let out = dir("flags-run");
    let base = ["train", "--data", s(&data), "--out", s(&out), "--epochs", "1"];
    let train = |extra: [&'static str; 2]| [&base[..], &extra[..]].concat();
    refused(&train(["--attention-supervision", "-1"]), &["--attention-supervision -1: must be zero or positive"]);
    refused(&train(["--clip", "-2"]), &["--clip -2: must be zero or positive"]);
    refused(&train(["--lr", "-1"]), &["--lr -1: the learning rate must be positive"]);
    // A sanity model with the sanity checks off would be ignored: refused.
    let weights = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("weights/demo.safetensors");
    let audit = ["audit", "--weights", s(&weights), "--data", s(&data), "--sanity-count", "0"];
    refused(&[&audit[..], &["--sanity-reference", s(&weights)]].concat(), &["--sanity-count 0 turns off"]);
    refused(&[&audit[..], &["--sanity-label-randomized", s(&weights)]].concat(), &["--sanity-count 0 turns off"]);
    // The flag beats the variable; a bad variable is named as the variable.
    let with_env = |args: &[&str]| {
        let o = common::command().env("RIA_THREADS", "abc").args(args).output().unwrap();
        (o.status.success(), String::from_utf8_lossy(&o.stderr).into_owned())
    };
    let summary = ["summary", "--arch", "mobilenet_v2", "--width", "0.25", "--depth", "1", "--input", "64x96"];
    let (ok, err) = with_env(&[&["--threads", "1"][..], &summary].concat());
    assert!(ok, "--threads 1 did not beat RIA_THREADS=abc: {err}");
    let (ok, err) = with_env(&summary);
    assert!(!ok && err.contains("RIA_THREADS=abc: not a thread count"), "{err}");
    // Without --out, training says where it writes (the data is missing here, so it
    // stops right after).
    refused(
        &["train", "--data", s(&out.join("nowhere"))],
        &["run folder: runs/ria (the default; --out DIR names another)", "nowhere"],
    );
    std::fs::remove_dir_all(&data).unwrap();
}

#[test]
fn trace_says_what_it_wrote_and_writes_before_it_prints() {
    let (data, run) = data_and_run("trace");
    let image = first_image(&data);
    let (ok, out, err) = ria(&["trace", "--weights", s(&run), "--image", s(&image)]);
    assert!(ok && out.contains("nothing written (--out FILE keeps them"), "{out}{err}");
    // A reader that stops at once (stdout closed): the file is written all the same.
    let file = run.join("trace.safetensors");
    let mut child = common::command()
        .args(["trace", "--weights", s(&run), "--image", s(&image), "--out", s(&file)])
        .stdout(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    drop(child.stdout.take());
    let _ = child.wait().unwrap();
    assert!(ria::weights::read_tensors(&file).unwrap().len() > 10, "the trace file was not written whole");
    refused(&["trace", "--weights", s(&run), "--image", s(&data.join("no.png"))], &["no.png"]);
    std::fs::remove_dir_all(&run).unwrap();
    std::fs::remove_dir_all(&data).unwrap();
}

#[test]
fn an_audit_without_masks_says_grounding_was_not_measured() {
    let (data, run) = data_and_run("nomask");
    std::fs::remove_dir_all(data.join("masks")).unwrap();
    let (ok, out, err) = ria(&["audit", "--weights", s(&run), "--data", s(&data)]);
    assert!(ok, "{out}{err}");
    assert!(out.contains("grounding: not measured (the data set has no reason masks"), "{out}");
    refused(&["audit", "--weights", s(&run), "--data", s(&data.join("absent"))], &["absent"]);
    std::fs::remove_dir_all(&run).unwrap();
    std::fs::remove_dir_all(&data).unwrap();
}

fn first_image(data: &Path) -> PathBuf {
    let mut frames: Vec<PathBuf> = std::fs::read_dir(data.join("lastframe").join("data"))
        .unwrap()
        .flatten()
        .map(|e| e.path())
        .filter(|p| p.extension().is_some_and(|e| e == "jpg"))
        .collect();
    frames.sort();
    frames.remove(0)
}
