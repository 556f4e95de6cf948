//! A resumed run is bound to its data (src/train/fingerprint.rs): edited labels, frames
//! gone or rewritten are refused by `--resume`, naming what changed and how to start
//! afresh, with the run left as it was; on the data it began with, it resumes.

use super::common::{generate, ria, s, TINY_MODEL};
use std::path::Path;

fn resume(run: &Path, epochs: usize) -> (bool, String) {
    let (ok, out, err) = ria(&["train", "--resume", s(run), "--epochs", &epochs.to_string()]);
    (ok, out + &err)
}

#[test]
fn resume_refuses_data_that_changed_and_names_the_change() {
    let data = generate("resume-data", 80, "64x96", 6);
    let run = data.with_extension("run");
    let mut args = vec!["train", "--data", s(&data), "--out", s(&run), "--epochs", "1", "--force"];
    args.extend(TINY_MODEL);
    let (ok, out, err) = ria(&args);
    assert!(ok, "{out}{err}");
    let state = std::fs::read(run.join("state.safetensors")).unwrap();
    let config = std::fs::read(run.join("config.json")).unwrap();

    // An edited label.
    let labels = data.join("train_25k_images_reasons.json");
    let original = std::fs::read(&labels).unwrap();
    let mut edited: serde_json::Value = serde_json::from_slice(&original).unwrap();
    let first = &mut edited[0]["reason"][0];
    *first = serde_json::Value::from(1 - first.as_i64().unwrap());
    std::fs::write(&labels, edited.to_string()).unwrap();
    let (ok, said) = resume(&run, 2);
    assert!(!ok, "{said}");
    assert!(
        said.contains("the data changed since this run began (train_25k_images_reasons.json was edited)"),
        "{said}"
    );
    assert!(said.contains("start afresh with --force"), "{said}");
    std::fs::write(&labels, &original).unwrap();

    // A frame gone (its labels kept: the loader skips a missing image), moved away and
    // back (a move keeps its time).
    let frames = data.join("lastframe/data");
    let frame = std::fs::read_dir(&frames).unwrap().flatten().map(|e| e.path()).min().unwrap();
    let away = data.join("away.jpg");
    std::fs::rename(&frame, &away).unwrap();
    let (ok, said) = resume(&run, 2);
    let name = frame.file_name().unwrap().to_str().unwrap();
    assert!(!ok && said.contains(&format!("1 frame gone ({name})")), "{said}");
    assert_eq!(std::fs::read(run.join("state.safetensors")).unwrap(), state, "a refused resume changes nothing");
    assert_eq!(std::fs::read(run.join("config.json")).unwrap(), config);
    std::fs::rename(&away, &frame).unwrap();

    // The data it began on: it resumes.
    let (ok, said) = resume(&run, 2);
    assert!(ok && said.contains("epoch 2/2"), "{said}");

    // The same bytes written again: its time changed, so it is another file.
    let bytes = std::fs::read(&frame).unwrap();
    std::thread::sleep(std::time::Duration::from_millis(20));
    std::fs::write(&frame, &bytes).unwrap();
    let (ok, said) = resume(&run, 3);
    assert!(!ok && said.contains(&format!("1 frame rewritten (size or time) ({name})")), "{said}");
    std::fs::remove_dir_all(&run).unwrap();
    std::fs::remove_dir_all(&data).unwrap();
}
