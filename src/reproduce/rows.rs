//! What a reproduction compares and what it finds: the paper's rows and columns, the
//! settings, each seed's finished run, each row's result and the comparisons.

use crate::eval::report::Prediction;
use serde::Serialize;
use std::path::PathBuf;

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
    /// Runs of each row, seeds s, s + 1, … from the settings' seed s.
    pub seeds: usize,
    /// Resamples of the test frames for the intervals (0: none).
    pub bootstrap: usize,
    /// Remove and recompute the runs made for other data or settings (else refused).
    pub force: bool,
}

/// One row of Table 2 over its seeds, in the order of `COLUMNS`.
#[derive(Clone, Debug, Serialize)]
pub struct RowResult {
    pub name: String,
    pub seeds: Vec<u64>,
    pub runs: Vec<PathBuf>,
    /// The mean over seeds.
    pub ours: [f64; 5],
    /// The sample standard deviation over seeds (None with one seed).
    pub ours_std: Option<[f64; 5]>,
    /// The 95 % interval over test frames of the mean over seeds.
    pub ours_ci95: [Option<[f64; 2]>; 5],
    pub per_seed: Vec<[f64; 5]>,
    pub paper: [f64; 5],
    pub difference: [f64; 5],
    /// Whether the paper's figure lies inside `ours_ci95`.
    pub paper_inside: [Option<bool>; 5],
    /// Ours minus the best blind baseline's figure.
    pub margin_over_best_baseline: [f64; 5],
    pub test_frames: usize,
    pub epochs: usize,
    /// Summed over seeds.
    pub training_seconds: f64,
    /// The audit's headline figures (the first seed's run), when it ran.
    pub audit: Option<serde_json::Value>,
}

/// Two rows compared on the same test frames (their seed means, frames resampled together).
#[derive(Clone, Debug, Serialize)]
pub struct RowComparison {
    pub a: String,
    pub b: String,
    /// The five Table 2 figures, in the order of `COLUMNS`: the seed means' difference
    /// with its interval over frames.
    pub differences: Vec<crate::eval::intervals::Difference>,
    /// a − b seed by seed (the k-th seed of each row).
    pub per_seed_differences: Vec<[f64; 5]>,
    /// Per figure: "`<a>` is higher" / "`<b>` is higher" where the interval over frames
    /// excludes 0 and every seed's difference has its sign; "no difference shown" where
    /// the interval holds 0; "not the same over seeds" where seeds disagree.
    pub verdicts: Vec<String>,
}

#[derive(Clone, Debug, Serialize)]
pub struct Reproduction {
    pub data: PathBuf,
    pub seeds: usize,
    pub bootstrap: usize,
    pub baselines: crate::eval::baselines::Baselines,
    pub rows: Vec<RowResult>,
    pub comparisons: Vec<RowComparison>,
}

/// The pairs of rows the paper's discussion compares: encoder (with the gate) and gate
/// (with ResNet), and its best against its worst.
pub const COMPARED: [(usize, usize); 3] = [(0, 1), (2, 1), (2, 0)];

/// One finished run: its folder, its evaluation (eval.json) with its frames, and (the
/// first seed's) audit headline.
pub(crate) struct SeedRun {
    pub dir: PathBuf,
    pub seed: u64,
    pub eval: serde_json::Value,
    pub predictions: Vec<Prediction>,
    /// The blind baselines of its test frames.
    pub baselines: crate::eval::baselines::Baselines,
    pub audit: Option<serde_json::Value>,
}
