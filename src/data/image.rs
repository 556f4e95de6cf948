//! Images as the encoder sees them: decoded, resized, normalized with ImageNet's
//! statistics, as a [3, H, W] tensor.

use crate::error::{Error, Result};
use crate::tensor::Tensor;
use image::imageops::FilterType;
use image::{ImageDecoder, ImageReader, Limits, RgbImage};
use std::io::Cursor;
use std::path::Path;

/// ImageNet statistics the torchvision backbones were trained with: the normalization
/// every frame gets before the encoder sees it.
pub const IMAGENET_MEAN: [f32; 3] = [0.485, 0.456, 0.406];
pub const IMAGENET_STD: [f32; 3] = [0.229, 0.224, 0.225];

/// The largest width or height accepted; larger headers are refused before decoding.
pub const MAX_SIDE: u32 = 16_384;
/// The most memory a decoder may allocate for one image.
pub const MAX_DECODE_BYTES: u64 = 512 << 20;

/// Decodes an image file (JPEG or PNG; gray and RGBA are converted to RGB), refusing
/// absurd dimensions before decoding.
pub fn load_rgb(path: &Path) -> Result<RgbImage> {
    let bytes = std::fs::read(path).map_err(|e| Error::new(format!("{}: {e}", path.display())))?;
    decode_rgb(&bytes, &path.display().to_string())
}

/// Decodes an image held in memory (`name` names it in errors): the format is guessed
/// from the bytes, the dimensions are read from the header and refused above
/// [`MAX_SIDE`] or at zero before anything is decoded, and the decoder may allocate at
/// most [`MAX_DECODE_BYTES`]. This is what the fuzz target drives.
pub fn decode_rgb(bytes: &[u8], name: &str) -> Result<RgbImage> {
    Ok(decode_any(bytes, name)?.to_rgb8())
}

/// [`decode_rgb`] without the conversion to RGB: the image as its file stores it (reason
/// masks must stay 8-bit gray), turned upright as its EXIF orientation says (as image
/// viewers and PIL's `exif_transpose` do: a dash-cam frame stored sideways is seen as
/// it was filmed).
pub fn decode_any(bytes: &[u8], name: &str) -> Result<image::DynamicImage> {
    let unreadable = |e: &dyn std::fmt::Display| Error::new(format!("{name}: not a readable image ({e})"));
    let mut decoder = checked_decoder(bytes, name)?;
    let orientation = decoder.orientation().unwrap_or(image::metadata::Orientation::NoTransforms);
    let decoded = quietly_catching_panics(|| image::DynamicImage::from_decoder(decoder));
    let mut img = match decoded {
        Ok(Ok(img)) => img,
        Ok(Err(e)) => return Err(unreadable(&e)),
        // Found by fuzzing: a crafted JPEG makes zune-jpeg 0.5.15 (the image crate's JPEG
        // decoder) panic in its IDCT (tests/fixtures/fuzz/jpeg-decoder-panic.jpg).
        Err(message) => return Err(unreadable(&format!("the decoder failed: {message}"))),
    };
    img.apply_orientation(orientation);
    Ok(img)
}

/// The checks of [`decode_any`] that need no decoding, on a file: it reads, its format
/// and header are readable, its size is within the limits, and a JPEG is complete. A
/// training run makes them on every frame before it writes anything.
pub fn check_file(path: &Path) -> Result<()> {
    let bytes = std::fs::read(path).map_err(|e| Error::new(format!("{}: {e}", path.display())))?;
    checked_decoder(&bytes, &path.display().to_string()).map(drop)
}

/// A decoder for `bytes` whose header has been read and checked (size, limits, a JPEG's
/// end), ready to decode within [`MAX_DECODE_BYTES`].
fn checked_decoder<'a>(bytes: &'a [u8], name: &str) -> Result<impl ImageDecoder + 'a> {
    let fail = |e: &dyn std::fmt::Display| Error::new(format!("{name}: {e}"));
    let unreadable = |e: &dyn std::fmt::Display| fail(&format!("not a readable image ({e})"));
    let reader = ImageReader::new(Cursor::new(bytes)).with_guessed_format().map_err(|e| fail(&e))?;
    let format = reader.format();
    let mut decoder = quietly_catching_panics(|| reader.into_decoder())
        .map_err(|m| unreadable(&format!("the decoder failed: {m}")))?
        .map_err(|e| unreadable(&e))?;
    check_size(decoder.dimensions(), name)?;
    let mut limits = Limits::default();
    limits.max_image_width = Some(MAX_SIDE);
    limits.max_image_height = Some(MAX_SIDE);
    limits.max_alloc = Some(MAX_DECODE_BYTES);
    decoder.set_limits(limits).map_err(|e| unreadable(&e))?;
    if format == Some(image::ImageFormat::Jpeg) && !jpeg_is_complete(bytes) {
        return Err(fail(&"the JPEG ends before its end-of-image marker: the file is truncated"));
    }
    Ok(decoder)
}

/// Refuses, from the header alone, an image of zero size, with a side over [`MAX_SIDE`],
/// or whose RGB pixels (what the encoder reads) need more than [`MAX_DECODE_BYTES`],
/// naming the size and the limit.
fn check_size((w, h): (u32, u32), name: &str) -> Result<()> {
    let rgb = w as u64 * h as u64 * 3;
    let mib = |b: u64| b as f64 / (1u64 << 20) as f64;
    if w == 0 || h == 0 {
        return Err(Error::new(format!("{name}: the image is {w}×{h}")));
    }
    if w > MAX_SIDE || h > MAX_SIDE {
        return Err(Error::new(format!("{name}: the image is {w}×{h} pixels, over the limit of {MAX_SIDE} a side")));
    }
    if rgb > MAX_DECODE_BYTES {
        return Err(Error::new(format!(
            "{name}: the image is {w}×{h} pixels, {:.0} MiB as RGB, over the limit of {:.0} MiB",
            mib(rgb),
            mib(MAX_DECODE_BYTES)
        )));
    }
    Ok(())
}

/// Whether a JPEG's last scan is followed by its end-of-image marker (FF D9). Inside
/// entropy-coded data a 0xFF byte is always followed by 0x00 or a restart marker, so an
/// FF D9 after the last start-of-scan (FF DA) is the image's end; a file cut short has
/// none (and its decoder would fill the missing rows with grey). An embedded EXIF
/// thumbnail's markers come before the main image's scans; bytes after the end are
/// allowed.
fn jpeg_is_complete(bytes: &[u8]) -> bool {
    let last_scan = bytes.windows(2).rposition(|m| m == [0xFF, 0xDA]);
    last_scan.is_some_and(|at| bytes[at..].windows(2).any(|m| m == [0xFF, 0xD9]))
}

thread_local! {
    static QUIET_PANICS: std::cell::Cell<bool> = const { std::cell::Cell::new(false) };
}

/// Runs `f`, turning a panic inside it into `Err(its message)`. The decoders are
/// third-party code that can panic on hostile input; a user's broken file must give
/// an error, not a crash, and no panic report on stderr (the panic hook stays silent
/// for panics caught here and reports all others as before).
fn quietly_catching_panics<R>(f: impl FnOnce() -> R) -> std::result::Result<R, String> {
    static HOOK: std::sync::Once = std::sync::Once::new();
    HOOK.call_once(|| {
        let previous = std::panic::take_hook();
        std::panic::set_hook(Box::new(move |info| {
            if !QUIET_PANICS.with(|q| q.get()) {
                previous(info);
            }
        }));
    });
    QUIET_PANICS.with(|q| q.set(true));
    let result = std::panic::catch_unwind(std::panic::AssertUnwindSafe(f));
    QUIET_PANICS.with(|q| q.set(false));
    result.map_err(|payload| {
        payload
            .downcast_ref::<&str>()
            .map(|s| s.to_string())
            .or_else(|| payload.downcast_ref::<String>().cloned())
            .unwrap_or_else(|| "a panic".to_string())
    })
}

/// An RGB image resized to h × w (bilinear, exact size) and normalized:
/// x[c, y, x] = (pixel / 255 − mean[c]) / std[c].
pub fn to_tensor(img: &RgbImage, h: usize, w: usize) -> Tensor<f32> {
    let resized = if img.width() as usize == w && img.height() as usize == h {
        img.clone()
    } else {
        image::imageops::resize(img, w as u32, h as u32, FilterType::Triangle)
    };
    let mut t = Tensor::zeros([3, h, w]);
    for (x, y, p) in resized.enumerate_pixels() {
        for c in 0..3 {
            let v = p.0[c] as f32 / 255.0;
            t.data[(c * h + y as usize) * w + x as usize] = (v - IMAGENET_MEAN[c]) / IMAGENET_STD[c];
        }
    }
    t
}

/// Loads, resizes and normalizes one image file.
pub fn load_tensor(path: &Path, h: usize, w: usize) -> Result<Tensor<f32>> {
    Ok(to_tensor(&load_rgb(path)?, h, w))
}
