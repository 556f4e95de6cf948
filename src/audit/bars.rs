//! Every bar a verdict is judged by, each section's beside the others: the sections
//! (counterfactual, road, pixels) and the verdict that weighs them (verdict.rs) read
//! them from here (docs/explain.md states each one).

/// The verdict's bars (docs/explain.md): each reason's flip rate at least this, …
pub const FLIP_BAR: f64 = 0.95;
/// … collateral and invariance flips at most this, …
pub const SIDE_FLIP_BAR: f64 = 0.02;
/// … and the attention–Δ log p Spearman at least this.
pub const SPEARMAN_BAR: f64 = 0.6;
/// Short of those, partly faithful when the flip rate over all reasons is at least
/// this and the Spearman above …
pub const PARTLY_FLIP_BAR: f64 = 0.5;
/// … this.
pub const PARTLY_SPEARMAN_BAR: f64 = 0.3;

/// ROAD's bars (docs/explain.md): the attention marks what the reasons rest on when
/// removing its most relevant cells lowers a reason's probability by this much more than
/// removing its least relevant ones, the interval clear of 0 …
pub const GAP_BAR: f64 = 0.3;
/// … in part, when the gap is above this, the interval clear of 0.
pub const PARTLY_GAP_BAR: f64 = 0.1;

/// The masking and blurring tests' bars: the attended cells remove at least this share
/// of the reasons, …
pub const REMOVED_BAR: f64 = 0.5;
/// … this much more than random cells (faithful), or more than this (partly).
pub const OVER_RANDOM_BAR: f64 = 0.3;
pub const PARTLY_OVER_RANDOM_BAR: f64 = 0.1;
/// The deletion test's bar: the attention's area lower than random order's by this.
pub const DELETION_BAR: f64 = 0.1;

/// Above this share of warned frames (crate::stability: unlike the training frames, or
/// with unstable explanations) a test that sees only the model's own decisions cannot
/// call the explanations faithful: there the decisions may follow the attention and not
/// the causes (on the `bdd-oia` preset ROAD says faithful, the counterfactuals partly).
pub const WARNED_CAP: f64 = 0.1;
/// Above this share no such test can judge at all: most of the explanations it would
/// judge say little (the fixed-camera model on the `bdd-oia` preset, 96 % warned, drew
/// "partly faithful" from ROAD and deletion where the counterfactuals say "not").
pub const WARNED_OPEN: f64 = 0.5;
