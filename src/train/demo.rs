//! The demo's recipe: the scenes, the model and the schedule behind `ria demo` and
//! weights/demo.safetensors, for the command, the tests and the sweeps alike.

use super::config::{OptimizerKind, ScheduleKind, TrainConfig};
use crate::data::bddoia::SplitMode;
use crate::data::reasons::ReasonSet;
use crate::data::synthetic::{GenerateConfig, Preset};
use std::path::Path;

/// The shipped models the demo's sanity checks compare with (weights/README.md).
pub const REFERENCE: &str = "demo-reference.safetensors";
pub const PERMUTED: &str = "demo-permuted.safetensors";

/// The demo's frames: 128 × 224.
pub const FRAME: (usize, usize) = (128, 224);

/// The demo's model and schedule (also how weights/demo.safetensors was made).
pub fn demo_config(data: &Path, out: &Path, epochs: usize, seed: u64) -> TrainConfig {
    TrainConfig {
        data: data.to_path_buf(),
        out: out.to_path_buf(),
        arch: "mobilenet_v2".into(),
        width: Some(0.35),
        depth: Some(2),
        gate: true,
        image_h: FRAME.0,
        image_w: FRAME.1,
        hidden: 64,
        embed: 32,
        reasons: ReasonSet::Six,
        split: SplitMode::Official,
        epochs,
        batch_size: 16,
        optimizer: OptimizerKind::Adam,
        lr: 2e-3,
        // L2 weight decay 5e-4 (the authors' setting) and 10 epochs, the lr cut after
        // epoch 7: measured against no decay, 6 epochs, cut after 5 (weights/README.md).
        weight_decay: 5e-4,
        clip: 5.0,
        schedule: ScheduleKind::Step,
        step_size: 7,
        gamma: 0.3,
        max_val: Some(240),
        attention_reg: 0.1,
        // Attention supervised by the reason masks: without it, where the attention
        // points changes from seed to seed (docs/explain.md, weights/README.md).
        attention_supervision: 1.0,
        // Each counterfactual pair (ria generate --twins) in one batch: the frames differ
        // in one object and one reason, which keeps the other reasons still when a cause
        // goes (docs/explain.md §10).
        pair_twins: true,
        seed,
        force: true,
        ..TrainConfig::default()
    }
}

/// The demo's scenes (also how weights/demo.safetensors's were made): at the preset's
/// frame size (the default's is the model's input), every frame filmed by a camera of its
/// own (another resolution resized, brightness, contrast, blur, noise, JPEG quality:
/// `ria generate --vary-camera`), every second training frame its predecessor with one
/// cause removed (`--twins`).
pub fn demo_data(count: usize, seed: u64, preset: Preset) -> GenerateConfig {
    let (height, width) = match preset {
        Preset::Default => FRAME,
        Preset::BddOia => crate::data::synthetic::preset::FRAME,
    };
    GenerateConfig {
        count,
        seed,
        width,
        height,
        overwrite: true,
        counterfactuals: false,
        twins: true,
        preset,
        vary_camera: true,
        shift: None,
    }
}
