//! Helpers the command-line tests share: running the `ria` binary, fresh temporary
//! folders, and generating a small synthetic data set.
#![allow(dead_code)] // each test file uses some of these

use std::path::{Path, PathBuf};
use std::process::Command;
use std::sync::OnceLock;

/// The small model the command-line tests train: MobileNetV2 ×0.25 with one block per
/// stage on 64×96 frames, d = 12, d_e = 8.
pub const TINY_MODEL: [&str; 12] =
    ["--arch", "mobilenet_v2", "--width", "0.25", "--depth", "1", "--size", "64x96", "--hidden", "12", "--embed", "8"];

/// The `ria` binary of this build: `ria` in the folder above this test binary's
/// (target/<profile>/ beside target/<profile>/deps/). Cargo builds it for a `cargo test`
/// that selects an integration test (tests/bin.rs), not for `cargo test --lib`; a binary
/// older than a source file of the engine is refused, so that no test runs code other
/// than the code it was built with.
pub fn binary() -> &'static Path {
    static BINARY: OnceLock<PathBuf> = OnceLock::new();
    BINARY.get_or_init(|| {
        let exe = std::env::current_exe().expect("the test binary's path");
        let bin = exe.parent().and_then(Path::parent).expect("target/<profile>/deps").join("ria");
        let built = std::fs::metadata(&bin).and_then(|m| m.modified()).unwrap_or_else(|e| {
            panic!("{}: {e}; `cargo test --release` builds it (`--lib` alone does not)", bin.display())
        });
        let root = Path::new(env!("CARGO_MANIFEST_DIR"));
        let mut sources = vec![root.join("Cargo.toml"), root.join("Cargo.lock"), root.join("build.rs")];
        for dir in ["src", "kernels/src"] {
            rust_files(&root.join(dir), &mut sources);
        }
        for source in sources {
            let changed = std::fs::metadata(&source).and_then(|m| m.modified()).expect("a source file's time");
            assert!(
                changed <= built,
                "{} is older than {}: run `cargo test --release` (without --lib), which builds it again",
                bin.display(),
                source.display()
            );
        }
        bin
    })
}

/// Every `.rs` file under `dir`, into `out`.
pub fn rust_files(dir: &Path, out: &mut Vec<PathBuf>) {
    for entry in std::fs::read_dir(dir).expect("a source folder") {
        let path = entry.expect("a source folder's entry").path();
        if path.is_dir() {
            rust_files(&path, out);
        } else if path.extension().is_some_and(|e| e == "rs") {
            out.push(path);
        }
    }
}

/// A command running [`binary`].
pub fn command() -> Command {
    Command::new(binary())
}

/// Runs `ria` with `args`: (succeeded, stdout, stderr).
pub fn ria(args: &[&str]) -> (bool, String, String) {
    let out = command().args(args).output().expect("run ria");
    (
        out.status.success(),
        String::from_utf8_lossy(&out.stdout).into_owned(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

/// A path in the temporary folder, unique to this process and `name`, emptied.
pub fn fresh_dir(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("ria-test-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    d
}

pub fn s(p: &Path) -> &str {
    p.to_str().expect("temporary paths are UTF-8")
}

/// `ria generate` into a fresh folder; panics with ria's message if it fails.
pub fn generate(name: &str, count: usize, size: &str, seed: u64) -> PathBuf {
    let d = fresh_dir(name);
    let (ok, out, err) =
        ria(&["generate", "--out", s(&d), "--count", &count.to_string(), "--size", size, "--seed", &seed.to_string()]);
    assert!(ok, "{out}{err}");
    d
}

/// A model configuration with the six reasons' vocabulary: the encoder, hidden and
/// embedding sizes, the gate, the input size.
pub fn six_reason_config(
    encoder: ria::models::EncoderConfig,
    hidden: usize,
    embed: usize,
    gate: bool,
    (image_h, image_w): (usize, usize),
) -> ria::models::ModelConfig {
    ria::models::ModelConfig {
        encoder,
        hidden,
        embed,
        gate,
        init_state: Default::default(),
        tokens: ria::data::reasons::Vocabulary::new(ria::data::reasons::ReasonSet::Six).tokens,
        image_h,
        image_w,
    }
}

/// A small ResNet and a small MobileNetV2 (few blocks and channels), for tests that run
/// both encoders through forward and backward.
pub fn small_encoder_configs() -> [ria::models::EncoderConfig; 2] {
    use ria::models::{EncoderConfig, MobileNetV2Config, ResNetConfig};
    [
        EncoderConfig::ResNet(ResNetConfig { layers: [1, 2, 1, 1], width: 8, output_stride: 32 }),
        EncoderConfig::MobileNetV2(MobileNetV2Config { width: 0.35, max_repeats: Some(2), output_stride: 32 }),
    ]
}

/// A scalar to differentiate: the mean of y ⊙ w, w uniform in ±1 (a fixed seed).
pub fn weighted_mean(tape: &mut ria::tape::Tape<'_, f32>, y: ria::tape::Var) -> ria::tape::Var {
    let shape = tape.shape(y).clone();
    let w = tape.input(ria::nn::init::uniform::<f32>(shape.clone(), -1.0, 1.0, &mut ria::rng::Rng::new(11)));
    let weighted = tape.mul(y, w);
    let flat = tape.reshape(weighted, [shape.numel()]);
    tape.mean(flat, 0)
}
