//! The explanation sweep behind docs/explain.md's tables: the demo's settings with one
//! lever changed per row, five seeds each (each seed its own data set and training
//! seed), every model audited on its own test split with the other seeds' models of the
//! same row as the sanity checks' references and a model of its seed trained on permuted
//! labels (at the row's stride, where it changes the grid). Hours on two cores, so
//! ignored by default:
//!
//! ```text
//! RIA_SWEEP=/some/folder cargo test --release -- --ignored explanation_sweep --nocapture
//! ```
//!
//! Runs and audits already in the folder are reused when their settings match (a run's
//! `config.json`); it prints the tables in Markdown at the end.

use ria::audit::{audit, AuditConfig, AuditInputs};
use ria::data::bddoia::{load_named_split, MissingImages, SplitMode};
use ria::data::synthetic::{generate_into, load_scenes, GenerateConfig};
use ria::models::{InitState, RiaModel};
use ria::train::config::TrainConfig;
use ria::train::demo::{demo_config, FRAME};
use serde_json::Value;
use std::path::{Path, PathBuf};

const SEEDS: [u64; 5] = [2022, 7, 1, 2, 3];

/// A row of the sweep: its name and how it changes the demo's settings.
struct Row {
    name: &'static str,
    what: &'static str,
    twins: bool,
    change: fn(&mut TrainConfig),
}

const ROWS: [Row; 7] = [
    Row {
        name: "paper",
        what: "the paper's (no supervision, h₀ from the mean region, stride 32)",
        twins: false,
        change: |c| c.attention_supervision = 0.0,
    },
    Row { name: "demo", what: "**attention supervision λ = 1 (the demo)**", twins: false, change: |_| {} },
    Row { name: "zeros", what: "+ zero initial state", twins: false, change: |c| c.init_state = InitState::Zeros },
    Row { name: "stride16", what: "+ stride 16 (8×14 regions)", twins: false, change: |c| c.feature_stride = 16 },
    Row { name: "lambda0.3", what: "supervision λ = 0.3", twins: false, change: |c| c.attention_supervision = 0.3 },
    Row { name: "lambda3", what: "supervision λ = 3", twins: false, change: |c| c.attention_supervision = 3.0 },
    Row {
        name: "twins",
        what: "+ counterfactual pairs (half the training frames twins, each in its original's batch)",
        twins: true,
        change: |c| c.pair_twins = true,
    },
];

fn data(root: &Path, seed: u64, twins: bool) -> PathBuf {
    let dir = root.join(format!("data-{seed}{}", if twins { "-twins" } else { "" }));
    if !dir.join("scenes.jsonl").exists() {
        let cfg = GenerateConfig {
            count: 3000,
            seed,
            width: FRAME.1,
            height: FRAME.0,
            overwrite: true,
            counterfactuals: false,
            twins,
            preset: Default::default(),
            vary_camera: false,
            shift: None,
        };
        generate_into(&dir, &cfg).unwrap();
    }
    dir
}

/// Trains the run unless the folder holds a finished one with these settings.
pub(crate) fn trained(cfg: TrainConfig) -> PathBuf {
    let dir = cfg.out.clone();
    let model = dir.join("model.safetensors");
    if model.exists() {
        let before = TrainConfig::of_run(&dir).unwrap();
        assert_eq!(
            TrainConfig { force: cfg.force, ..before },
            cfg,
            "{} holds a run with other settings",
            dir.display()
        );
        if dir.join("metrics.jsonl").exists()
            && std::fs::read_to_string(dir.join("metrics.jsonl")).unwrap().lines().count() == cfg.epochs
        {
            return model;
        }
    }
    let stop = std::sync::atomic::AtomicBool::new(false);
    eprintln!("training {}", dir.display());
    ria::train::train(cfg, false, &stop, &mut std::io::sink()).unwrap();
    model
}

fn audited(root: &Path, row: &Row, seed: u64, models: &[PathBuf], permuted: &Path) -> Value {
    let me = SEEDS.iter().position(|&s| s == seed).unwrap();
    let path = root.join(row.name).join(seed.to_string()).join("audit.json");
    if path.exists() {
        return serde_json::from_str(&std::fs::read_to_string(&path).unwrap()).unwrap();
    }
    eprintln!("auditing {}", path.display());
    let data = data(root, seed, false);
    let (model, mut store) = RiaModel::load(&models[me]).unwrap();
    let vocab = model.vocabulary().unwrap();
    let test = load_named_split(&data, "test", SplitMode::Official, seed, vocab.set, false, MissingImages::Skip)
        .unwrap()
        .samples;
    let scenes = load_scenes(&data).unwrap();
    let load = |p: &Path| {
        let (m, s) = RiaModel::load(p).unwrap();
        (p.display().to_string(), m, s)
    };
    let inputs = AuditInputs {
        scenes: scenes.as_ref(),
        references: models.iter().enumerate().filter(|(k, _)| *k != me).map(|(_, p)| load(p)).collect(),
        label_randomized: Some(load(permuted)),
        data: Some(&data),
        familiarity: None,
        progress: None,
    };
    // The method comparison is tabled for the demo's and the paper's rows only.
    let methods_frames = if row.name == "demo" || row.name == "paper" { 40 } else { 0 };
    let cfg = AuditConfig { seed, methods_frames, ..AuditConfig::default() };
    let report = audit(&model, &mut store, &test, &vocab, &cfg, inputs).unwrap();
    ria::io::write_json(&path, &report).unwrap();
    serde_json::to_value(&report).unwrap()
}

pub(crate) fn at(v: &Value, pointer: &str) -> f64 {
    v.pointer(pointer).and_then(Value::as_f64).unwrap_or(f64::NAN)
}

/// "mean ± std" (sample std) of finite values.
pub(crate) fn spread(values: &[f64]) -> String {
    let v: Vec<f64> = values.iter().copied().filter(|x| x.is_finite()).collect();
    if v.is_empty() {
        return "–".into();
    }
    let mean = v.iter().sum::<f64>() / v.len() as f64;
    let sd = (v.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / (v.len().max(2) - 1) as f64).sqrt();
    format!("{mean:.3} ± {sd:.3}")
}

pub(crate) fn min(values: &[f64]) -> f64 {
    values.iter().copied().filter(|x| x.is_finite()).fold(f64::INFINITY, f64::min)
}

/// The six reasons' phrases, the audit's per-reason keys.
pub(crate) fn phrases() -> Vec<&'static str> {
    ria::data::reasons::ReasonSet::Six.phrases()
}

#[test]
#[ignore = "hours on two cores: the sweep behind docs/explain.md"]
fn explanation_sweep() {
    let root = PathBuf::from(std::env::var("RIA_SWEEP").unwrap_or_else(|_| "/tmp/ria-sweep".into()));
    std::fs::create_dir_all(&root).unwrap();
    // RIA_SWEEP_ROWS=demo,paper,... picks the rows and their order (all by default).
    let picked: Vec<&Row> = match std::env::var("RIA_SWEEP_ROWS") {
        Ok(names) => names
            .split(',')
            .map(|n| ROWS.iter().find(|r| r.name == n).unwrap_or_else(|| panic!("no sweep row {n}")))
            .collect(),
        Err(_) => ROWS.iter().collect(),
    };
    // The data randomization check's models: the demo's settings, 3 epochs, labels
    // permuted; with the row's stride where it changes the grid, since the maps compared
    // must be of one grid.
    let permuted = |row: &Row| -> Vec<PathBuf> {
        SEEDS
            .iter()
            .map(|&seed| {
                let mut cfg =
                    demo_config(&data(&root, seed, false), &root.join("permuted").join(seed.to_string()), 3, seed);
                (cfg.permute_labels, cfg.pair_twins) = (true, false);
                let mut changed = cfg.clone();
                (row.change)(&mut changed);
                if changed.feature_stride != cfg.feature_stride {
                    cfg.feature_stride = changed.feature_stride;
                    cfg.out = root.join(format!("permuted-stride{}", cfg.feature_stride)).join(seed.to_string());
                }
                trained(cfg)
            })
            .collect()
    };
    // Row by row: every seed's run (the references need them all), then every audit; the
    // tables so far are printed after each row, so a sweep stopped early still reports.
    let mut done: Vec<(&Row, Vec<Value>)> = Vec::new();
    for row in picked {
        let models: Vec<PathBuf> = SEEDS
            .iter()
            .map(|&seed| {
                let out = root.join(row.name).join(seed.to_string());
                let mut cfg = demo_config(&data(&root, seed, row.twins), &out, 10, seed);
                // The rows are on fixed-camera frames, pairs only where the row says.
                cfg.pair_twins = row.twins;
                (row.change)(&mut cfg);
                trained(cfg)
            })
            .collect();
        let permuted = permuted(row);
        let audits = SEEDS.iter().zip(&permuted).map(|(&seed, p)| audited(&root, row, seed, &models, p)).collect();
        done.push((row, audits));
        tables(&done);
    }
}

/// Prints docs/explain.md's tables for the rows audited so far.
fn tables(done: &[(&Row, Vec<Value>)]) {
    println!("\n| setting | reasons F1 | pointing | worst seed | mass in mask | flip rate | lowest reason, worst seed | collateral | invariance | attention–Δ Spearman | top cause | sanity passes | verdicts |");
    println!("| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |");
    for (row, a) in done {
        let each = |p: &str| a.iter().map(|v| at(v, p)).collect::<Vec<f64>>();
        let lowest: Vec<f64> = a
            .iter()
            .map(|v| {
                phrases()
                    .iter()
                    .map(|n| at(v, &format!("/counterfactual/per_reason/{n}/flip_rate")))
                    .fold(f64::INFINITY, f64::min)
            })
            .collect();
        let passes = a.iter().filter(|v| v.pointer("/sanity/passes").and_then(Value::as_bool) == Some(true)).count();
        let verdicts: Vec<&str> = a.iter().map(|v| v["faithfulness"].as_str().unwrap_or("?")).collect();
        println!(
            "| {} | {} | {} | {:.3} | {} | {} | {:.3} | {} | {} | {} | {} | {passes}/5 | {} |",
            row.what,
            spread(&each("/reasons_f1")),
            spread(&each("/grounding/pointing")),
            min(&each("/grounding/pointing")),
            spread(&each("/grounding/mass")),
            spread(&each("/counterfactual/flip_rate")),
            min(&lowest),
            spread(&each("/counterfactual/collateral_flip_rate")),
            spread(&each("/counterfactual/invariance_flip_rate")),
            spread(&each("/counterfactual/attention_spearman")),
            spread(&each("/counterfactual/attention_top_cause")),
            verdicts.join(", ")
        );
    }
    for (row, a) in done.iter().filter(|(r, _)| r.name == "demo" || r.name == "paper") {
        println!("\n{}: explanation methods (first 40 test frames of each seed)\n", row.what);
        println!("| method | pointing | mass | deletion AUC | insertion AUC | Spearman with Δ log p | top cause |");
        println!("| --- | --- | --- | --- | --- | --- | --- |");
        for m in ["attention", "gradcam", "input_x_gradient", "integrated_gradients"] {
            let each = |f: &str| a.iter().map(|v| at(v, &format!("/methods/{m}/{f}"))).collect::<Vec<f64>>();
            println!(
                "| {m} | {} | {} | {} | {} | {} | {} |",
                spread(&each("pointing")),
                spread(&each("mass")),
                spread(&each("deletion_auc")),
                spread(&each("insertion_auc")),
                spread(&each("counterfactual_spearman")),
                spread(&each("counterfactual_top_cause"))
            );
        }
        let ig = |f: &str| a.iter().map(|v| at(v, &format!("/methods/{f}"))).collect::<Vec<f64>>();
        println!(
            "\nintegrated gradients at 32 points: completeness error median {}, within 5 % {}",
            spread(&ig("integrated_gradients_completeness_error_median")),
            spread(&ig("integrated_gradients_complete_within_5_percent"))
        );
        println!("\n{}: sanity checks, Spearman with the trained model's maps (100 frames of each seed)\n", row.what);
        println!("| model | Spearman | SSIM | top cell |");
        println!("| --- | --- | --- | --- |");
        let stages: Vec<String> =
            a[0]["sanity"]["stages"].as_array().unwrap().iter().map(|s| s.as_str().unwrap().to_string()).collect();
        for stage in &stages {
            let each = |f: &str| a.iter().map(|v| at(v, &format!("/sanity/{stage}/{f}"))).collect::<Vec<f64>>();
            println!(
                "| {stage} | {} | {} | {} |",
                spread(&each("spearman")),
                spread(&each("ssim")),
                spread(&each("top_cell"))
            );
        }
        let refs = |f: &str| {
            a.iter()
                .flat_map(|v| {
                    v["sanity"]["references"]
                        .as_array()
                        .unwrap()
                        .iter()
                        .map(|r| r[f].as_f64().unwrap_or(f64::NAN))
                        .collect::<Vec<_>>()
                })
                .collect::<Vec<f64>>()
        };
        println!(
            "| references (the other seeds) | {} | {} | {} |",
            spread(&refs("spearman")),
            spread(&refs("ssim")),
            spread(&refs("top_cell"))
        );
    }
    println!("\nper seed (flip rate per reason, worst of the six; Spearman):");
    for (row, a) in done {
        let per_seed: Vec<String> = a
            .iter()
            .zip(SEEDS)
            .map(|(v, s)| {
                let low = phrases()
                    .iter()
                    .map(|n| at(v, &format!("/counterfactual/per_reason/{n}/flip_rate")))
                    .fold(f64::INFINITY, f64::min);
                format!(
                    "{s}: F1 {:.3} flip≥{low:.3} ρ {:.3}",
                    at(v, "/reasons_f1"),
                    at(v, "/counterfactual/attention_spearman")
                )
            })
            .collect();
        println!("{}: {}", row.name, per_seed.join("; "));
    }
}
