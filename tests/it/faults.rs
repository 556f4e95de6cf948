//! Faults of the machine, made real: a disk that fills up in mid-run (a file-size limit
//! everywhere, and a tmpfs too small for the second checkpoint where the test may mount
//! one) and a run folder that cannot be written. Each stops with an error naming the
//! file or folder, leaves what was there intact, and the run resumes to the weights of
//! one that never failed.

use super::common;

use common::{command as ria, fresh_dir as dir, s};
use std::os::unix::process::CommandExt;
use std::path::{Path, PathBuf};
use std::process::{Command, Output};

fn train(data: &Path, out: &Path, epochs: &str) -> Vec<String> {
    let mut args: Vec<String> =
        ["train", "--data", s(data), "--out", s(out), "--epochs", epochs].map(String::from).to_vec();
    args.extend(common::TINY_MODEL.map(String::from));
    args.extend(["--batch-size", "4", "--optimizer", "adam", "--max-val", "8"].map(String::from));
    args
}

fn resume(out: &Path, epochs: &str) -> Vec<String> {
    ["train", "--resume", s(out), "--epochs", epochs].map(String::from).to_vec()
}

fn ria_run(args: &[String]) -> Output {
    ria().args(args).output().unwrap()
}

fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

/// Every tensor of the run's latest weights, by name.
fn weights(run: &Path) -> Vec<(String, Vec<u32>)> {
    tensors(&run.join("model.safetensors"))
}

/// Every tensor of a safetensors file by name, as bits (a checkpoint's metadata holds
/// each epoch's seconds, so two runs' files differ byte-wise).
fn tensors(file: &Path) -> Vec<(String, Vec<u32>)> {
    ria::weights::read_tensors(file)
        .unwrap()
        .into_iter()
        .map(|(n, t)| (n, t.data.iter().map(|v| v.to_bits()).collect()))
        .collect()
}

/// The epochs metrics.jsonl lists.
fn logged_epochs(run: &Path) -> Vec<u64> {
    std::fs::read_to_string(run.join("metrics.jsonl"))
        .unwrap()
        .lines()
        .map(|l| serde_json::from_str::<serde_json::Value>(l).unwrap()["epoch"].as_u64().unwrap())
        .collect()
}

/// Names of the temporary files an atomic write leaves if it is not cleaned up.
fn temporaries(run: &Path) -> Vec<String> {
    std::fs::read_dir(run)
        .unwrap()
        .flatten()
        .map(|e| e.file_name().to_string_lossy().into_owned())
        .filter(|n| n.contains(".tmp-") || n.contains("write-probe"))
        .collect()
}

/// The space the folder's files take on a tmpfs (whole 4 KiB pages).
fn pages(run: &Path) -> u64 {
    std::fs::read_dir(run).unwrap().flatten().map(|e| e.metadata().unwrap().len().div_ceil(4096) * 4096).sum()
}

fn is_root() -> bool {
    // SAFETY: geteuid has no preconditions.
    unsafe { libc::geteuid() == 0 }
}

/// A mount made for a test, unmounted when dropped.
struct Mounted(PathBuf);

impl Mounted {
    fn new(args: &[&str], at: &Path) -> Option<Mounted> {
        let ok = Command::new("mount").args(args).arg(at).status().map(|s| s.success()).unwrap_or(false);
        ok.then(|| Mounted(at.to_path_buf()))
    }
}

impl Drop for Mounted {
    fn drop(&mut self) {
        let _ = Command::new("umount").arg(&self.0).status();
    }
}

/// A disk that fills up during the second epoch. The run stops with an error naming the
/// checkpoint and what the OS said; the epoch-1 checkpoint stays byte for byte, no
/// temporary file is left, metrics.jsonl lists only the epoch the state holds; once
/// there is room, `--resume` ends with the weights of a run that never failed, each
/// epoch logged once.
///
/// Two faults: a file-size limit (`RLIMIT_FSIZE` of the epoch-1 state's size: the
/// epoch-2 state, whose history is one epoch longer, does not fit; "File too large"),
/// which needs no privilege; and, where the test may mount (as root), a real tmpfs sized
/// for epoch 1 and half a checkpoint more ("No space left on device").
#[test]
fn a_full_disk_stops_at_the_checkpoint_and_resume_ends_as_if_nothing_failed() {
    let data = common::generate("full-data", 40, "64x96", 11);
    let reference = dir("full-ref");
    let o = ria_run(&train(&data, &reference, "2"));
    assert!(o.status.success(), "{}", stderr(&o));

    // The file-size limit.
    let out = dir("full-limit");
    let o = ria_run(&train(&data, &out, "1"));
    assert!(o.status.success(), "{}", stderr(&o));
    let state = out.join("state.safetensors");
    let epoch1 = std::fs::read(&state).unwrap();
    let epoch1_tensors = tensors(&state);
    let epoch1_pages = pages(&out);
    let limit = epoch1.len() as u64;
    let mut limited = ria();
    limited.args(resume(&out, "2"));
    // SAFETY: setrlimit between fork and exec touches no memory of the parent.
    unsafe {
        limited.pre_exec(move || {
            let r = libc::rlimit { rlim_cur: limit, rlim_max: limit };
            if libc::setrlimit(libc::RLIMIT_FSIZE, &r) == 0 {
                Ok(())
            } else {
                Err(std::io::Error::last_os_error())
            }
        });
    }
    let o = limited.output().unwrap();
    let err = stderr(&o);
    assert!(!o.status.success(), "the run went on past a write it could not make: {err}");
    assert!(err.contains(&format!("writing {}: File too large", state.display())), "{err}");
    assert!(std::fs::read(&state).unwrap() == epoch1, "the epoch-1 checkpoint changed");
    assert_eq!(temporaries(&out), Vec::<String>::new());
    assert_eq!(logged_epochs(&out), [1], "metrics.jsonl shows an epoch the state does not hold");
    let o = ria_run(&resume(&out, "2"));
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(weights(&out) == weights(&reference), "resumed after the failed write: weights differ");
    assert_eq!(logged_epochs(&out), [1, 2]);
    let saved = ria::train::config::TrainConfig::of_run(&out).unwrap();
    assert_eq!(saved.epochs, 2, "config.json records the epoch count --resume raised it to");

    // A tmpfs too small for the second checkpoint.
    if !is_root() {
        eprintln!("full-disk test: not root, so no tmpfs is mounted; the file-size limit stood in for it");
    } else {
        let at = dir("full-tmpfs");
        std::fs::create_dir_all(&at).unwrap();
        let size = format!("size={}", epoch1_pages + limit / 2);
        let Some(mounted) = Mounted::new(&["-t", "tmpfs", "-o", &size, "tmpfs"], &at) else {
            // A container without the right to mount: the file-size limit stood in.
            eprintln!("full-disk test: this machine refuses a tmpfs mount, so only the file-size limit was tried");
            for d in [at, out, reference, data] {
                std::fs::remove_dir_all(d).unwrap();
            }
            return;
        };
        let run_dir = at.join("run");
        let o = ria_run(&train(&data, &run_dir, "2"));
        let err = stderr(&o);
        let state = run_dir.join("state.safetensors");
        assert!(!o.status.success(), "a run on a full tmpfs succeeded: {err}");
        assert!(err.contains(&format!("writing {}: No space left on device", state.display())), "{err}");
        assert!(tensors(&state) == epoch1_tensors, "the epoch-1 checkpoint is not intact on the full disk");
        assert_eq!(temporaries(&run_dir), Vec::<String>::new());
        assert_eq!(logged_epochs(&run_dir), [1]);
        let grown = Command::new("mount").args(["-o", "remount,size=64m"]).arg(&at).status().unwrap();
        assert!(grown.success(), "remount the tmpfs larger");
        let o = ria_run(&resume(&run_dir, "2"));
        assert!(o.status.success(), "{}", stderr(&o));
        assert!(weights(&run_dir) == weights(&reference), "resumed on the grown tmpfs: weights differ");
        assert_eq!(logged_epochs(&run_dir), [1, 2]);
        drop(mounted);
        std::fs::remove_dir_all(&at).unwrap();
    }
    for d in [out, reference, data] {
        std::fs::remove_dir_all(d).unwrap();
    }
}

/// A run folder that cannot be written (chmod a-w, which root ignores; as root, a
/// read-only bind mount of the folder) is refused by `--resume` and `--force` at once,
/// before the data is read: the run's data has been moved away, and the error is about
/// the folder, not the data. Nothing in the folder changes.
#[test]
fn a_read_only_run_folder_is_refused_before_the_data_is_read() {
    let data = common::generate("ro-data", 20, "64x96", 3);
    let out = dir("ro-run");
    let o = ria_run(&train(&data, &out, "1"));
    assert!(o.status.success(), "{}", stderr(&o));
    let moved = dir("ro-data-moved");
    std::fs::rename(&data, &moved).unwrap();
    let listing = |d: &Path| {
        let mut files: Vec<(String, Vec<u8>)> = std::fs::read_dir(d)
            .unwrap()
            .flatten()
            .filter(|e| e.file_name() != ".lock") // it names its latest holder
            .map(|e| (e.file_name().to_string_lossy().into_owned(), std::fs::read(e.path()).unwrap()))
            .collect();
        files.sort();
        files
    };
    let before = listing(&out);
    let mut forced = train(&moved, &out, "1");
    forced.push("--force".into());
    let refused = |how: &str| {
        for (what, args) in [("--resume", &resume(&out, "2")), ("--force", &forced)] {
            let o = ria_run(args);
            let err = stderr(&o);
            assert!(!o.status.success(), "{what} ran in a {how} folder: {err}");
            assert!(
                err.contains(&format!("{}: the run folder cannot be written", out.display())),
                "{what} in a {how} folder was not refused at the folder: {err}"
            );
            assert!(!err.contains("ro-data"), "{what} in a {how} folder read the data first: {err}");
            assert!(listing(&out) == before, "{what} changed the {how} folder");
        }
    };
    if is_root() {
        // A read-only mount: the lock file cannot be opened for writing.
        let Some(bound) = Mounted::new(&["--bind", s(&out)], &out) else {
            // As root, chmod does not stop a write: without a mount nothing can be checked.
            eprintln!("read-only test: root on a machine that refuses a bind mount, so nothing was checked");
            for d in [out, moved] {
                std::fs::remove_dir_all(d).unwrap();
            }
            return;
        };
        let ro = Command::new("mount").args(["-o", "remount,bind,ro"]).arg(&out).status().unwrap();
        assert!(ro.success(), "remount the bound folder read-only");
        refused("read-only mounted");
        // The same with a writable lock file over it, as an earlier run's lock file
        // stays writable in a folder made read-only by chmod: the folder's own check.
        let lock_dir = dir("ro-lock");
        std::fs::create_dir_all(&lock_dir).unwrap();
        std::fs::write(lock_dir.join(".lock"), "").unwrap();
        let lock = Mounted::new(&["--bind", s(&lock_dir.join(".lock"))], &out.join(".lock"))
            .expect("bind-mount a writable lock file as root");
        refused("read-only mounted, its lock file writable,");
        drop(lock);
        drop(bound);
        std::fs::remove_dir_all(lock_dir).unwrap();
    } else {
        use std::os::unix::fs::PermissionsExt;
        std::fs::set_permissions(&out, std::fs::Permissions::from_mode(0o555)).unwrap();
        refused("read-only (chmod a-w)");
        std::fs::set_permissions(&out, std::fs::Permissions::from_mode(0o755)).unwrap();
    }
    for d in [out, moved] {
        std::fs::remove_dir_all(d).unwrap();
    }
}
