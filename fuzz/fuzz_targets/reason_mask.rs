//! A reason mask on arbitrary bytes: decoding must give an error or an 8-bit gray mask,
//! and pooling it to a grid (what attention supervision reads) must not panic.
//! Seeds: fuzz/seeds/reason_mask (small valid masks).
#![no_main]

use libfuzzer_sys::fuzz_target;
use ria::data::masks::ReasonMasks;

fuzz_target!(|bytes: &[u8]| {
    if let Ok(mask) = ReasonMasks::decode(bytes, "mask.png") {
        for bit in 0..8 {
            let shares = mask.cell_shares(bit, 3, 5);
            assert!(shares.iter().all(|s| (0.0..=1.0).contains(s)), "a cell share outside [0, 1]");
        }
    }
});
