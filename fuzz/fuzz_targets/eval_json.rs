//! An eval JSON (what `ria compare` reads) on arbitrary text: reading its predictions,
//! then comparing them with themselves, must give an error or figures, never panic.
//! Seeds: fuzz/seeds/eval_json.
#![no_main]

use libfuzzer_sys::fuzz_target;

fuzz_target!(|bytes: &[u8]| {
    let Ok(text) = std::str::from_utf8(bytes) else { return };
    if let Ok(frames) = ria::eval::predictions::predictions_of(text, "eval.json") {
        let boot = ria::eval::stats::Bootstrap { resamples: 20, seed: 1 };
        let _ = ria::eval::intervals::compare(&frames, &frames, &boot);
    }
});
