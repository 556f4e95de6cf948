//! Nothing lost: a training run killed at any moment (SIGKILL) or interrupted (Ctrl-C,
//! SIGINT) and resumed ends with the same weights, bit for bit, as one that ran through;
//! and the thread count does not change them either.

use crate::common;

use common::{command as ria, fresh_dir as dir, s};
use std::path::{Path, PathBuf};
use std::process::Stdio;
use std::time::{Duration, Instant};

/// A small data set, made once per test.
fn data(name: &str) -> PathBuf {
    common::generate(name, 80, "64x96", 11)
}

fn train_args<'a>(data: &'a Path, out: &'a Path) -> Vec<&'a str> {
    let mut args = vec!["train", "--data", s(data), "--out", s(out), "--epochs", "3"];
    args.extend(common::TINY_MODEL);
    args.extend(["--batch-size", "4", "--optimizer", "adam", "--gate", "--max-val", "8"]);
    args
}

/// Every tensor of the run's weights, by name (the file's bytes also hold metadata in
/// an order that is not fixed).
fn weights(run: &Path) -> Vec<(String, Vec<u32>)> {
    ria::weights::read_tensors(&run.join("model.safetensors"))
        .unwrap()
        .into_iter()
        .map(|(n, t)| (n, t.data.iter().map(|v| v.to_bits()).collect()))
        .collect()
}

fn run_through(data: &Path, name: &str, threads: &str) -> PathBuf {
    let out = dir(name);
    let o = ria().args(["--threads", threads]).args(train_args(data, &out)).output().unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let config: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("config.json")).unwrap()).unwrap();
    assert_eq!(config["max_val"], 8, "--max-val reaches the run's settings");
    assert_eq!(config["gate"], true);
    out
}

/// Waits until `path` holds at least `lines` lines or the child ends.
fn wait_for_lines(path: &Path, lines: usize, child: &mut std::process::Child) {
    let start = Instant::now();
    while start.elapsed() < Duration::from_secs(120) {
        if std::fs::read_to_string(path).map(|t| t.lines().count() >= lines).unwrap_or(false)
            || child.try_wait().unwrap().is_some()
        {
            return;
        }
        std::thread::sleep(Duration::from_millis(5));
    }
}

#[test]
fn killed_and_resumed_training_ends_with_the_same_weights() {
    let data = data("kill-data");
    let reference = run_through(&data, "kill-ref", "2");
    // Kill at a few moments: early in epoch 2, and later; each time resume to the end.
    for delay_ms in [0u64, 40, 150] {
        let out = dir(&format!("kill-{delay_ms}"));
        let mut child =
            ria().args(train_args(&data, &out)).stdout(Stdio::null()).stderr(Stdio::null()).spawn().unwrap();
        wait_for_lines(&out.join("metrics.jsonl"), usize::from(delay_ms > 0), &mut child);
        std::thread::sleep(Duration::from_millis(delay_ms));
        let _ = child.kill(); // SIGKILL, possibly before the first checkpoint
        let _ = child.wait();
        let o = ria().args(["train", "--resume", s(&out)]).output().unwrap();
        assert!(o.status.success(), "resume after a kill at +{delay_ms} ms: {}", String::from_utf8_lossy(&o.stderr));
        assert!(weights(&out) == weights(&reference), "weights differ after a kill at +{delay_ms} ms and resume");
        std::fs::remove_dir_all(&out).unwrap();
    }
    std::fs::remove_dir_all(&reference).unwrap();
    std::fs::remove_dir_all(&data).unwrap();
}

#[test]
fn interrupted_training_saves_a_checkpoint_and_resumes_exactly() {
    let data = data("int-data");
    let reference = run_through(&data, "int-ref", "2");
    let out = dir("int");
    let mut child = ria().args(train_args(&data, &out)).stdout(Stdio::null()).stderr(Stdio::piped()).spawn().unwrap();
    wait_for_lines(&out.join("metrics.jsonl"), 1, &mut child);
    std::thread::sleep(Duration::from_millis(30));
    // SAFETY: sending a signal to our own child process.
    unsafe {
        libc::kill(child.id() as i32, libc::SIGINT);
    }
    let o = child.wait_with_output().unwrap();
    let err = String::from_utf8_lossy(&o.stderr);
    if !o.status.success() {
        assert!(err.contains("interrupted") && err.contains("--resume"), "{err}");
    }
    let o = ria().args(["train", "--resume", s(&out)]).output().unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    assert!(weights(&out) == weights(&reference), "weights differ after Ctrl-C and resume");
    for d in [out, reference, data] {
        std::fs::remove_dir_all(d).unwrap();
    }
}

#[test]
fn training_gives_the_same_weights_on_one_and_two_threads() {
    let data = data("threads-data");
    let one = run_through(&data, "threads-1", "1");
    let two = run_through(&data, "threads-2", "2");
    assert!(weights(&one) == weights(&two), "1 and 2 threads trained different weights");
    for d in [one, two, data] {
        std::fs::remove_dir_all(d).unwrap();
    }
}
