//! Helpers the command-line tests share: running the `ria` binary, fresh temporary
//! folders, and generating a small synthetic data set.
#![allow(dead_code)] // each test file uses some of these

use std::path::{Path, PathBuf};
use std::process::Command;

/// The small model the command-line tests train: MobileNetV2 ×0.25 with one block per
/// stage on 64×96 frames, d = 12, d_e = 8.
pub const TINY_MODEL: [&str; 12] =
    ["--arch", "mobilenet_v2", "--width", "0.25", "--depth", "1", "--size", "64x96", "--hidden", "12", "--embed", "8"];

/// The `ria` binary this test build made.
pub fn command() -> Command {
    Command::new(env!("CARGO_BIN_EXE_ria"))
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
