//! `ria reproduce`: the paper's Table 2 and Figure 4 in one command.
//!
//! Chen et al. (TRB 2022) train three models on BDD-OIA's six "can't turn" reasons and
//! report on the test split (Table 2):
//!
//! | model            | avg BLEU | reasons F1_all | reasons mF1 | actions F1_all | actions mF1 |
//! | ---------------- | -------- | -------------- | ----------- | -------------- | ----------- |
//! | MobileNet (gate) | 0.478    | 0.521          | 0.682       | 0.917          | 0.847       |
//! | ResNet (gate)    | 0.473    | 0.529          | 0.678       | 0.917          | 0.847       |
//! | ResNet (no gate) | 0.497    | 0.538          | 0.702       | 0.917          | 0.848       |
//!
//! Each row here is a `ria train` run with the authors' settings (`TrainConfig::default`,
//! the encoder frozen on a cached feature pass unless `fine_tune`), overridden by the
//! user's settings file where given (how the synthetic test runs small encoders), trained
//! once per seed (`seeds`: the settings' seed, then the next ones), then `evaluate`d on
//! the test split and, on `audit_count` test frames of the first seed's run, `audit`ed.
//! The runs live in `out/<row>/seed-<seed>/`; a run whose `eval.json` exists is done, a
//! run with a `state.safetensors` continues where it stopped (`ria train --resume`), so
//! running the same command again after an interruption finishes the reproduction.
//!
//! What is printed and written at the end (`table.rs`): the blind baselines of the test
//! frames first; each row's figures as the mean over seeds with their spread and their
//! 95 % interval over the test frames, the paper's figure and whether it lies inside that
//! interval; the paired comparisons of the rows the paper compares; `reproduce.json`;
//! `curves.png` (Figure 4: each row's training curves, the mean over seeds with a band of
//! ± one standard deviation).

mod rows;
mod table;

use rows::SeedRun;
pub use rows::{PaperRow, ReproduceConfig, Reproduction, RowComparison, RowResult, COLUMNS, COMPARED, TABLE2};
pub use table::table;

use crate::audit::{audit, AuditConfig};
use crate::data::bddoia::{load_labels, load_named_split, MissingImages};
use crate::error::{Error, Result};
use crate::eval::intervals::attach_intervals;
use crate::eval::report::evaluate;
use crate::eval::stats::Bootstrap;
use crate::models::RiaModel;
use crate::train::config::TrainConfig;
use crate::train::{train, Outcome};
use serde::Serialize;
use std::io::Write;
use std::path::Path;
use std::sync::atomic::AtomicBool;

/// A row's training settings: the defaults, the user's file (its top-level settings,
/// then those under the row's encoder name, `"resnet50": {…}` or `"mobilenet_v2": {…}`,
/// since a width means channels for one and a multiplier for the other), then the row's
/// encoder, gate, weights and folder.
pub fn row_config(cfg: &ReproduceConfig, row: &PaperRow) -> Result<TrainConfig> {
    let mut settings = match &cfg.settings {
        Some(path) => read_json::<serde_json::Value>(path)?,
        None => serde_json::json!({}),
    };
    let Some(map) = settings.as_object_mut() else {
        return Err(Error::new(format!(
            "{}: expected a JSON object of settings",
            cfg.settings.as_ref().unwrap().display()
        )));
    };
    let specific = map.remove(row.arch).unwrap_or(serde_json::json!({}));
    map.remove(if row.arch == "resnet50" { "mobilenet_v2" } else { "resnet50" });
    let mut merged = settings;
    if let (Some(m), Some(s)) = (merged.as_object_mut(), specific.as_object()) {
        m.extend(s.clone());
    } else {
        return Err(Error::new(format!("settings for {}: expected a JSON object", row.arch)));
    }
    let mut train = TrainConfig::merge(None, merged)
        .map_err(|e| e.context(cfg.settings.as_ref().map_or("settings".into(), |p| p.display().to_string())))?;
    train.data = cfg.data.clone();
    train.out = cfg.out.join(row.slug);
    train.arch = row.arch.to_string();
    train.gate = row.gate;
    train.freeze_encoder = !cfg.fine_tune;
    train.weights = if row.arch == "resnet50" { cfg.resnet50.clone() } else { cfg.mobilenet_v2.clone() };
    train.force = true;
    train.out = train.out.join(format!("seed-{}", train.seed));
    crate::train::model_config(&train)?.check().map_err(|e| e.context(row.name))?;
    Ok(train)
}

/// Trains, evaluates and audits every run not yet done; then the table and the figure.
/// Returns None when a training was interrupted (its checkpoint is saved).
pub fn reproduce(cfg: &ReproduceConfig, stop: &AtomicBool, log: &mut dyn Write) -> Result<Option<Reproduction>> {
    if cfg.seeds == 0 {
        return Err(Error::new("reproduce: --seeds must be at least 1"));
    }
    // Every run's settings are checked before anything runs.
    let mut trains: Vec<Vec<TrainConfig>> = Vec::new();
    for row in &TABLE2 {
        let first = row_config(cfg, row)?;
        trains.push((0..cfg.seeds as u64).map(|k| seeded(&first, first.seed + k, cfg, row)).collect());
    }
    for w in [&cfg.resnet50, &cfg.mobilenet_v2].into_iter().flatten() {
        if !w.is_file() {
            return Err(Error::new(format!("{}: no such weights file", w.display())));
        }
    }
    // One reproduction writes a folder at a time: the lock is held until the end (each
    // run also holds its own folder's).
    let lock = crate::train::lock::FolderLock::acquire(&cfg.out)?;
    match reproduce_locked(cfg, trains, stop, log) {
        Err(e) => {
            lock.undo();
            Err(e)
        }
        done => done,
    }
}

/// [`reproduce`] with the folder held.
fn reproduce_locked(
    cfg: &ReproduceConfig,
    trains: Vec<Vec<TrainConfig>>,
    stop: &AtomicBool,
    log: &mut dyn Write,
) -> Result<Option<Reproduction>> {
    // Runs already in `out` count only when they were made for these data and settings.
    let labels = labels_digest(&cfg.data)?;
    for train in trains.iter().flatten() {
        let Some(differences) = stale(train, &labels)? else { continue };
        let dir = &train.out;
        if !cfg.force {
            return Err(Error::new(format!(
                "{} was computed for other {}: pass --force to recompute it, or another --out",
                dir.display(),
                differences.join(", ")
            )));
        }
        writeln!(log, "{} was computed for other {}: recomputing it", dir.display(), differences.join(", ")).ok();
        std::fs::remove_dir_all(dir).map_err(|e| Error::new(format!("removing {}: {e}", dir.display())))?;
    }
    let mut rows = Vec::new();
    let total = TABLE2.len() * cfg.seeds;
    for (i, (row, runs)) in TABLE2.iter().zip(trains).enumerate() {
        let mut done = Vec::new();
        for (k, train_cfg) in runs.into_iter().enumerate() {
            let n = i * cfg.seeds + k + 1;
            writeln!(log, "\n[{n}/{total}] {} seed {} in {}", row.name, train_cfg.seed, train_cfg.out.display()).ok();
            match run_seed(cfg, train_cfg, k == 0, &labels, stop, log)? {
                Some(run) => done.push(run),
                None => return Ok(None),
            }
        }
        rows.push((row, done));
    }
    let reproduction = table::summarize(cfg, rows)?;
    crate::io::write_json(&cfg.out.join("reproduce.json"), &reproduction)?;
    table::plot_curves(&cfg.out, &reproduction)?;
    Ok(Some(reproduction))
}

/// The row's settings with seed `seed` and its folder.
fn seeded(first: &TrainConfig, seed: u64, cfg: &ReproduceConfig, row: &PaperRow) -> TrainConfig {
    TrainConfig { seed, out: cfg.out.join(row.slug).join(format!("seed-{seed}")), ..first.clone() }
}

/// The file in each run's folder that says what it was computed for.
const KEY_FILE: &str = "reproduce-key.json";

/// What a run was computed for: its training settings (without `force`, and without
/// `out`, which is the folder itself) and a digest of the data's label files.
#[derive(Debug, PartialEq, Serialize, serde::Deserialize)]
struct RunKey {
    settings: serde_json::Map<String, serde_json::Value>,
    labels: String,
}

impl RunKey {
    fn of(train: &TrainConfig, labels: &str) -> Result<RunKey> {
        let value = serde_json::to_value(train).map_err(|e| Error::new(e.to_string()))?;
        Ok(RunKey { settings: comparable(value), labels: labels.to_string() })
    }
}

/// A settings object without the entries that do not change what a run computes.
fn comparable(value: serde_json::Value) -> serde_json::Map<String, serde_json::Value> {
    let mut map = value.as_object().cloned().unwrap_or_default();
    map.remove("force");
    map.remove("out");
    map
}

/// FNV-1a of every label file of the data set (each split's actions and reasons, and the
/// generator's scenes.jsonl when there is one), by name: what the rows' figures depend on
/// besides the images.
fn labels_digest(data: &Path) -> Result<String> {
    let mut digest = crate::rng::fnv1a64(b"");
    let mut names: Vec<String> = crate::data::bddoia::SPLITS
        .iter()
        .flat_map(|split| ["actions", "reasons"].map(|kind| format!("{split}_25k_images_{kind}.json")))
        .collect();
    names.push("scenes.jsonl".into());
    for name in names {
        let path = data.join(&name);
        let Ok(bytes) = std::fs::read(&path) else { continue };
        digest = crate::rng::fnv1a64_continue(digest, name.as_bytes());
        digest = crate::rng::fnv1a64_continue(digest, &bytes);
    }
    Ok(format!("{digest:016x}"))
}

/// What differs between what `train.out` was computed for and what is asked now (the
/// settings by name, "data labels"), or None when it holds no run or the same one. A
/// folder with a checkpoint but no key yet (a training interrupted before it finished)
/// is compared by its config.json.
fn stale(train: &TrainConfig, labels: &str) -> Result<Option<Vec<String>>> {
    let dir = &train.out;
    let wanted = RunKey::of(train, labels)?;
    let found = if dir.join(KEY_FILE).is_file() {
        read_json::<RunKey>(&dir.join(KEY_FILE))?
    } else if dir.join("config.json").is_file() {
        RunKey { settings: comparable(read_json(&dir.join("config.json"))?), labels: labels.to_string() }
    } else {
        return Ok(None);
    };
    let mut differences: Vec<String> = wanted
        .settings
        .iter()
        .filter(|(name, value)| found.settings.get(*name) != Some(value))
        .map(|(name, _)| name.clone())
        .collect();
    if found.labels != wanted.labels {
        differences.push("data labels".into());
    }
    Ok((!differences.is_empty()).then_some(differences))
}

/// One run: train (or continue), evaluate, audit; each step skipped when its file exists.
fn run_seed(
    cfg: &ReproduceConfig,
    train_cfg: TrainConfig,
    audited: bool,
    labels: &str,
    stop: &AtomicBool,
    log: &mut dyn Write,
) -> Result<Option<SeedRun>> {
    let dir = train_cfg.out.clone();
    let key = RunKey::of(&train_cfg, labels)?;
    let (eval_path, audit_path) = (dir.join("eval.json"), dir.join("audit.json"));
    let (split, seed) = (train_cfg.split, train_cfg.seed);
    if !eval_path.is_file() {
        let outcome = if dir.join("state.safetensors").is_file() {
            writeln!(log, "continuing the run where it stopped").ok();
            train(TrainConfig::of_run(&dir)?, true, stop, log)?
        } else {
            train(train_cfg, false, stop, log)?
        };
        if let Outcome::Interrupted { .. } = outcome {
            return Ok(None);
        }
        crate::io::write_json(&dir.join(KEY_FILE), &key)?;
    }
    let (model, mut store) = RiaModel::load(&dir.join("model.safetensors"))?;
    let vocab = model.vocabulary()?;
    let test = load_named_split(&cfg.data, "test", split, seed, vocab.set, true, MissingImages::Skip)?.samples;
    let (train_labels, _) = load_labels(&cfg.data, "train", vocab.set, true)?;
    let eval: serde_json::Value = if eval_path.is_file() {
        read_json(&eval_path)?
    } else {
        writeln!(log, "evaluating on {} test frames", test.len()).ok();
        let mut report = evaluate(&model, &mut store, &test, &vocab, 16, 1)?;
        report.attach_baselines(&vocab, &train_labels, 200, seed);
        attach_intervals(&mut report, &Bootstrap { resamples: cfg.bootstrap, seed });
        crate::io::write_json(&eval_path, &report)?;
        serde_json::to_value(&report).map_err(|e| Error::new(e.to_string()))?
    };
    let predictions = crate::eval::predictions::predictions(&eval_path)?;
    let truth: Vec<Vec<bool>> = predictions.iter().map(|p| p.truth.clone()).collect();
    let baselines = crate::eval::baselines::baselines(vocab.set, &train_labels, &truth, 200, seed);
    let audit = if !audited || cfg.audit_count == 0 || test.is_empty() {
        None
    } else if audit_path.is_file() {
        Some(headline(&read_json::<serde_json::Value>(&audit_path)?))
    } else {
        writeln!(log, "auditing the explanations of {} test frames", cfg.audit_count.min(test.len())).ok();
        let frames: Vec<_> = test.iter().take(cfg.audit_count).cloned().collect();
        let scenes = crate::data::synthetic::load_scenes(&cfg.data)?;
        let inputs = crate::audit::AuditInputs { scenes: scenes.as_ref(), data: Some(&cfg.data), ..Default::default() };
        let audited =
            audit(&model, &mut store, &frames, &vocab, &AuditConfig { seed, ..AuditConfig::default() }, inputs)?;
        crate::io::write_json(&audit_path, &audited)?;
        Some(headline(&serde_json::to_value(&audited).map_err(|e| Error::new(e.to_string()))?))
    };
    Ok(Some(SeedRun { dir, seed, eval, predictions, baselines, audit }))
}

fn read_json<T: serde::de::DeserializeOwned>(path: &Path) -> Result<T> {
    let text = std::fs::read_to_string(path).map_err(|e| Error::new(format!("reading {}: {e}", path.display())))?;
    serde_json::from_str(&text).map_err(|e| Error::new(format!("{}: {e}", path.display())))
}

/// The audit figures the table shows, by their stable JSON keys.
fn headline(audit: &serde_json::Value) -> serde_json::Value {
    let at = |path: &str| audit.pointer(path).cloned().unwrap_or(serde_json::Value::Null);
    serde_json::json!({
        "images": at("/images"),
        "pointing": at("/grounding/pointing"),
        "mass": at("/grounding/mass"),
        "permuted_f1_drop": at("/interventions/permuted/f1_drop"),
        "masked_removed": at("/interventions/masked_pixels/removed"),
        "random_removed": at("/interventions/random_pixels/removed"),
    })
}
