//! How valid each audit test that runs without scenes is, measured where the truth is
//! known (docs/explain.md, "Which tests hold without scenes"; src/audit/verdict.rs keeps
//! the figures as `VALIDITY`):
//! - each removal operator's rank agreement with the counterfactual Δ log p over
//!   (reason, cause) pairs (`counterfactual.operator_agreement`);
//! - each test's word against the counterfactuals' on models whose faithfulness they
//!   know: the shipped model, the model trained on permuted labels, the shipped model's
//!   attention replaced by uniform maps, the fixed-camera model on frames blurred by 3
//!   pixels (a shift that breaks it), and the shipped model on the `bdd-oia` preset.
//!
//! Then the `bdd-oia` preset with its scenes.jsonl removed, as a real data set is: the
//! verdict from the tests shown valid, against the full audit's.
//!
//! It reads the camera sweep's models (tests/it/camera.rs, run first) and takes about 20
//! minutes on two cores; ignored by default:
//!
//! ```text
//! RIA_CAMERA_SWEEP=/some/folder cargo test --release -- --ignored validity_sweep --nocapture
//! ```

use super::camera::condition_data;
use super::sweep::at;
use ria::audit::{audit, AuditConfig, AuditInputs, AuditReport};
use ria::data::bddoia::{load_named_split, MissingImages, SplitMode};
use ria::data::synthetic::{load_scenes, Preset};
use ria::models::RiaModel;
use std::path::{Path, PathBuf};

const TEST_SEED: u64 = 4711;

/// The audit of a model on a data set's test split; with `scenes` false, as if the data
/// set had no scenes.jsonl.
fn audited(model_file: &Path, data: &Path, scenes: bool, uniform_maps: bool) -> AuditReport {
    let (model, mut store) = RiaModel::load(model_file).unwrap();
    let vocab = model.vocabulary().unwrap();
    let test = load_named_split(data, "test", SplitMode::Official, TEST_SEED, vocab.set, false, MissingImages::Skip)
        .unwrap()
        .samples;
    let loaded = if scenes { load_scenes(data).unwrap() } else { None };
    let cfg =
        AuditConfig { seed: TEST_SEED, methods_frames: 0, sanity_frames: 0, uniform_maps, ..AuditConfig::default() };
    let inputs = AuditInputs { scenes: loaded.as_ref(), data: Some(data), ..AuditInputs::default() };
    audit(&model, &mut store, &test, &vocab, &cfg, inputs).unwrap()
}

/// Each test's word from an audit's figures.
fn words(r: &AuditReport) -> Vec<(&'static str, &'static str)> {
    let i = &r.interventions;
    ria::audit::test_words(
        r.road.as_ref(),
        (&i.blurred_pixels, &i.random_blurred_pixels),
        (&i.masked_pixels, &i.random_pixels),
        &r.deletion,
    )
}

#[test]
#[ignore = "about 20 minutes on two cores, after the camera sweep: the validity behind src/audit/verdict.rs"]
fn validity_sweep() {
    let root = PathBuf::from(std::env::var("RIA_CAMERA_SWEEP").unwrap_or_else(|_| "/tmp/ria-camera-sweep".into()));
    let model = |row: &str| root.join(row).join("2022").join("model.safetensors");
    let plain = condition_data(&root, ("128x224", Preset::Default, (128, 224), 1000), None);
    let blurred = condition_data(&root, ("blur3", Preset::Default, (128, 224), 1000), Some("blur=3"));
    let bdd = condition_data(&root, ("bdd-oia", Preset::BddOia, (720, 1280), 1100), None);
    let cases: [(&str, PathBuf, &Path, bool); 5] = [
        ("the shipped model", model("demo"), &plain, false),
        ("trained on permuted labels", model("demo-permuted"), &plain, false),
        ("its attention replaced by uniform maps", model("demo"), &plain, true),
        ("the fixed-camera model, frames blurred by 3 pixels", model("fixed"), &blurred, false),
        ("the shipped model on the bdd-oia preset", model("demo"), &bdd, false),
    ];
    let mut table = Vec::new();
    let mut agreement = Vec::new();
    for (name, file, data, uniform) in &cases {
        eprintln!("auditing: {name}");
        let r = audited(file, data, true, *uniform);
        let truth = r.faithfulness.clone();
        let v = serde_json::to_value(&r).unwrap();
        agreement.push(format!(
            "| {name} | {} | {} | {} |",
            ["grey", "blur", "road"]
                .map(|o| format!("{:.3}", at(&v, &format!("/counterfactual/operator_agreement/{o}"))))
                .join(" | "),
            at(&v, "/counterfactual/operator_agreement/road_count"),
            truth
        ));
        // Each test's word, capped by the share of warned frames as the verdict caps it.
        let share = r.warned_frames.unwrap_or(0) as f64 / r.images as f64;
        let ws = words(&r);
        let cells: Vec<String> = ws
            .iter()
            .map(|(_, w)| {
                let c = ria::audit::capped(w, share);
                let shown = if c == *w { w.to_string() } else { format!("{w} → {c}") };
                format!("{shown}{}", if (c == "faithful") == (truth == "faithful") { "" } else { " ✗" })
            })
            .collect();
        table.push(format!("| {name} | {truth} | {:.1} % | {} |", 100.0 * share, cells.join(" | ")));
    }
    println!("\n| model | grey | blur | road | pairs | counterfactual verdict |");
    println!("| --- | --- | --- | --- | --- | --- |");
    agreement.iter().for_each(|l| println!("{l}"));
    println!("\n| model | counterfactual verdict | frames warned | road | blurring | masking | deletion |");
    println!("| --- | --- | --- | --- | --- | --- | --- |");
    table.iter().for_each(|l| println!("{l}"));

    // The preset without its scenes, as a real data set: the verdict of the tests shown
    // valid, against the full audit's on the same frames.
    let bare = root.join("condition-bdd-oia-no-scenes");
    if !bare.exists() {
        copy_without_scenes(&bdd, &bare);
    }
    for (name, file) in [("shipped", model("demo")), ("fixed-camera", model("fixed"))] {
        let full = audited(&file, &bdd, true, false);
        let without = audited(&file, &bare, false, false);
        println!(
            "\nbdd-oia, the {name} model: with scenes {} (decided by {:?}); without {} (decided by {:?})",
            full.faithfulness,
            full.verdict.decided_by.iter().map(|d| d.test).collect::<Vec<_>>(),
            without.faithfulness,
            without.verdict.decided_by.iter().map(|d| (d.test, d.word)).collect::<Vec<_>>()
        );
        println!("  {}", without.verdict.lines.last().unwrap());
    }
}

/// A data set's folder without its scenes.jsonl (the frames, masks and label files), as a
/// real data set is.
pub fn copy_without_scenes(from: &Path, to: &Path) {
    for entry in walk(from) {
        let rel = entry.strip_prefix(from).unwrap();
        if rel == Path::new("scenes.jsonl") {
            continue;
        }
        let target = to.join(rel);
        std::fs::create_dir_all(target.parent().unwrap()).unwrap();
        std::fs::copy(&entry, &target).unwrap();
    }
}

fn walk(dir: &Path) -> Vec<PathBuf> {
    let mut out = Vec::new();
    for e in std::fs::read_dir(dir).unwrap().flatten() {
        let p = e.path();
        if p.is_dir() {
            out.extend(walk(&p));
        } else {
            out.push(p);
        }
    }
    out
}
