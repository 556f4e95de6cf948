//! The training configuration on arbitrary text: a `--config` file's JSON merged over
//! the defaults must give an error or settings, and checking those settings
//! (`TrainConfig::validate`, which also builds the encoder's configuration) must return
//! an error or Ok, never panic. Seeds: fuzz/seeds/train_config.
#![no_main]

use libfuzzer_sys::fuzz_target;
use ria::train::config::TrainConfig;

fuzz_target!(|bytes: &[u8]| {
    let Ok(text) = std::str::from_utf8(bytes) else { return };
    if let Ok(cfg) = TrainConfig::merge_text(Some(text), "config.json", serde_json::json!({})) {
        let _ = cfg.validate();
        let _ = ria::train::model_config(&cfg).map(|m| m.check());
    }
});
