//! A run folder's files on arbitrary bytes (what `--resume` and `ria inspect` read): the
//! input is split at NUL bytes into config.json, metrics.jsonl and state.safetensors,
//! written to a folder of this process's own, and reading the run's settings and
//! inspecting the folder must give an error or a report, never panic.
//! Seeds: fuzz/seeds/run_folder (the three files of a small run, NUL-separated).
#![no_main]

use libfuzzer_sys::fuzz_target;

fuzz_target!(|bytes: &[u8]| {
    let dir = std::env::temp_dir().join(format!("ria-fuzz-run-{}", std::process::id()));
    let _ = std::fs::create_dir_all(&dir);
    let mut parts = bytes.splitn(3, |&b| b == 0);
    for name in ["config.json", "metrics.jsonl", "state.safetensors"] {
        let path = dir.join(name);
        match parts.next() {
            Some(part) => std::fs::write(&path, part).expect("the fuzz folder is writable"),
            None => {
                let _ = std::fs::remove_file(&path);
            }
        }
    }
    let _ = ria::train::config::TrainConfig::of_run(&dir);
    let _ = ria::inspect::inspect_run(&dir);
});
