//! The data: BDD-OIA's published format read from small files made here, and the
//! synthetic scenes `ria generate` writes in the same format.

use ria::data::bddoia::{load_split, load_splits, LoadOptions, MissingImages, SplitMode};
use ria::data::reasons::ReasonSet;
use ria::data::synthetic::{frame_jpeg, generate, load_scenes, scene_for};
use serde_json::json;
use std::path::{Path, PathBuf};

fn temp(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("ria-data-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(d.join("lastframe/data")).unwrap();
    d
}

fn write_image(dir: &Path, name: &str) {
    image::RgbImage::from_pixel(32, 18, image::Rgb([90, 90, 90])).save(dir.join("lastframe/data").join(name)).unwrap();
}

/// 21-long reason vector with the given indices set.
fn reason(on: &[usize]) -> Vec<u8> {
    (0..21).map(|i| on.contains(&i) as u8).collect()
}

/// A BDD-OIA-format split: four frames, one "confuse", the reasons listed in another order.
fn bdd_oia_split(dir: &Path, split: &str) {
    for f in ["a.jpg", "b.jpg", "c.jpg", "d.jpg"] {
        write_image(dir, f);
    }
    let actions = json!({
        "images": [
            {"id": 10, "file_name": "a.jpg", "width": 1280, "height": 720},
            {"id": 11, "file_name": "b.jpg", "width": 1280, "height": 720},
            {"id": 12, "file_name": "c.jpg", "width": 1280, "height": 720},
            {"id": 13, "file_name": "d.jpg", "width": 1280, "height": 720}
        ],
        "annotations": [
            {"id": 12, "category": [1, 0, 0, 1, 0]},
            {"id": 10, "category": [1, 0, 1, 0, 0]},
            {"id": 11, "category": [0, 1, 0, 0, 1]},
            {"id": 13, "category": [1, 0, 1, 1]}
        ]
    });
    let reasons = json!([
        {"file_name": "d.jpg", "reason": reason(&[1])},
        {"file_name": "c.jpg", "reason": reason(&[15, 17, 0])},
        {"file_name": "b.jpg", "reason": reason(&[5])},
        {"file_name": "a.jpg", "reason": reason(&[19, 20])}
    ]);
    std::fs::write(dir.join(format!("{split}_25k_images_actions.json")), actions.to_string()).unwrap();
    std::fs::write(dir.join(format!("{split}_25k_images_reasons.json")), reasons.to_string()).unwrap();
}

fn six() -> LoadOptions {
    LoadOptions { set: ReasonSet::Six, missing_images: MissingImages::Skip, require_reason: false }
}

#[test]
fn bdd_oia_files_are_matched_by_file_name_and_confuse_frames_skipped() {
    let dir = temp("format");
    bdd_oia_split(&dir, "train");
    let split = load_split(&dir, "train", &six()).unwrap();
    assert_eq!(split.stats.confuse, 1, "b.jpg is marked confuse");
    let by_name = |n: &str| split.samples.iter().find(|s| s.file_name == n).unwrap();
    // Indices 15–20 are no_l_car, no_l_lane, no_l_solid_line, no_r_car, no_r_lane, no_r_solid_line.
    assert_eq!(by_name("c.jpg").reasons, vec![true, false, true, false, false, false]);
    assert_eq!(by_name("a.jpg").reasons, vec![false, false, false, false, true, true]);
    assert_eq!(by_name("c.jpg").dataset_actions, vec![true, false, false, true]);
    assert_eq!(by_name("d.jpg").dataset_actions, vec![true, false, true, true], "4-long categories are read too");
    // The paper's subset: frames with at least one of the six.
    let subset = load_split(&dir, "train", &LoadOptions { require_reason: true, ..six() }).unwrap();
    assert_eq!(subset.samples.len(), 2);
    assert_eq!(subset.stats.without_reason, 1);
    // All 21.
    let all = load_split(&dir, "train", &LoadOptions { set: ReasonSet::TwentyOne, ..six() }).unwrap();
    assert!(all.samples.iter().find(|s| s.file_name == "d.jpg").unwrap().reasons[1]);
}

#[test]
fn missing_images_are_skipped_and_counted_or_fail_by_option() {
    let dir = temp("missing");
    bdd_oia_split(&dir, "train");
    std::fs::remove_file(dir.join("lastframe/data/a.jpg")).unwrap();
    let split = load_split(&dir, "train", &six()).unwrap();
    assert_eq!(split.stats.missing_images, 1);
    assert_eq!(split.samples.len(), 2);
    let err = load_split(&dir, "train", &LoadOptions { missing_images: MissingImages::Fail, ..six() })
        .unwrap_err()
        .to_string();
    assert!(err.contains("a.jpg") && err.contains("missing"), "{err}");
}

#[test]
fn malformed_files_are_errors_that_name_the_problem() {
    let dir = temp("bad");
    bdd_oia_split(&dir, "train");
    let reasons_path = dir.join("train_25k_images_reasons.json");
    // The four frames, the first one's entry replaced.
    let with_first = |first: serde_json::Value| {
        let mut list = vec![first];
        for f in ["b.jpg", "c.jpg", "d.jpg"] {
            list.push(json!({"file_name": f, "reason": reason(&[])}));
        }
        serde_json::Value::from(list)
    };
    let cases: Vec<(serde_json::Value, &str)> = vec![
        (with_first(json!({"file_name": "a.jpg", "reason": [0, 1]})), "reason of a.jpg: 2 values, expected 21"),
        (
            with_first(
                json!({"file_name": "a.jpg", "reason": reason(&[2]).iter().map(|&v| v * 2).collect::<Vec<_>>()}),
            ),
            "value 2 is 2, expected 0 or 1",
        ),
        (with_first(json!({"file_name": "a.jpg"})), "missing field `reason`"),
    ];
    for (bad, expect) in cases {
        std::fs::write(&reasons_path, bad.to_string()).unwrap();
        let err = load_split(&dir, "train", &six()).err().map(|e| e.to_string()).unwrap_or_default();
        assert!(err.contains(expect), "expected {expect:?} in {err:?}");
    }
    // Lists that do not cover the same files say which.
    std::fs::write(
        &reasons_path,
        json!([{"file_name": "a.jpg", "reason": reason(&[])}, {"file_name": "z.jpg", "reason": reason(&[])}])
            .to_string(),
    )
    .unwrap();
    let err = load_split(&dir, "train", &six()).unwrap_err().to_string();
    assert!(err.contains("do not cover the same files") && err.contains("z.jpg") && err.contains("b.jpg"), "{err}");
    std::fs::write(&reasons_path, "{ not json").unwrap();
    assert!(load_split(&dir, "train", &six()).unwrap_err().to_string().contains("train_25k_images_reasons.json"));
    std::fs::remove_file(&reasons_path).unwrap();
    assert!(load_split(&dir, "train", &six()).unwrap_err().to_string().contains("missing"));
}

#[test]
fn generated_scenes_are_read_back_by_the_bdd_oia_loader_with_their_labels() {
    let dir = std::env::temp_dir().join(format!("ria-gen-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let report = generate(&dir, 40, 7, 96, 64, false).unwrap();
    assert_eq!(report.per_split.iter().map(|s| s.1).sum::<usize>(), 40);
    let splits = load_splits(&dir, SplitMode::Official, 0, &six()).unwrap();
    let all: Vec<_> = [splits.train.samples, splits.val.samples, splits.test.samples].concat();
    assert_eq!(all.len(), 40);
    for s in &all {
        let i: usize = s.file_name["synthetic_".len().."synthetic_".len() + 6].parse().unwrap();
        let scene = scene_for(7, i, 96, 64);
        assert_eq!(s.reasons, scene.reasons().to_vec(), "{}", s.file_name);
        // Every reason that holds has a nonempty mask, every other an empty one.
        let mask = image::open(s.mask.as_ref().expect("masks are written")).unwrap().to_luma8();
        for r in 0..6 {
            let any = mask.pixels().any(|p| p.0[0] >> r & 1 == 1);
            assert_eq!(any, s.reasons[r], "{} reason {r}", s.file_name);
        }
        assert_eq!(s.dataset_actions[2], !(s.reasons[0] || s.reasons[1] || s.reasons[2]));
    }
    // A second run refuses the folder; with overwrite it writes the same frames.
    assert!(generate(&dir, 40, 7, 96, 64, false).unwrap_err().to_string().contains("--force"));
    let before = std::fs::read(dir.join("lastframe/data/synthetic_000005.jpg")).unwrap();
    generate(&dir, 40, 7, 96, 64, true).unwrap();
    assert_eq!(before, std::fs::read(dir.join("lastframe/data/synthetic_000005.jpg")).unwrap());
    // Overwriting with fewer frames leaves none of the old ones; a file of the user's stays.
    std::fs::write(dir.join("notes.txt"), "mine").unwrap();
    generate(&dir, 4, 7, 96, 64, true).unwrap();
    let count = |sub: &str| std::fs::read_dir(dir.join(sub)).unwrap().count();
    assert_eq!((count("lastframe/data"), count("masks")), (4, 4), "only the 4 new frames and masks");
    assert_eq!(std::fs::read_to_string(dir.join("notes.txt")).unwrap(), "mine");
    std::fs::remove_dir_all(&dir).unwrap();
}

/// `ria generate --preset bdd-oia`: its frames are read back with their labels and
/// masks, its ambiguous frames are marked "confuse" and skipped by the loader, and its
/// scenes re-render their frames (JPEG at each scene's own quality).
#[test]
fn the_bdd_oia_preset_is_read_back_with_its_confuse_frames_skipped() {
    use ria::data::synthetic::{preset_scene_for, Preset};
    let dir = temp("preset");
    let (ok, out, err) = super::common::ria(&[
        "generate",
        "--preset",
        "bdd-oia",
        "--out",
        super::common::s(&dir),
        "--count",
        "120",
        "--size",
        "72x128",
        "--force",
    ]);
    assert!(ok, "{out}{err}");
    let ambiguous: Vec<usize> =
        (0..120).filter(|&i| preset_scene_for(Preset::BddOia, 2022, i, 128, 72).is_ambiguous()).collect();
    assert!(!ambiguous.is_empty(), "120 preset scenes hold an ambiguous one");
    assert!(out.contains(&format!("{} frames marked \"confuse\"", ambiguous.len())), "{out}");
    let splits = load_splits(&dir, SplitMode::Official, 0, &six()).unwrap();
    let confuse = splits.train.stats.confuse + splits.val.stats.confuse + splits.test.stats.confuse;
    assert_eq!(confuse, ambiguous.len(), "every ambiguous frame is skipped as confuse, and no other");
    let scenes = load_scenes(&dir).unwrap().unwrap();
    for s in [splits.train.samples, splits.val.samples, splits.test.samples].concat() {
        let scene = &scenes[&s.file_name];
        assert!(!scene.is_ambiguous() && scene.edge_lines_count);
        assert_eq!(s.reasons, scene.reasons().to_vec(), "{}", s.file_name);
        let jpeg = std::fs::read(&s.image).unwrap();
        assert_eq!(jpeg, frame_jpeg(scene).unwrap(), "{} re-renders", s.file_name);
    }
    // Without --size, BDD-OIA's 720×1280.
    let big = temp("preset-big");
    assert!(
        super::common::ria(&[
            "generate",
            "--preset",
            "bdd-oia",
            "--out",
            super::common::s(&big),
            "--count",
            "3",
            "--force"
        ])
        .0
    );
    let frame = image::open(big.join("lastframe/data/synthetic_000000.jpg")).unwrap();
    assert_eq!((frame.width(), frame.height()), (1280, 720));
    std::fs::remove_dir_all(&dir).unwrap();
    std::fs::remove_dir_all(&big).unwrap();
}

/// scenes.jsonl holds every frame's scene: re-rendered, each gives the frame's JPEG byte
/// for byte; a file of another generator version, or with broken parameters, is refused
/// with its line named.
#[test]
fn a_stored_scene_re_renders_its_frame_exactly() {
    let dir = std::env::temp_dir().join(format!("ria-scenes-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    generate(&dir, 30, 5, 96, 64, false).unwrap();
    let scenes = load_scenes(&dir).unwrap().expect("generate writes scenes.jsonl");
    assert_eq!(scenes.len(), 30);
    for (name, scene) in &scenes {
        let file = std::fs::read(dir.join("lastframe/data").join(name)).unwrap();
        assert_eq!(frame_jpeg(scene).unwrap(), file, "{name}");
        assert_eq!(scene, &scene_for(5, name[10..16].parse().unwrap(), 96, 64));
    }
    let path = dir.join("scenes.jsonl");
    let text = std::fs::read_to_string(&path).unwrap();
    std::fs::write(&path, text.replacen("\"generator\":2", "\"generator\":1", 1)).unwrap();
    let err = load_scenes(&dir).unwrap_err().to_string();
    assert!(err.contains("line 1") && err.contains("version 1") && err.contains("regenerate"), "{err}");
    std::fs::write(&path, text.replacen("\"lanes\":", "\"lanes\":0,\"x\":", 1)).unwrap();
    assert!(load_scenes(&dir).unwrap_err().to_string().contains("line 1"));
    // A scene whose ego lane is not one of its lanes: refused before rendering.
    let mut lines: Vec<String> = text.lines().map(String::from).collect();
    let mut third: serde_json::Value = serde_json::from_str(&lines[2]).unwrap();
    third["scene"]["ego"] = json!(9);
    lines[2] = third.to_string();
    std::fs::write(&path, lines.join("\n")).unwrap();
    let err = load_scenes(&dir).unwrap_err().to_string();
    assert!(err.contains("line 3") && err.contains("ego car in lane 9"), "{err}");
    std::fs::remove_file(&path).unwrap();
    assert!(load_scenes(&dir).unwrap().is_none(), "a folder without scenes has none");
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn the_six_reasons_are_all_common_in_generated_scenes() {
    let mut counts = [0usize; 6];
    let n = 2000;
    for i in 0..n {
        for (c, r) in counts.iter_mut().zip(scene_for(1, i, 64, 36).reasons()) {
            *c += r as usize;
        }
    }
    for (k, c) in counts.iter().enumerate() {
        let share = *c as f64 / n as f64;
        assert!((0.15..0.7).contains(&share), "reason {k} holds in {share:.2} of the scenes");
    }
}

#[test]
fn seeded_splits_are_80_20_and_reproducible() {
    let dir = std::env::temp_dir().join(format!("ria-seeded-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    generate(&dir, 50, 3, 64, 48, false).unwrap();
    let a = load_splits(&dir, SplitMode::Seeded, 9, &six()).unwrap();
    let b = load_splits(&dir, SplitMode::Seeded, 9, &six()).unwrap();
    assert_eq!(a.test.samples.len(), 10);
    assert_eq!(a.train.samples.len() + a.val.samples.len(), 40);
    assert_eq!(
        a.test.samples.iter().map(|s| &s.file_name).collect::<Vec<_>>(),
        b.test.samples.iter().map(|s| &s.file_name).collect::<Vec<_>>()
    );
    std::fs::remove_dir_all(&dir).unwrap();
}

/// Attention targets follow the label: the words of each reason are supervised with that
/// reason's pooled mask, everything else (delimiters, <EOS>, padding) with nothing; a
/// frame without a mask contributes nothing.
#[test]
fn supervision_targets_put_each_reasons_mask_on_its_words() {
    use ria::data::bddoia::Sample;
    use ria::data::loader::supervision_targets;
    use ria::data::masks::{batch_targets, ReasonMasks};
    use ria::data::reasons::Vocabulary;
    let vocab = Vocabulary::new(ReasonSet::Six);
    // 2×2 mask: reason 0 in the top-left quarter, reason 5 in the bottom row.
    let masks = ReasonMasks { bits: vec![1, 0, 32, 32], width: 2, height: 2 };
    let sample = |reasons: Vec<bool>| Sample {
        file_name: String::new(),
        image: PathBuf::new(),
        reasons,
        dataset_actions: vec![],
        mask: None,
    };
    let both = [true, false, false, false, false, true];
    let samples = [sample(both.to_vec()), sample(both.to_vec())];
    let refs: Vec<&Sample> = samples.iter().collect();
    let targets = batch_targets(&[Some(&masks), None], ReasonSet::Six, 6, (2, 2));
    let beta = supervision_targets(&refs, &vocab, &targets);
    assert_eq!(beta.shape.dims(), &[vocab.sentence_len() - 1, 2, 4]);
    let at = |t: usize, b: usize| beta.data[(t * 2 + b) * 4..(t * 2 + b + 1) * 4].to_vec();
    // Label: <SOS> obstacles on the left lane <;> solid line on the right <EOS> …; step t writes word t + 1.
    for t in 0..5 {
        assert_eq!(at(t, 0), vec![1.0, 0.0, 0.0, 0.0], "step {t}: a word of reason 0");
    }
    assert_eq!(at(5, 0), vec![0.0; 4], "the delimiter is not supervised");
    for t in 6..11 {
        assert_eq!(at(t, 0), vec![0.0, 0.0, 0.5, 0.5], "step {t}: a word of reason 5");
    }
    for t in 11..beta.shape.dim(0) {
        assert_eq!(at(t, 0), vec![0.0; 4], "<EOS> and padding are not supervised");
    }
    assert!(beta.data.chunks(4).skip(1).step_by(2).all(|row| row.iter().all(|&v| v == 0.0)), "no mask, no target");
}

/// A mask that is not 8-bit grayscale would not keep its bits: refused, with the file named.
#[test]
fn a_mask_that_is_not_8_bit_gray_is_refused() {
    let d = temp("mask16");
    let path = d.join("m.png");
    image::ImageBuffer::<image::Luma<u16>, Vec<u16>>::from_pixel(4, 4, image::Luma([256])).save(&path).unwrap();
    let err = ria::data::masks::ReasonMasks::load(&path).unwrap_err().to_string();
    assert!(err.contains("m.png") && err.contains("8-bit grayscale"), "{err}");
    image::GrayImage::from_pixel(4, 4, image::Luma([5])).save(&path).unwrap();
    let m = ria::data::masks::ReasonMasks::load(&path).unwrap();
    assert!(m.has(0) && !m.has(1) && m.has(2));
    std::fs::remove_dir_all(d).unwrap();
}

/// `generate --twins`: every second training frame is its predecessor with one cause
/// removed (its labels differ in exactly that reason) or, without a cause, an invariance
/// edit (the same labels); `train --pair-twins` shuffles the pairs as units, so each
/// shares a batch.
#[test]
fn twins_are_counterfactual_pairs_that_train_in_one_batch() {
    use ria::data::synthetic::{generate_into, load_twins, GenerateConfig};
    let dir = std::env::temp_dir().join(format!("ria-twins-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let cfg = GenerateConfig {
        count: 40,
        seed: 4,
        width: 96,
        height: 64,
        overwrite: false,
        counterfactuals: false,
        twins: true,
        preset: Default::default(),
        vary_camera: false,
        shift: None,
    };
    let report = generate_into(&dir, &cfg).unwrap();
    let train = report.per_split[0].1;
    let twins = load_twins(&dir).unwrap();
    assert_eq!(twins.len(), train / 2, "every second training frame is a twin");
    let scenes = load_scenes(&dir).unwrap().unwrap();
    for (original, twin) in &twins {
        let (a, b) = (scenes[original].reasons(), scenes[twin].reasons());
        let differ = a.iter().zip(&b).filter(|(x, y)| x != y).count();
        assert!(differ == 1 || (differ == 0 && !a.iter().any(|&r| r)), "{original} → {twin}: {a:?} → {b:?}");
        if differ == 1 {
            let k = (0..6).find(|&k| a[k] != b[k]).unwrap();
            assert!(a[k] && !b[k], "the twin loses a reason, never gains one");
        }
    }
    // Training keeps each pair together, at an even position of the epoch's order.
    let run_dir = dir.join("run");
    let settings = serde_json::json!({
        "data": dir, "out": run_dir, "width": 0.25, "depth": 1, "image_h": 64, "image_w": 96,
        "hidden": 8, "embed": 4, "batch_size": 4, "pair_twins": true
    });
    let mut log = Vec::new();
    let config = ria::train::config::TrainConfig::merge(None, settings.clone()).unwrap();
    let run = ria::train::run::Run::set_up(config, false, &mut log).unwrap();
    let order = run.epoch_order();
    let name = |i: usize| run.train_set[i].file_name.clone();
    for (original, twin) in &twins {
        let at = order.iter().position(|&i| name(i) == *original).unwrap();
        assert_eq!(at % 2, 0, "{original} starts a pair");
        assert_eq!(name(order[at + 1]), *twin);
    }
    // An odd batch cannot hold whole pairs: refused before anything is written.
    let mut odd = settings;
    odd["batch_size"] = serde_json::json!(3);
    odd["out"] = serde_json::json!(dir.join("odd"));
    let err = ria::train::run::Run::set_up(ria::train::config::TrainConfig::merge(None, odd).unwrap(), false, &mut log)
        .err()
        .unwrap()
        .to_string();
    assert!(err.contains("even --batch-size"), "{err}");
    assert!(!dir.join("odd").exists(), "a refused run writes nothing");
    std::fs::remove_dir_all(&dir).unwrap();
}
