//! The out-of-distribution warning of `ria explain` (src/familiarity.rs): a trained
//! model's checkpoint holds its training frames' statistics; held-out frames of the
//! same generator stay silent, and noise, flat pictures and a picture of something else
//! (a plot) are called unlike the training frames, by library and by command.

use super::common;

use common::{fresh_dir as dir, ria, s};
use ria::data::bddoia::{load_named_split, MissingImages, SplitMode};
use ria::data::reasons::ReasonSet;
use ria::familiarity::{describe, Familiarity};
use ria::models::RiaModel;
use std::path::{Path, PathBuf};

fn write_png(path: &Path, w: u32, h: u32, f: impl Fn(u32, u32) -> [u8; 3]) -> PathBuf {
    image::RgbImage::from_fn(w, h, |x, y| image::Rgb(f(x, y))).save(path).unwrap();
    path.to_path_buf()
}

#[test]
fn explain_warns_on_images_unlike_the_training_frames_and_not_on_held_out_ones() {
    let train_data = common::generate("fam-train", 200, "64x96", 3);
    let run = dir("fam-run");
    let mut args = vec!["train", "--data", s(&train_data), "--out", s(&run), "--epochs", "1"];
    args.extend(common::TINY_MODEL);
    let (ok, out, err) = ria(&args);
    assert!(ok, "{out}{err}");
    assert!(err.contains("familiarity: statistics of 140 training frames"), "{err}");
    let model_file = run.join("model.safetensors");
    let fam = Familiarity::of_checkpoint(&model_file).unwrap().expect("the final model holds the statistics");
    assert_eq!((fam.frames, fam.held_out), (140, 30));

    // Held-out frames of another seed: at least 99 % silent.
    let held = common::generate("fam-held", 300, "64x96", 8);
    let (model, mut store) = RiaModel::load(&model_file).unwrap();
    let (h, w) = (model.cfg.image_h, model.cfg.image_w);
    let mut frames = Vec::new();
    for split in ["train", "val", "test"] {
        let samples =
            load_named_split(&held, split, SplitMode::Official, 8, ReasonSet::Six, false, MissingImages::Skip)
                .unwrap()
                .samples;
        frames.extend(samples.into_iter().map(|s| s.image));
    }
    let warned = frames
        .iter()
        .filter(|p| {
            let t = ria::data::image::load_tensor(p, h, w).unwrap().reshape([1, 3, h, w]);
            fam.warning(fam.distances(&describe(&model, &mut store, t)[0])).is_some()
        })
        .count();
    assert!(warned * 100 <= frames.len(), "{warned} of {} held-out frames were called unlike", frames.len());

    // The same generator's scenes blurred by 3 pixels (a model of one camera breaks
    // under it): their texture is unlike, nearly every one warned.
    let blurred = dir("fam-blurred");
    let (ok, out, err) = ria(&[
        "generate",
        "--out",
        s(&blurred),
        "--count",
        "60",
        "--size",
        "64x96",
        "--seed",
        "8",
        "--shift",
        "blur=3",
    ]);
    assert!(ok, "{out}{err}");
    let samples =
        load_named_split(&blurred, "train", SplitMode::Official, 8, ReasonSet::Six, false, MissingImages::Skip)
            .unwrap()
            .samples;
    let unlike = samples
        .iter()
        .filter(|p| {
            let t = ria::data::image::load_tensor(&p.image, h, w).unwrap().reshape([1, 3, h, w]);
            let d = fam.distances(&describe(&model, &mut store, t)[0]);
            d[3] > fam.texture.as_ref().unwrap().threshold
        })
        .count();
    assert!(unlike * 10 >= samples.len() * 9, "{unlike} of {} blurred frames were called unlike", samples.len());
    std::fs::remove_dir_all(blurred).unwrap();

    // Noise, flat pictures and a plot: each warned, by the command.
    let odd = dir("fam-odd");
    std::fs::create_dir_all(&odd).unwrap();
    let mut rng = ria::rng::Rng::new(1);
    let noise: Vec<[u8; 3]> = (0..96 * 64).map(|_| [0, 1, 2].map(|_| (rng.next_f64() * 255.0) as u8)).collect();
    let images = [
        write_png(&odd.join("noise.png"), 96, 64, |x, y| noise[(y * 96 + x) as usize]),
        write_png(&odd.join("grey.png"), 96, 64, |_, _| [128, 128, 128]),
        write_png(&odd.join("black.png"), 96, 64, |_, _| [0, 0, 0]),
        Path::new(env!("CARGO_MANIFEST_DIR")).join("weights/demo-curves.png"),
    ];
    let report = odd.join("report");
    let mut args = vec!["explain", "--weights", s(&run), "--out", s(&report)];
    args.extend(images.iter().map(|p| s(p)));
    let (ok, out, err) = ria(&args);
    assert!(ok, "{out}{err}");
    for p in &images {
        let line = format!("{}: warning: this image is unlike the frames the model was trained on", p.display());
        assert!(out.contains(&line), "{} not warned:\n{out}", p.display());
    }
    let html = std::fs::read_to_string(odd.join("report/report.html")).unwrap();
    assert_eq!(html.matches("class=\"warning\"").count(), images.len(), "the report shows each warning");
    // A held-out frame by the command: no warning.
    let second = odd.join("r2");
    let (ok, out, _) = ria(&["explain", "--weights", s(&run), "--out", s(&second), s(&frames[0])]);
    assert!(ok && !out.contains("warning"), "{out}");
    warning_goes_with_every_output(&run, &odd, &held, &frames[0]);
    for d in [train_data, run, held, odd] {
        std::fs::remove_dir_all(d).unwrap();
    }
}

/// The warning travels with the explanation: drawn above both of explain's figures (a
/// figure shared alone still carries it, and an unwarned one has no band), printed by
/// trace, held per frame in eval's and the audit's JSON with the count of warned frames.
fn warning_goes_with_every_output(run: &Path, odd: &Path, held: &Path, held_frame: &Path) {
    let band = [255, 237, 237];
    for figure in ["report/0000_noise.png", "report/0000_noise_reasons.png"] {
        let png = image::open(odd.join(figure)).unwrap().to_rgb8();
        assert_eq!(png.get_pixel(0, 0).0, band, "{figure} carries the warning's band");
        let red = png.pixels().take(png.width() as usize * 40).filter(|p| p.0[0] > 150 && p.0[1] < 60).count();
        assert!(red > 50, "{figure}: the warning's red text ({red} pixels)");
    }
    let calm =
        std::fs::read_dir(odd.join("r2")).unwrap().flatten().find(|e| e.path().extension().is_some_and(|x| x == "png"));
    let calm = image::open(calm.unwrap().path()).unwrap().to_rgb8();
    assert_eq!(calm.get_pixel(0, 0).0, [255, 255, 255], "an unwarned figure has no band");
    let (ok, out, err) = ria(&["trace", "--weights", s(run), "--image", s(&odd.join("noise.png"))]);
    assert!(
        ok && out.contains("noise.png: warning: this image is unlike the frames the model was trained on"),
        "{out}{err}"
    );
    let (ok, out, _) = ria(&["trace", "--weights", s(run), "--image", s(held_frame)]);
    assert!(ok && !out.contains("warning"), "{out}");
    // eval and audit on the held-out frames: each frame's warning (if any) in the JSON,
    // and their count.
    let (eval_json, audit_json) = (odd.join("eval.json"), odd.join("audit.json"));
    let (ok, out, err) = ria(&["eval", "--weights", s(run), "--data", s(held), "--json", s(&eval_json)]);
    assert!(ok, "{out}{err}");
    let eval: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&eval_json).unwrap()).unwrap();
    let predictions = eval["predictions"].as_array().unwrap();
    let warned = predictions.iter().filter(|p| p.get("warning").is_some()).count();
    assert_eq!(eval["warned_frames"].as_u64(), Some(warned as u64), "{}", eval["warned_frames"]);
    let args = ["audit", "--weights", s(run), "--data", s(held), "--methods-count", "0", "--sanity-count", "0"];
    let (ok, out, err) = ria(&[&args[..], &["--json", s(&audit_json)]].concat());
    assert!(ok, "{out}{err}");
    let audit: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&audit_json).unwrap()).unwrap();
    let warned = audit["per_image"].as_array().unwrap().iter().filter(|p| p.get("warning").is_some()).count();
    assert_eq!(audit["warned_frames"].as_u64(), Some(warned as u64));
    assert!(
        audit["warned_frames"].as_u64().unwrap() <= 1,
        "held-out frames are rarely warned: {}",
        audit["warned_frames"]
    );
}

/// Writes the statistics of each model's training frames into its checkpoint, as
/// training ends by writing them (`Run::stamp_familiarity`: the first 1,024 training
/// frames, the first 240 validation frames as the demo validates on), the weights left
/// bit for bit as they are. A maintainer's step when what the statistics describe
/// changes. `RIA_RESTAMP` lists `MODEL=DATA` pairs, comma-separated; without it, the
/// three shipped checkpoints with the scenes `ria demo` trains on (the reference, seed
/// 7, on its own seed's scenes); ignored by default:
/// `cargo test --release -- --ignored restamp_familiarity --nocapture`.
#[test]
#[ignore = "a maintainer's step: rewrites checkpoints' familiarity statistics"]
fn restamp_familiarity() {
    let weights = Path::new(env!("CARGO_MANIFEST_DIR")).join("weights");
    let pairs: Vec<(PathBuf, PathBuf)> = match std::env::var("RIA_RESTAMP") {
        Ok(list) => list
            .split(',')
            .map(|p| {
                let (m, d) = p.split_once('=').expect("MODEL=DATA");
                (PathBuf::from(m), PathBuf::from(d))
            })
            .collect(),
        Err(_) => {
            let data = |seed: u64| {
                let d = dir(&format!("restamp-data-{seed}"));
                let cfg = ria::train::demo::demo_data(3000, seed, Default::default());
                ria::data::synthetic::generate_into(&d, &cfg).unwrap();
                d
            };
            let (own, reference) = (data(2022), data(7));
            vec![
                (weights.join("demo.safetensors"), own.clone()),
                (weights.join(ria::train::demo::REFERENCE), reference),
                (weights.join(ria::train::demo::PERMUTED), own),
            ]
        }
    };
    for (file, data) in pairs {
        let (model, mut store) = RiaModel::load(&file).unwrap();
        let split = |name: &str| {
            load_named_split(&data, name, SplitMode::Official, 2022, ReasonSet::Six, false, MissingImages::Skip)
                .unwrap()
                .samples
        };
        let mut val = split("val");
        val.truncate(240);
        let fam = Familiarity::measure(&model, &mut store, &split("train"), &val, 16).unwrap();
        let before = ria::weights::read_tensors(&file).unwrap();
        model.save_with(&store, &file, &[fam.metadata_entry()]).unwrap();
        let after = ria::weights::read_tensors(&file).unwrap();
        assert!(before.iter().zip(&after).all(|(a, b)| a.0 == b.0 && a.1.data == b.1.data), "the weights changed");
        let t = fam.texture.as_ref().map_or(f64::NAN, |t| t.threshold);
        eprintln!(
            "{}: thresholds features {:.3}, pixels {:.3}, layout {:.3}, texture {t:.3} ({} frames, {} held out)",
            file.display(),
            fam.features.threshold,
            fam.pixels.threshold,
            fam.layout.threshold,
            fam.frames,
            fam.held_out
        );
    }
}
