//! Input ria did not write gets an error that says what is wrong, never a panic: broken
//! checkpoints, broken images, arbitrary bytes to every loader, a loss that diverges.

use super::common;

use proptest::prelude::*;
use ria::data::bddoia::{load_split, LoadOptions as DataOptions, MissingImages};
use ria::data::image::load_rgb;
use ria::data::reasons::ReasonSet;
use ria::models::seeded::apply_seeded_weights;
use ria::models::{EncoderConfig, ModelConfig, ResNetConfig, RiaModel};
use ria::params::ParamStore;
use ria::rng::Rng;
use ria::weights::{self, LoadOptions};
use std::path::PathBuf;

fn temp(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("ria-bad-{}", std::process::id()));
    std::fs::create_dir_all(&d).unwrap();
    d.join(name)
}

fn small_model() -> (RiaModel, ParamStore<f32>) {
    let cfg = ModelConfig {
        encoder: EncoderConfig::ResNet(ResNetConfig { layers: [1, 1, 1, 1], width: 4, output_stride: 32 }),
        hidden: 6,
        embed: 4,
        gate: false,
        init_state: Default::default(),
        tokens: ["<NULL>", "<SOS>", "<EOS>", "a"].map(String::from).to_vec(),
        image_h: 64,
        image_w: 64,
    };
    let mut store = ParamStore::new();
    let model = RiaModel::new(&mut store, cfg, &mut Rng::new(0));
    apply_seeded_weights(&mut store);
    (model, store)
}

fn load_error(bytes: &[u8]) -> String {
    let (_, mut store) = small_model();
    weights::load_bytes(&mut store, bytes, &LoadOptions::default()).unwrap_err().to_string()
}

#[test]
fn broken_checkpoints_say_what_is_wrong() {
    let (model, store) = small_model();
    let path = temp("good.safetensors");
    model.save(&store, &path).unwrap();
    let good = std::fs::read(&path).unwrap();
    let header_len = u64::from_le_bytes(good[..8].try_into().unwrap()) as usize;
    // Truncated in the data, in the header, and before the header length.
    assert!(load_error(&good[..good.len() - 10]).contains("not a valid safetensors file"));
    assert!(load_error(&good[..8 + header_len / 2]).contains("truncated"));
    assert!(load_error(&good[..5]).contains("shorter than the 8-byte header length"));
    // A header that claims more than the limit, or more than the file holds.
    let mut huge = good.clone();
    huge[..8].copy_from_slice(&(1u64 << 40).to_le_bytes());
    assert!(load_error(&huge).contains("over the"), "{}", load_error(&huge));
    let mut long = good.clone();
    long[..8].copy_from_slice(&((good.len() as u64) * 2).to_le_bytes());
    assert!(load_error(&long).contains("truncated"));
    // Garbage in the header.
    let mut garbage = good.clone();
    for b in &mut garbage[8..8 + header_len.min(40)] {
        *b = b'#';
    }
    assert!(load_error(&garbage).contains("not a valid safetensors file"));
    // A tensor whose bytes do not match its shape: the file's own offsets disagree.
    let text = String::from_utf8(good[8..8 + header_len].to_vec()).unwrap();
    let tampered = text.replacen("\"shape\":[4,3,7,7]", "\"shape\":[4,3,7,8]", 1);
    assert_ne!(tampered, text, "the test expects conv1's shape in the header");
    let mut bytes = (tampered.len() as u64).to_le_bytes().to_vec();
    bytes.extend(tampered.as_bytes());
    bytes.extend(&good[8 + header_len..]);
    let err = load_error(&bytes);
    assert!(err.contains("not a valid safetensors file"), "{err}");
}

/// Found by the image fuzz target: a crafted JPEG on which the JPEG decoder panics.
/// It must load as an error that names the file, from memory and from disk.
#[test]
fn a_jpeg_that_crashes_the_decoder_is_an_error() {
    let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/fuzz/jpeg-decoder-panic.jpg");
    let bytes = std::fs::read(&path).unwrap();
    let err = ria::data::image::decode_rgb(&bytes, "crafted.jpg").unwrap_err().to_string();
    assert!(err.starts_with("crafted.jpg: not a readable image"), "{err}");
    let err = load_rgb(&path).unwrap_err().to_string();
    // (The panic is in the AVX2 IDCT; elsewhere the decoder may refuse the file itself.)
    assert!(err.contains("jpeg-decoder-panic.jpg: not a readable image"), "{err}");
    // A good image still loads afterwards, on this thread and others.
    let good = write("after-panic.png", &{
        let mut v = Vec::new();
        image::RgbImage::new(3, 2).write_to(&mut std::io::Cursor::new(&mut v), image::ImageFormat::Png).unwrap();
        v
    });
    assert_eq!(load_rgb(&good).unwrap().dimensions(), (3, 2));
}

/// A checkpoint's metadata describes the model to rebuild; one that claims more than
/// the file holds (it used to be allocated before loading) or an unusable size
/// is refused before anything is allocated for it.
#[test]
fn checkpoint_metadata_that_does_not_fit_the_file_is_refused() {
    let (model, store) = small_model();
    let good = ria::weights::to_bytes(&store, &model.metadata()).unwrap();
    let (rebuilt, loaded) = RiaModel::from_bytes(&good).unwrap();
    assert_eq!(rebuilt.cfg, model.cfg);
    assert_eq!(loaded.parameter_count(), store.parameter_count());

    let with_cfg = |edit: &dyn Fn(&mut ModelConfig)| {
        let mut cfg = model.cfg.clone();
        edit(&mut cfg);
        let meta = RiaModel { cfg, ..model.clone() }.metadata();
        RiaModel::from_bytes(&ria::weights::to_bytes(&store, &meta).unwrap()).unwrap_err().to_string()
    };
    // A hidden size whose LSTM alone would take 4·10⁹·(10⁵+…) values.
    let err = with_cfg(&|c| c.hidden = 100_000);
    assert!(err.contains("larger than the file") && err.contains("decoder."), "{err}");
    let err = with_cfg(&|c| {
        c.encoder =
            EncoderConfig::ResNet(ResNetConfig { layers: [1000, 1000, 1000, 1000], width: 4000, output_stride: 32 })
    });
    assert!(err.contains("larger than the file") && err.contains("encoder."), "{err}");
    // Sizes no model can have.
    assert!(with_cfg(&|c| c.hidden = 0).contains("hidden is 0"));
    assert!(with_cfg(&|c| c.image_w = 1 << 30).contains("image_w"));
    assert!(with_cfg(
        &|c| c.encoder = EncoderConfig::ResNet(ResNetConfig { layers: [1, 0, 1, 1], width: 4, output_stride: 32 })
    )
    .contains("ResNet"));
    assert!(with_cfg(&|c| c.tokens.clear()).contains("0 tokens"));
    // A model smaller than the file loads nothing: strict loading names the extra keys.
    let err = with_cfg(&|c| c.hidden = 5);
    assert!(err.contains("decoder."), "{err}");
}

fn write(name: &str, bytes: &[u8]) -> PathBuf {
    let p = temp(name);
    std::fs::write(&p, bytes).unwrap();
    p
}

/// CRC-32 (ISO-HDLC, PNG's), bit by bit.
fn crc32(bytes: &[u8]) -> u32 {
    let mut crc = !0u32;
    for &b in bytes {
        crc ^= b as u32;
        for _ in 0..8 {
            crc = if crc & 1 == 1 { (crc >> 1) ^ 0xEDB8_8320 } else { crc >> 1 };
        }
    }
    !crc
}

/// A PNG signature, a valid IHDR chunk for a w × h image of `color` type (0: gray),
/// 8 bits, an empty IDAT and IEND: enough for a decoder to read the size.
fn png_header(w: u32, h: u32, color: u8) -> Vec<u8> {
    let mut chunk = b"IHDR".to_vec();
    chunk.extend(w.to_be_bytes());
    chunk.extend(h.to_be_bytes());
    chunk.extend([8, color, 0, 0, 0]);
    let mut png = b"\x89PNG\r\n\x1a\n".to_vec();
    png.extend(13u32.to_be_bytes());
    png.extend(&chunk);
    png.extend(crc32(&chunk).to_be_bytes());
    for kind in [&b"IDAT"[..], b"IEND"] {
        png.extend(0u32.to_be_bytes());
        png.extend(kind);
        png.extend(crc32(kind).to_be_bytes());
    }
    png
}

/// A JPEG with an EXIF APP1 segment saying `orientation` inserted after its SOI marker.
fn with_exif_orientation(jpg: &[u8], orientation: u16) -> Vec<u8> {
    let mut tiff = b"MM\x00\x2a\x00\x00\x00\x08".to_vec(); // big-endian, IFD at 8
    tiff.extend(1u16.to_be_bytes()); // one entry
    tiff.extend(0x0112u16.to_be_bytes()); // Orientation
    tiff.extend(3u16.to_be_bytes()); // SHORT
    tiff.extend(1u32.to_be_bytes());
    tiff.extend(orientation.to_be_bytes());
    tiff.extend([0, 0]);
    tiff.extend(0u32.to_be_bytes()); // no next IFD
    let mut app1 = b"Exif\x00\x00".to_vec();
    app1.extend(tiff);
    let mut out = jpg[..2].to_vec();
    out.extend([0xFF, 0xE1]);
    out.extend(((app1.len() + 2) as u16).to_be_bytes());
    out.extend(app1);
    out.extend(&jpg[2..]);
    out
}

/// A frame whose EXIF orientation is 6 (stored rotated: turn it 90° clockwise to view)
/// is read upright, as PIL's `exif_transpose` reads it.
#[test]
fn the_exif_orientation_is_applied() {
    // 48 × 24, left half dark and right half bright.
    let img =
        image::RgbImage::from_fn(
            48,
            24,
            |x, _| if x < 24 { image::Rgb([20, 20, 20]) } else { image::Rgb([230, 230, 230]) },
        );
    let mut jpg = Vec::new();
    img.write_to(&mut std::io::Cursor::new(&mut jpg), image::ImageFormat::Jpeg).unwrap();
    let plain = load_rgb(&write("upright.jpg", &jpg)).unwrap();
    let turned = load_rgb(&write("exif6.jpg", &with_exif_orientation(&jpg, 6))).unwrap();
    assert_eq!(plain.dimensions(), (48, 24));
    assert_eq!(turned.dimensions(), (24, 48), "orientation 6 is read turned 90° clockwise");
    assert_eq!(turned, image::imageops::rotate90(&plain), "the same pixels, turned");
    // Turned clockwise, the stored left (dark) half is on top.
    assert!(turned.get_pixel(12, 4).0[0] < 60 && turned.get_pixel(12, 44).0[0] > 200);
    let same = load_rgb(&write("exif1.jpg", &with_exif_orientation(&jpg, 1))).unwrap();
    assert_eq!(same, plain, "orientation 1 is upright");
}

#[test]
fn broken_images_say_what_is_wrong_and_odd_ones_are_converted() {
    let not_image = write("notes.jpg", b"this is not a picture");
    assert!(load_rgb(&not_image).unwrap_err().to_string().contains("notes.jpg"));
    let mut png = Vec::new();
    image::RgbImage::from_pixel(40, 30, image::Rgb([1, 2, 3]))
        .write_to(&mut std::io::Cursor::new(&mut png), image::ImageFormat::Png)
        .unwrap();
    let truncated = write("truncated.png", &png[..png.len() / 2]);
    assert!(load_rgb(&truncated).unwrap_err().to_string().contains("truncated.png"));
    let mut jpg = Vec::new();
    image::RgbImage::from_pixel(40, 30, image::Rgb([100, 50, 20]))
        .write_to(&mut std::io::Cursor::new(&mut jpg), image::ImageFormat::Jpeg)
        .unwrap();
    let truncated = write("truncated.jpg", &jpg[..jpg.len() / 3]);
    assert!(load_rgb(&truncated).is_err());
    // Cut inside its scan, a JPEG still decodes (the missing rows grey): it is refused.
    let cut = write("cut.jpg", &jpg[..jpg.len() - 8]);
    let err = load_rgb(&cut).unwrap_err().to_string();
    assert!(err.contains("cut.jpg") && err.contains("truncated"), "{err}");
    // Bytes after the end-of-image marker are allowed (some cameras append data).
    let tail = write("tail.jpg", &[&jpg[..], b"trailing bytes"].concat());
    assert_eq!(load_rgb(&tail).unwrap().dimensions(), (40, 30));
    // A PNG header claiming 100000 × 100000 pixels is refused before any decoding.
    let mut bomb = png.clone();
    bomb[16..20].copy_from_slice(&100_000u32.to_be_bytes());
    bomb[20..24].copy_from_slice(&100_000u32.to_be_bytes());
    let bomb = write("bomb.png", &bomb);
    let err = load_rgb(&bomb).unwrap_err().to_string();
    assert!(err.contains("bomb.png"), "{err}");
    // Sizes over the limits are refused from the header, naming the size and the limit.
    let err = load_rgb(&write("wide.png", &png_header(20_000, 100, 0))).unwrap_err().to_string();
    assert!(err.contains("wide.png") && err.contains("20000×100") && err.contains("16384"), "{err}");
    let err = load_rgb(&write("big.png", &png_header(16_000, 12_000, 0))).unwrap_err().to_string();
    assert!(err.contains("16000×12000") && err.contains("549 MiB") && err.contains("512 MiB"), "{err}");
    // Gray and RGBA images become RGB.
    let gray = temp("gray.png");
    image::GrayImage::from_pixel(8, 6, image::Luma([200])).save(&gray).unwrap();
    assert_eq!(load_rgb(&gray).unwrap().get_pixel(0, 0).0, [200, 200, 200]);
    let rgba = temp("rgba.png");
    image::RgbaImage::from_pixel(8, 6, image::Rgba([10, 20, 30, 128])).save(&rgba).unwrap();
    assert_eq!(load_rgb(&rgba).unwrap().get_pixel(0, 0).0, [10, 20, 30]);
    assert!(load_rgb(&temp("no-such.png")).unwrap_err().to_string().contains("no-such.png"));
}

#[test]
fn an_empty_data_set_is_an_error() {
    let dir = temp("empty-set");
    std::fs::create_dir_all(dir.join("lastframe/data")).unwrap();
    std::fs::write(dir.join("train_25k_images_actions.json"), r#"{"images": [], "annotations": []}"#).unwrap();
    std::fs::write(dir.join("train_25k_images_reasons.json"), "[]").unwrap();
    let opts = DataOptions { set: ReasonSet::Six, missing_images: MissingImages::Skip, require_reason: false };
    assert!(load_split(&dir, "train", &opts).unwrap_err().to_string().contains("no usable frames"));
}

#[test]
fn a_diverging_loss_stops_the_run_naming_the_step() {
    let data = common::generate("diverge-data", 12, "64x96", 2022);
    let run = temp("diverge-run");
    let out = common::command()
        .args([
            "train",
            "--data",
            data.to_str().unwrap(),
            "--out",
            run.to_str().unwrap(),
            "--force",
            "--epochs",
            "3",
            "--arch",
            "mobilenet_v2",
            "--width",
            "0.25",
            "--depth",
            "1",
        ])
        .args([
            "--size",
            "64x96",
            "--hidden",
            "8",
            "--embed",
            "4",
            "--batch-size",
            "2",
            "--optimizer",
            "sgd",
            "--momentum",
            "0",
            "--lr",
            "1e30",
            "--clip",
            "0",
        ])
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success(), "a loss of inf trained on");
    assert!(err.contains("the loss became") && err.contains("(step "), "{err}");
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 256, ..ProptestConfig::default() })]

    /// Arbitrary bytes, and valid files with bytes flipped, load as an error or a value.
    #[test]
    fn the_checkpoint_loader_never_panics(bytes in proptest::collection::vec(any::<u8>(), 0..512), flips in proptest::collection::vec((any::<usize>(), any::<u8>()), 0..8)) {
        let (model, store) = small_model();
        let mut target = store.clone();
        let _ = weights::load_bytes(&mut target, &bytes, &LoadOptions::default());
        let mut good = ria::weights::to_bytes(&store, &model.metadata()).unwrap();
        for (at, v) in flips {
            let i = at % good.len();
            good[i] = v;
        }
        let _ = weights::load_bytes(&mut target, &good, &LoadOptions::default());
    }

    #[test]
    fn the_data_set_loader_never_panics(actions in "[\\[\\]{}\",:0-9a-z_ .]{0,200}", reasons in "[\\[\\]{}\",:0-9a-z_ .]{0,200}") {
        let dir = temp(&format!("fuzz-json-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        std::fs::write(dir.join("train_25k_images_actions.json"), actions).unwrap();
        std::fs::write(dir.join("train_25k_images_reasons.json"), reasons).unwrap();
        let opts = DataOptions { set: ReasonSet::Six, missing_images: MissingImages::Skip, require_reason: false };
        let _ = load_split(&dir, "train", &opts);
    }

    #[test]
    fn the_image_loader_never_panics(bytes in proptest::collection::vec(any::<u8>(), 0..256), png_prefix: bool) {
        let mut data = if png_prefix { b"\x89PNG\r\n\x1a\n".to_vec() } else { Vec::new() };
        data.extend(bytes);
        let p = write(&format!("fuzz-{}.img", std::process::id()), &data);
        let _ = load_rgb(&p);
    }
}

/// Found by fuzzing (fuzz/fuzz_targets/eval_json.rs): an eval JSON whose frames have
/// reason vectors of different lengths made the metrics index out of bounds in
/// `ria compare`. It is refused, naming the frame.
#[test]
fn an_eval_json_with_ragged_frames_is_refused() {
    let path = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/fuzz/eval-json-ragged.json");
    let text = std::fs::read_to_string(&path).unwrap();
    let err = ria::eval::predictions::predictions_of(&text, "eval.json").unwrap_err().to_string();
    assert!(err.starts_with("eval.json: ") && err.contains("reasons"), "{err}");
}

/// Found by fuzzing (fuzz/fuzz_targets/eval_json.rs): an eval JSON whose BLEU counts were
/// near usize::MAX overflowed corpus BLEU's sums in `ria compare` (a panic with debug
/// assertions, a wrapped and wrong BLEU without). Counts that no pair of sentences can
/// have are refused, naming the frame.
#[test]
fn an_eval_json_with_impossible_bleu_counts_is_refused() {
    let path = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/fuzz/eval-json-bleu-overflow.json");
    let text = std::fs::read_to_string(&path).unwrap();
    let err = ria::eval::predictions::predictions_of(&text, "eval.json").unwrap_err().to_string();
    assert!(err.starts_with("eval.json: ") && err.contains("its BLEU counts"), "{err}");
    use ria::eval::metrics::{bleu_counts, BleuCounts};
    assert_eq!(bleu_counts(&[1, 2, 3], &[1, 2, 4, 5]).check(), Ok(()));
    let too_many_hits = BleuCounts { hits: [4, 0, 0, 0], ..bleu_counts(&[1, 2, 3], &[1, 2, 4, 5]) };
    assert!(too_many_hits.check().unwrap_err().contains("1-gram counts 4 of 3"));
    let long = BleuCounts { candidate_len: BleuCounts::MAX_WORDS + 1, ..BleuCounts::default() };
    assert!(long.check().is_err());
}
