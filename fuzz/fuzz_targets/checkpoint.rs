//! The checkpoint loader on arbitrary bytes, both ways `ria` loads one: strictly into a
//! small model's parameter store (`weights::load_bytes`, as `--init`/`--backbone` do),
//! and rebuilding the model its metadata describes (`RiaModel::from_bytes`, as `eval`,
//! `explain` and `--resume` do). Each must return an error or a value, never panic or
//! allocate past what the file holds. Seeds: valid checkpoints (fuzz/corpus/checkpoint).
#![no_main]

use libfuzzer_sys::fuzz_target;
use ria::data::reasons::{ReasonSet, Vocabulary};
use ria::models::{EncoderConfig, ModelConfig, ResNetConfig, RiaModel};
use ria::params::ParamStore;
use ria::rng::Rng;
use ria::weights::{load_bytes, LoadOptions};
use std::sync::OnceLock;

/// The model of the seed checkpoints (`ria train --arch resnet50 --width 1 --depth 1
/// --hidden 2 --embed 2 --size 32x32`): a ResNet one channel wide, one block per stage.
fn store() -> &'static ParamStore<f32> {
    static STORE: OnceLock<ParamStore<f32>> = OnceLock::new();
    STORE.get_or_init(|| {
        let cfg = ModelConfig {
            encoder: EncoderConfig::ResNet(ResNetConfig { layers: [1, 1, 1, 1], width: 1, output_stride: 32 }),
            hidden: 2,
            embed: 2,
            gate: false,
            init_state: Default::default(),
            tokens: Vocabulary::new(ReasonSet::Six).tokens,
            image_h: 32,
            image_w: 32,
        };
        let mut store = ParamStore::new();
        RiaModel::new(&mut store, cfg, &mut Rng::new(0));
        store
    })
}

fuzz_target!(|bytes: &[u8]| {
    let mut target = store().clone();
    let _ = load_bytes(&mut target, bytes, &LoadOptions::default());
    let mut encoder_only = store().clone();
    let _ = load_bytes(&mut encoder_only, bytes, &LoadOptions { encoder_only: true });
    if let Ok((model, store)) = RiaModel::from_bytes(bytes) {
        assert_eq!(store.over_budget(), None);
        assert_eq!(model.cfg.tokens.len(), model.decoder.cfg.vocab);
    }
});
