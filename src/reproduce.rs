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
//! user's settings file where given (how the synthetic test runs small encoders), then
//! `evaluate` on the test split and, on `audit_count` test frames, `audit`. The rows'
//! runs live in `out/<row>/`; a row whose `eval.json` exists is done, a row with a
//! `state.safetensors` continues where it stopped (`ria train --resume`), so running the
//! same command again after an interruption finishes the reproduction. The table (ours,
//! the paper's, the difference), `reproduce.json` and `curves.png` (the three runs'
//! training curves on one plot, the Figure 4 analogue) are written at the end.

use crate::audit::{audit, AuditConfig};
use crate::data::bddoia::load_named_split;
use crate::error::{Error, Result};
use crate::eval::report::evaluate;
use crate::models::RiaModel;
use crate::train::config::TrainConfig;
use crate::train::state::{read_progress, EpochMetrics};
use crate::train::{train, Outcome};
use serde::Serialize;
use std::io::Write;
use std::path::{Path, PathBuf};
use std::sync::atomic::AtomicBool;

/// One row of Table 2: which encoder, with or without the gate, and the paper's figures
/// (avg BLEU, reasons F1_all, reasons mF1, actions F1_all, actions mF1).
#[derive(Clone, Copy, Debug)]
pub struct PaperRow {
    pub name: &'static str,
    /// The row's folder under `out`.
    pub slug: &'static str,
    pub arch: &'static str,
    pub gate: bool,
    pub figures: [f64; 5],
}

/// Table 2 of the paper.
pub const TABLE2: [PaperRow; 3] = [
    PaperRow {
        name: "MobileNet (gate)",
        slug: "mobilenet-gate",
        arch: "mobilenet_v2",
        gate: true,
        figures: [0.478, 0.521, 0.682, 0.917, 0.847],
    },
    PaperRow {
        name: "ResNet (gate)",
        slug: "resnet-gate",
        arch: "resnet50",
        gate: true,
        figures: [0.473, 0.529, 0.678, 0.917, 0.847],
    },
    PaperRow {
        name: "ResNet (no gate)",
        slug: "resnet-no-gate",
        arch: "resnet50",
        gate: false,
        figures: [0.497, 0.538, 0.702, 0.917, 0.848],
    },
];

/// The columns of Table 2.
pub const COLUMNS: [&str; 5] = ["avg BLEU", "reasons F1_all", "reasons mF1", "actions F1_all", "actions mF1"];

#[derive(Clone, Debug)]
pub struct ReproduceConfig {
    pub data: PathBuf,
    pub out: PathBuf,
    /// torchvision weights for the encoders (tools/export_torchvision.py).
    pub resnet50: Option<PathBuf>,
    pub mobilenet_v2: Option<PathBuf>,
    /// Train the encoders end to end instead of on cached features.
    pub fine_tune: bool,
    /// A JSON file of `ria train` settings applied to every row (over the defaults).
    pub settings: Option<PathBuf>,
    /// Test frames each row's audit covers (0: no audit).
    pub audit_count: usize,
}

#[derive(Clone, Debug, Serialize)]
pub struct RowResult {
    pub name: String,
    pub run: PathBuf,
    /// Ours, in the order of `COLUMNS`.
    pub ours: [f64; 5],
    pub paper: [f64; 5],
    pub difference: [f64; 5],
    pub test_frames: usize,
    pub epochs: usize,
    pub training_seconds: f64,
    /// The audit's headline figures, when it ran.
    pub audit: Option<serde_json::Value>,
}

#[derive(Clone, Debug, Serialize)]
pub struct Reproduction {
    pub data: PathBuf,
    pub rows: Vec<RowResult>,
}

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
    crate::train::model_config(&train)?.check().map_err(|e| e.context(row.name))?;
    Ok(train)
}

/// Trains, evaluates and audits every row not yet done; then the table and the figure.
/// Returns None when a training was interrupted (its checkpoint is saved).
pub fn reproduce(cfg: &ReproduceConfig, stop: &AtomicBool, log: &mut dyn Write) -> Result<Option<Reproduction>> {
    // Every row's settings are checked before anything runs.
    let trains: Vec<TrainConfig> = TABLE2.iter().map(|r| row_config(cfg, r)).collect::<Result<_>>()?;
    for w in [&cfg.resnet50, &cfg.mobilenet_v2].into_iter().flatten() {
        if !w.is_file() {
            return Err(Error::new(format!("{}: no such weights file", w.display())));
        }
    }
    std::fs::create_dir_all(&cfg.out).map_err(|e| Error::new(format!("creating {}: {e}", cfg.out.display())))?;
    let mut rows = Vec::new();
    for (i, (row, train_cfg)) in TABLE2.iter().zip(trains).enumerate() {
        writeln!(log, "\n[{}/3] {} in {}", i + 1, row.name, train_cfg.out.display()).ok();
        match run_row(cfg, row, train_cfg, stop, log)? {
            Some(result) => rows.push(result),
            None => return Ok(None),
        }
    }
    let reproduction = Reproduction { data: cfg.data.clone(), rows };
    crate::io::write_json(&cfg.out.join("reproduce.json"), &reproduction)?;
    plot_curves(&cfg.out, &reproduction)?;
    Ok(Some(reproduction))
}

/// One row: train (or continue), evaluate, audit; each step skipped when its file exists.
fn run_row(
    cfg: &ReproduceConfig,
    row: &PaperRow,
    train_cfg: TrainConfig,
    stop: &AtomicBool,
    log: &mut dyn Write,
) -> Result<Option<RowResult>> {
    let dir = train_cfg.out.clone();
    let (eval_path, audit_path) = (dir.join("eval.json"), dir.join("audit.json"));
    let split = train_cfg.split;
    let seed = train_cfg.seed;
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
    }
    let (model, mut store) = RiaModel::load(&dir.join("model.safetensors"))?;
    let vocab = model.vocabulary()?;
    let test = load_named_split(&cfg.data, "test", split, seed, vocab.set, true)?;
    let report: serde_json::Value = if eval_path.is_file() {
        read_json(&eval_path)?
    } else {
        writeln!(log, "evaluating on {} test frames", test.len()).ok();
        let report = evaluate(&model, &mut store, &test, &vocab, 16, 1)?;
        crate::io::write_json(&eval_path, &report)?;
        serde_json::to_value(&report).map_err(|e| Error::new(e.to_string()))?
    };
    let audit_summary = if cfg.audit_count == 0 || test.is_empty() {
        None
    } else if audit_path.is_file() {
        Some(headline(&read_json::<serde_json::Value>(&audit_path)?))
    } else {
        writeln!(log, "auditing the explanations of {} test frames", cfg.audit_count.min(test.len())).ok();
        let frames: Vec<_> = test.iter().take(cfg.audit_count).cloned().collect();
        let scenes = crate::data::synthetic::load_scenes(&cfg.data)?;
        let inputs = crate::audit::AuditInputs { scenes: scenes.as_ref(), ..Default::default() };
        let audited =
            audit(&model, &mut store, &frames, &vocab, &AuditConfig { seed, ..AuditConfig::default() }, inputs)?;
        crate::io::write_json(&audit_path, &audited)?;
        Some(headline(&serde_json::to_value(&audited).map_err(|e| Error::new(e.to_string()))?))
    };
    let figure = |path: &str| {
        report.pointer(path).and_then(serde_json::Value::as_f64).ok_or_else(|| {
            Error::new(format!("{}: no number at {path} (delete it to evaluate again)", eval_path.display()))
        })
    };
    let ours = [
        figure("/bleu4")?,
        figure("/reasons/f1")?,
        figure("/reasons/mf1")?,
        figure("/actions/f1")?,
        figure("/actions/mf1")?,
    ];
    let history = read_progress(&dir.join("state.safetensors"))?.history;
    Ok(Some(RowResult {
        name: row.name.to_string(),
        run: dir,
        ours,
        paper: row.figures,
        difference: std::array::from_fn(|k| ours[k] - row.figures[k]),
        test_frames: figure("/images")? as usize,
        epochs: history.len(),
        training_seconds: history.iter().map(|m| m.seconds).sum(),
        audit: audit_summary,
    }))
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

/// Table 2 as text: each row ours, the paper's, and the difference.
pub fn table(r: &Reproduction) -> String {
    let mut s = format!("Table 2 on the test split of {}: ours / the paper's / difference\n\n", r.data.display());
    s += &format!("{:<18} {:>7}", "model", "frames");
    for c in COLUMNS {
        s += &format!(" {:>24}", c);
    }
    s += "\n";
    for row in &r.rows {
        s += &format!("{:<18} {:>7}", row.name, row.test_frames);
        for k in 0..5 {
            s += &format!(" {:>24}", format!("{:.3} / {:.3} / {:+.3}", row.ours[k], row.paper[k], row.difference[k]));
        }
        s += "\n";
    }
    let audited: Vec<_> = r.rows.iter().filter_map(|row| row.audit.as_ref().map(|a| (row, a))).collect();
    if !audited.is_empty() {
        s += "\naudit (docs/explain.md):\n";
        for (row, a) in audited {
            let f = |k: &str| a[k].as_f64().map_or("–".to_string(), |v| format!("{v:.3}"));
            s += &format!(
                "{:<18} {} frames: pointing {}, mass in mask {}, F1 drop with permuted attention {}, reasons gone with attended cells masked {} (random cells {})\n",
                row.name,
                a["images"],
                f("pointing"),
                f("mass"),
                f("permuted_f1_drop"),
                f("masked_removed"),
                f("random_removed")
            );
        }
    }
    s
}

/// The three runs' training loss and validation F1 per epoch (the paper's Figure 4).
fn plot_curves(out: &Path, r: &Reproduction) -> Result<()> {
    use crate::draw::plot::{plot_panels, save_png, Panel, Series};
    const COLORS: [[f32; 3]; 3] = [[0.1, 0.3, 0.8], [0.9, 0.4, 0.1], [0.1, 0.6, 0.2]];
    let mut loss = Vec::new();
    let mut f1 = Vec::new();
    for (row, color) in r.rows.iter().zip(COLORS) {
        let history: Vec<EpochMetrics> = read_progress(&row.run.join("state.safetensors"))?.history;
        let points = |v: fn(&EpochMetrics) -> f64| history.iter().map(|m| (m.epoch as f64, v(m))).collect();
        loss.push(Series { name: row.name.to_string(), color, points: points(|m| m.train_loss) });
        f1.push(Series { name: row.name.to_string(), color, points: points(|m| m.val_f1) });
    }
    let panels = [
        Panel { title: "training loss per epoch".into(), series: loss, y_range: None },
        Panel { title: "validation reasons F1 (greedy decoding)".into(), series: f1, y_range: Some((0.0, 1.0)) },
    ];
    save_png(&plot_panels(&panels, "epoch"), &out.join("curves.png"))
}
