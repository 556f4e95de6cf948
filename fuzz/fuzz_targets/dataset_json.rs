//! The BDD-OIA annotation parser on arbitrary text: the input is split at the first
//! NUL byte into the actions file and the reasons file, and parsing and matching them
//! must return an error or labels, never panic. Seeds: small valid files
//! (fuzz/corpus/dataset_json).
#![no_main]

use libfuzzer_sys::fuzz_target;
use ria::data::bddoia::parse_labels;

fuzz_target!(|bytes: &[u8]| {
    let (actions, reasons) = match bytes.iter().position(|&b| b == 0) {
        Some(i) => (&bytes[..i], &bytes[i + 1..]),
        None => (bytes, &b""[..]),
    };
    let (Ok(actions), Ok(reasons)) = (std::str::from_utf8(actions), std::str::from_utf8(reasons)) else {
        return;
    };
    if let Ok(labels) = parse_labels(actions, reasons, "actions.json", "reasons.json") {
        for l in labels {
            assert_eq!(l.actions.len(), 4);
            assert!(l.confuse || l.reasons.len() == 21);
        }
    }
});
