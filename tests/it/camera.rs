//! The camera sweep behind weights/README.md's and docs/explain.md's robustness tables:
//! the demo's model trained on the demo's data (`demo_data`: every frame filmed by its
//! own camera, counterfactual pairs in one batch) and, as the baseline, on the same
//! scenes as rendered at 128 × 224 without pairs, three seeds each, every model audited on the test split
//! of seed 4711 under each condition a camera brings: filmed at 128 × 224, 180 × 320,
//! 360 × 640 and 720 × 1280 (the loader resizing each to the model's input), and the
//! `bdd-oia` preset's dash-cam frames. About an hour on two cores, so ignored by default:
//!
//! ```text
//! RIA_CAMERA_SWEEP=/some/folder cargo test --release -- --ignored camera_sweep --nocapture
//! ```
//!
//! Runs and audits already in the folder are reused (a run's `config.json` must match).
//! The demo rows' seed-2022 model is `ria demo`'s (weights/demo.safetensors), seed 7's
//! is weights/demo-reference.safetensors; the permuted-label model of seed 2022
//! (weights/demo-permuted.safetensors) is trained here too.

use super::sweep::{at, min, phrases, spread, trained};
use ria::audit::{audit, AuditConfig, AuditInputs};
use ria::data::bddoia::{load_named_split, MissingImages, SplitMode};
use ria::data::synthetic::{generate_into, load_scenes, GenerateConfig, Preset, Shift};
use ria::models::RiaModel;
use ria::train::demo::{demo_config, demo_data, FRAME};
use serde_json::Value;
use std::path::{Path, PathBuf};

const SEEDS: [u64; 3] = [2022, 7, 1];
/// The seed of every condition's scenes: none of the training seeds.
const TEST_SEED: u64 = 4711;

/// A condition: its name, the preset and frame size its data set is generated at, and
/// how many frames (150 or more of them test frames the loader keeps).
const CONDITIONS: [(&str, Preset, (usize, usize), usize); 5] = [
    ("128x224", Preset::Default, (128, 224), 1000),
    ("180x320", Preset::Default, (180, 320), 1000),
    ("360x640", Preset::Default, (360, 640), 1000),
    ("720x1280", Preset::Default, (720, 1280), 1000),
    ("bdd-oia", Preset::BddOia, (720, 1280), 1100),
];

/// The shifts the audit's robustness section applies to the 128 × 224 condition's scenes.
pub const SHIFTS: &str =
    "size=180x320,size=720x1280,brightness=0.6,brightness=1.5,contrast=0.6,blur=1.5,blur=3,jpeg=20,noise=0.06,noise=0.15,pitch=0.05";

fn generated(dir: PathBuf, cfg: GenerateConfig) -> PathBuf {
    if !dir.join("scenes.jsonl").exists() {
        generate_into(&dir, &cfg).unwrap();
    }
    dir
}

/// The training data of a seed: the demo's 3,000 scenes (`demo_data`: every frame its
/// own camera, counterfactual pairs), or the same scenes of 128 × 224 as the scene
/// renders them, without pairs.
fn training_data(root: &Path, seed: u64, demo: bool) -> PathBuf {
    let cfg = match demo {
        true => demo_data(3000, seed, Preset::Default),
        false => GenerateConfig {
            count: 3000,
            seed,
            width: FRAME.1,
            height: FRAME.0,
            overwrite: true,
            counterfactuals: false,
            twins: false,
            preset: Preset::Default,
            vary_camera: false,
            shift: None,
        },
    };
    generated(root.join(format!("data-{seed}{}", if demo { "-demo" } else { "" })), cfg)
}

/// A row's settings: the demo's, or the same without pairs on the fixed-camera frames.
fn row_config(root: &Path, row: &str, seed: u64, demo: bool) -> ria::train::config::TrainConfig {
    let mut cfg = demo_config(&training_data(root, seed, demo), &root.join(row).join(seed.to_string()), 10, seed);
    cfg.pair_twins = demo;
    cfg
}

/// A condition's test scenes of seed 4711 in `root/condition-NAME`, generated once,
/// optionally filmed under a shift (`ria generate --shift`).
pub fn condition_data(
    root: &Path,
    (name, preset, (h, w), count): (&str, Preset, (usize, usize), usize),
    shift: Option<&str>,
) -> PathBuf {
    let cfg = GenerateConfig {
        count,
        seed: TEST_SEED,
        width: w,
        height: h,
        overwrite: true,
        counterfactuals: false,
        twins: false,
        preset,
        vary_camera: false,
        shift: shift.map(|s| Shift::parse(s).unwrap()),
    };
    generated(root.join(format!("condition-{name}")), cfg)
}

/// A model's audit on a condition's test split: the counterfactuals (and, on the first
/// condition, the robustness section's shifts), no method comparison or sanity checks.
fn audited(root: &Path, model_file: &Path, tag: &str, condition: &str, data: &Path, shifts: bool) -> Value {
    let path = root.join("audits").join(format!("{tag}-{condition}.json"));
    if path.exists() {
        return serde_json::from_str(&std::fs::read_to_string(&path).unwrap()).unwrap();
    }
    eprintln!("auditing {tag} on {condition}");
    let (model, mut store) = RiaModel::load(model_file).unwrap();
    let vocab = model.vocabulary().unwrap();
    let test = load_named_split(data, "test", SplitMode::Official, TEST_SEED, vocab.set, false, MissingImages::Skip)
        .unwrap()
        .samples;
    assert!(test.len() >= 150, "{condition}: {} test frames", test.len());
    let scenes = load_scenes(data).unwrap();
    let mut cfg = AuditConfig { seed: TEST_SEED, methods_frames: 0, sanity_frames: 0, ..AuditConfig::default() };
    if shifts {
        cfg.shifts = Shift::parse_list(SHIFTS).unwrap();
    }
    let inputs = AuditInputs { scenes: scenes.as_ref(), ..AuditInputs::default() };
    let report = audit(&model, &mut store, &test, &vocab, &cfg, inputs).unwrap();
    std::fs::create_dir_all(path.parent().unwrap()).unwrap();
    ria::io::write_json(&path, &report).unwrap();
    serde_json::to_value(&report).unwrap()
}

/// The lowest per-reason flip rate of an audit (or of its robustness entry `prefix`).
fn lowest_flip(v: &Value, prefix: &str) -> f64 {
    phrases()
        .iter()
        .map(|n| at(v, &format!("{prefix}/counterfactual/per_reason/{n}/flip_rate")))
        .fold(f64::INFINITY, f64::min)
}

#[test]
#[ignore = "about an hour on two cores: the camera sweep behind weights/README.md"]
fn camera_sweep() {
    let root = PathBuf::from(std::env::var("RIA_CAMERA_SWEEP").unwrap_or_else(|_| "/tmp/ria-camera-sweep".into()));
    std::fs::create_dir_all(&root).unwrap();
    let mut rows: Vec<(&str, Vec<PathBuf>)> = Vec::new();
    for (row, demo) in [("fixed", false), ("demo", true)] {
        let models = SEEDS.iter().map(|&seed| trained(row_config(&root, row, seed, demo))).collect();
        rows.push((row, models));
    }
    let mut permuted = row_config(&root, "demo-permuted", 2022, true);
    permuted.epochs = 3;
    permuted.permute_labels = true;
    eprintln!("the permuted-label model: {}", trained(permuted).display());

    println!("\n| condition | training | reasons F1 | lowest reason's flip rate (worst seed) | collateral | invariance | attention–Δ Spearman | verdicts |");
    println!("| --- | --- | --- | --- | --- | --- | --- | --- |");
    let mut per_seed = Vec::new();
    for (k, condition) in CONDITIONS.iter().enumerate() {
        let data = condition_data(&root, *condition, None);
        for (row, models) in &rows {
            let audits: Vec<Value> = models
                .iter()
                .zip(SEEDS)
                .map(|(m, seed)| audited(&root, m, &format!("{row}-{seed}"), condition.0, &data, k == 0))
                .collect();
            let each = |p: &str| audits.iter().map(|v| at(v, p)).collect::<Vec<f64>>();
            let lowest: Vec<f64> = audits.iter().map(|v| lowest_flip(v, "")).collect();
            let verdicts: Vec<&str> = audits.iter().map(|v| v["faithfulness"].as_str().unwrap_or("?")).collect();
            println!(
                "| {} | {row} | {} | {} ({:.3}) | {} | {} | {} | {} |",
                condition.0,
                spread(&each("/reasons_f1")),
                spread(&lowest),
                min(&lowest),
                spread(&each("/counterfactual/collateral_flip_rate")),
                spread(&each("/counterfactual/invariance_flip_rate")),
                spread(&each("/counterfactual/attention_spearman")),
                verdicts.join(", ")
            );
            let seeds: Vec<String> = audits
                .iter()
                .zip(SEEDS)
                .zip(&lowest)
                .map(|((v, s), low)| {
                    format!(
                        "{s}: F1 {:.3} flip≥{low:.3} coll {:.3} inv {:.3} ρ {:.3}",
                        at(v, "/reasons_f1"),
                        at(v, "/counterfactual/collateral_flip_rate"),
                        at(v, "/counterfactual/invariance_flip_rate"),
                        at(v, "/counterfactual/attention_spearman")
                    )
                })
                .collect();
            per_seed.push(format!("{} {row}: {}", condition.0, seeds.join("; ")));
        }
    }
    println!("\nper seed:\n{}", per_seed.join("\n"));
    robustness_table(&root, &rows);
}

/// The robustness section of the 128 × 224 condition's audits, per shift and row.
fn robustness_table(root: &Path, rows: &[(&str, Vec<PathBuf>)]) {
    println!("\n| shift | training | reasons F1 | flip rate | collateral | invariance | Spearman | map stability | max-sensitivity |");
    println!("| --- | --- | --- | --- | --- | --- | --- | --- | --- |");
    for shift in Shift::parse_list(SHIFTS).unwrap() {
        for (row, _) in rows {
            let audits: Vec<Value> = SEEDS
                .iter()
                .map(|seed| {
                    let path = root.join("audits").join(format!("{row}-{seed}-{}.json", CONDITIONS[0].0));
                    serde_json::from_str(&std::fs::read_to_string(path).unwrap()).unwrap()
                })
                .collect();
            let each = |f: &str| {
                audits.iter().map(|v| at(v, &format!("/robustness/{}/{f}", shift.name()))).collect::<Vec<f64>>()
            };
            println!(
                "| {} | {row} | {} | {} | {} | {} | {} | {} | {} |",
                shift.name(),
                spread(&each("reasons_f1")),
                spread(&each("flip_rate")),
                spread(&each("collateral_flip_rate")),
                spread(&each("invariance_flip_rate")),
                spread(&each("attention_spearman")),
                spread(&each("map_stability")),
                spread(&each("max_sensitivity"))
            );
        }
    }
}
