//! Golden bits: small deterministic training runs whose final weights' digests are
//! recorded here. Any change that moves one bit of training (a kernel's order of
//! summation, a fused op, an initialization, the data pipeline) fails this test; the
//! change then re-makes the shipped weights and their figures in the same commit
//! (weights/README.md), and records the new digests with the reason in its message.
//!
//! Each run is repeated with the project's own kernels capped to AVX2 and to baseline
//! x86-64 (`RIA_SIMD`): one digest serves every level, as the kernels promise. faer's
//! products are not capped by `RIA_SIMD`; docs/performance.md says what is known of
//! their bits across CPUs.

use super::common::{fresh_dir, generate, s};
use std::path::Path;
use std::sync::OnceLock;

/// 40 frames of 64×96 (24 for training).
fn data() -> &'static Path {
    static DATA: OnceLock<std::path::PathBuf> = OnceLock::new();
    DATA.get_or_init(|| generate("golden-data", 40, "64x96", 3))
}

/// FNV-1a over every tensor's name and its values' bits, in the file's order.
fn digest(model: &Path) -> u64 {
    let tensors = ria::weights::read_tensors(model).expect("the run's model");
    let mut bytes = Vec::new();
    for (name, t) in tensors {
        bytes.extend(name.as_bytes());
        bytes.extend(t.data.iter().flat_map(|v| v.to_bits().to_le_bytes()));
    }
    ria::models::seeded::fnv1a64(&bytes)
}

/// Trains `flags` into a fresh run with the kernels capped at `level` (None: the CPU's
/// widest); the digest of its final weights.
fn train(case: &str, level: Option<&str>, flags: &[&str]) -> u64 {
    let out = fresh_dir(&format!("golden-{case}-{}", level.unwrap_or("native")));
    let mut cmd = super::common::command();
    cmd.args(["train", "--data", s(data()), "--out", s(&out), "--seed", "5", "--epochs", "2", "--batch-size", "6"]);
    cmd.args(["--max-train", "24", "--max-val", "6", "--size", "64x96", "--hidden", "16", "--embed", "8"]);
    cmd.args(flags).env("RIA_THREADS", "2");
    match level {
        Some(l) => cmd.env("RIA_SIMD", l),
        None => cmd.env_remove("RIA_SIMD"),
    };
    let run = cmd.output().expect("run ria train");
    assert!(run.status.success(), "{case}: {}", String::from_utf8_lossy(&run.stderr));
    let d = digest(&out.join("model.safetensors"));
    let _ = std::fs::remove_dir_all(&out);
    d
}

#[test]
fn small_training_runs_keep_their_recorded_bits() {
    let cases: [(&str, &[&str], u64); 3] = [
        (
            "mobilenet_v2, supervised attention, gate",
            &["--arch", "mobilenet_v2", "--width", "0.25", "--depth", "1", "--gate", "--attention-supervision", "1"],
            GOLDEN_MOBILENET,
        ),
        ("resnet50 ×8 channels", &["--arch", "resnet50", "--width", "8", "--depth", "1"], GOLDEN_RESNET),
        (
            "mobilenet_v2, frozen encoder, adam",
            &["--arch", "mobilenet_v2", "--width", "0.35", "--depth", "1", "--freeze-encoder", "--optimizer", "adam"],
            GOLDEN_FROZEN,
        ),
    ];
    let mut found = Vec::new();
    for (case, flags, golden) in cases {
        for level in [None, Some("avx2"), Some("baseline")] {
            let d = train(case, level, flags);
            found.push(format!("{case} at {}: {d:#018x}", level.unwrap_or("the CPU's level")));
            assert_eq!(
                d,
                golden,
                "{case} at {level:?}: the final weights' bits moved; all digests so far:\n{}",
                found.join("\n")
            );
        }
    }
}

const GOLDEN_MOBILENET: u64 = 0x65498edf2a52ee57;
const GOLDEN_RESNET: u64 = 0xede0885ac2a8ddd6;
const GOLDEN_FROZEN: u64 = 0xa9071aa2cadedb9d;
