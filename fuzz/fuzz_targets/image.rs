//! The image loader on arbitrary bytes: decoding (format guessed from the bytes,
//! dimensions refused from the header above the limit) must return an error or an RGB
//! image, never panic or allocate past the limit. Seeds: tiny PNG and JPEG files in
//! gray, RGB and RGBA (fuzz/corpus/image).
#![no_main]

use libfuzzer_sys::fuzz_target;
use ria::data::image::{decode_rgb, to_tensor, MAX_SIDE};

fuzz_target!(|bytes: &[u8]| {
    if let Ok(img) = decode_rgb(bytes, "input") {
        assert!(img.width() > 0 && img.height() > 0 && img.width() <= MAX_SIDE && img.height() <= MAX_SIDE);
        if u64::from(img.width()) * u64::from(img.height()) <= 1 << 16 {
            let t = to_tensor(&img, 8, 8);
            assert!(t.data.iter().all(|v| v.is_finite()));
        }
    }
});
