//! Nothing lost: a training run killed at any moment (SIGKILL) or interrupted (Ctrl-C,
//! SIGINT) and resumed ends with the same weights, bit for bit, as one that ran through;
//! and the thread count does not change them either.

use super::common;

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

/// Waits until the run folder's lock names `pid` (the child holds the folder) and its
/// config.json is written (the run is past its checks), or fails.
fn wait_for_lock(out: &Path, pid: u32, child: &mut std::process::Child) {
    let start = Instant::now();
    let needle = format!("pid {pid} ");
    while start.elapsed() < Duration::from_secs(120) {
        let locked = std::fs::read_to_string(out.join(".lock")).map(|t| t.contains(&needle)).unwrap_or(false);
        if locked && out.join("config.json").exists() {
            return;
        }
        assert!(child.try_wait().unwrap().is_none(), "the first run ended before it held its folder");
        std::thread::sleep(Duration::from_millis(5));
    }
    panic!("the first run never locked {}", out.display());
}

/// A child process killed (SIGKILL) when dropped: a failing test leaves no run behind.
struct Killed(std::process::Child);

impl Drop for Killed {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

/// Runs `ria args` for at most 30 s: (succeeded, stderr); a run still going then is
/// killed and reported as such (a second writer that was not refused would run on).
fn run_for_at_most_30s(args: &[&str]) -> (bool, String) {
    let mut child = Killed(ria().args(args).stdout(Stdio::null()).stderr(Stdio::piped()).spawn().unwrap());
    let start = Instant::now();
    while start.elapsed() < Duration::from_secs(30) {
        if let Some(status) = child.0.try_wait().unwrap() {
            let mut err = String::new();
            std::io::Read::read_to_string(child.0.stderr.as_mut().unwrap(), &mut err).unwrap();
            return (status.success(), err);
        }
        std::thread::sleep(Duration::from_millis(10));
    }
    (true, "still running after 30 s: it was not refused".into())
}

/// One writer per run folder: while a run holds its folder (one process, and rank 0 of
/// two simulated ranks), a second `--resume` and a `--force` run of the same folder are
/// refused at once, naming the holder's pid, and change nothing; once the holder is
/// killed (SIGKILL: the OS drops its lock), `--resume` runs.
#[test]
fn a_run_folder_has_one_writer() {
    let data = data("lock-data");
    for ranks in [None, Some("2")] {
        let out = dir(&format!("lock-run-{}", ranks.unwrap_or("1")));
        let mut args = train_args(&data, &out);
        args[6] = "100000"; // --epochs: the holder runs until it is killed
        if let Some(n) = ranks {
            args.extend(["--simulate-ranks", n]);
        }
        let mut holder = Killed(ria().args(&args).stdout(Stdio::null()).stderr(Stdio::null()).spawn().unwrap());
        let pid = holder.0.id();
        wait_for_lock(&out, pid, &mut holder.0);
        let listing = |d: &Path| {
            let mut names: Vec<String> =
                std::fs::read_dir(d).unwrap().flatten().map(|e| e.file_name().to_string_lossy().into_owned()).collect();
            names.sort();
            names
        };
        let config_before = std::fs::read(out.join("config.json")).unwrap();
        let mut forced = train_args(&data, &out);
        forced.push("--force");
        for (what, second) in [("--resume", vec!["train", "--resume", s(&out)]), ("--force", forced)] {
            let (ok, err) = run_for_at_most_30s(&second);
            assert!(!ok, "{what} ran beside the holder: {err}");
            assert!(err.contains(&format!("is in use by ria (pid {pid} on host")), "{what}: {err}");
        }
        assert_eq!(std::fs::read(out.join("config.json")).unwrap(), config_before, "a refused run wrote config.json");
        assert!(listing(&out).iter().all(|n| !n.starts_with("tmp")), "{:?}", listing(&out));
        drop(holder); // SIGKILL
        let o = ria().args(["train", "--resume", s(&out), "--epochs", "1"]).output().unwrap();
        assert!(o.status.success(), "--resume after the holder was killed: {}", String::from_utf8_lossy(&o.stderr));
        std::fs::remove_dir_all(&out).unwrap();
    }
    std::fs::remove_dir_all(&data).unwrap();
}

/// Readers take no lock: every file a run writes is renamed into place whole. While a
/// run writes a checkpoint at every epoch, a reader parses `state.safetensors` and
/// `model.safetensors` in a loop for 4 s: every read succeeds, and it sees several
/// versions of each (the reads did race the writes).
#[test]
fn a_reader_never_sees_a_torn_checkpoint() {
    let data = data("torn-data");
    let out = dir("torn-run");
    let mut args = train_args(&data, &out);
    args[6] = "100000"; // --epochs: runs until it is killed
    let mut writer = Killed(ria().args(&args).stdout(Stdio::null()).stderr(Stdio::null()).spawn().unwrap());
    let pid = writer.0.id();
    wait_for_lock(&out, pid, &mut writer.0);
    wait_for_lines(&out.join("metrics.jsonl"), 1, &mut writer.0);
    let mut seen = [std::collections::HashSet::new(), std::collections::HashSet::new()];
    let mut reads = 0;
    let start = Instant::now();
    while start.elapsed() < Duration::from_secs(4) {
        for (k, name) in ["state.safetensors", "model.safetensors"].iter().enumerate() {
            let tensors = ria::weights::read_tensors(&out.join(name))
                .unwrap_or_else(|e| panic!("read {name} while the run writes it: {e}"));
            let bits: Vec<u32> = tensors.iter().flat_map(|(_, t)| t.data.iter().map(|v| v.to_bits())).collect();
            seen[k].insert(ria::rng::fnv1a64(bytemuck::cast_slice(&bits)));
            reads += 1;
        }
    }
    assert!(writer.0.try_wait().unwrap().is_none(), "the run ended while it was read");
    drop(writer);
    assert!(seen.iter().all(|s| s.len() >= 3), "{reads} reads saw only {:?} versions", seen.map(|s| s.len()));
    std::fs::remove_dir_all(&out).unwrap();
    std::fs::remove_dir_all(&data).unwrap();
}

/// A run stopped between its finished state's write and model.safetensors' (the copy,
/// then its familiarity stamp) leaves an older copy beside a finished state: `--resume`
/// writes the finished weights and statistics again instead of calling the stale copy
/// finished (found by a SIGKILL that landed there under load).
#[test]
fn resuming_a_finished_run_restores_a_stale_model_copy() {
    let data = data("stale-copy-data");
    let reference = run_through(&data, "stale-copy-ref", "2");
    let out = run_through(&data, "stale-copy", "2");
    // The copy as it stood after epoch 1 of another run: other weights, no stamp.
    let early = dir("stale-copy-early");
    let mut args = train_args(&data, &early);
    args[6] = "1";
    assert!(ria().args(&args).output().unwrap().status.success());
    let (model, store) = ria::models::RiaModel::load(&early.join("model.safetensors")).unwrap();
    model.save(&store, &out.join("model.safetensors")).unwrap();
    assert!(weights(&out) != weights(&reference));
    let said =
        |o: &std::process::Output| String::from_utf8_lossy(&o.stdout).to_string() + &String::from_utf8_lossy(&o.stderr);
    let o = ria().args(["train", "--resume", s(&out)]).output().unwrap();
    assert!(said(&o).contains("written again") && said(&o).contains("nothing to train"), "{}", said(&o));
    assert!(weights(&out) == weights(&reference), "the stale copy stayed");
    let fam = ria::familiarity::Familiarity::of_checkpoint(&out.join("model.safetensors")).unwrap();
    assert!(fam.is_some(), "the familiarity stamp is back");
    // A finished run whose copy is right is left as it is.
    let o = ria().args(["train", "--resume", s(&out)]).output().unwrap();
    assert!(!said(&o).contains("written again"), "{}", said(&o));
    for d in [reference, out, early, data] {
        std::fs::remove_dir_all(d).unwrap();
    }
}
