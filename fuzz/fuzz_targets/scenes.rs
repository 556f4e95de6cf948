//! Stored scene parameters (`scenes.jsonl`) on arbitrary text: every line parsed and
//! checked must give an error or scenes, and a scene that passes the check must render
//! (its frame and its masks) without a panic or an absurd allocation.
//! Seeds: fuzz/seeds/scenes (lines written by ria generate).
#![no_main]

use libfuzzer_sys::fuzz_target;

fuzz_target!(|bytes: &[u8]| {
    let Ok(text) = std::str::from_utf8(bytes) else { return };
    if let Ok(scenes) = ria::data::synthetic::parse_scenes(text, "scenes.jsonl") {
        for scene in scenes.values().take(2) {
            let _ = scene.render();
            let _ = scene.reasons();
        }
    }
});
