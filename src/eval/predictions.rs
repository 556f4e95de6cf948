//! Reading back what `ria eval --json` wrote: its frames, checked before any figure is
//! computed from them (`ria compare`, `ria reproduce`, the eval-JSON fuzz target).

use super::report::Prediction;
use crate::error::{Error, Result};
use std::path::Path;

/// The frames of an eval JSON.
pub fn predictions(path: &Path) -> Result<Vec<Prediction>> {
    let text = std::fs::read_to_string(path).map_err(|e| Error::new(format!("{}: {e}", path.display())))?;
    predictions_of(&text, &path.display().to_string())
}

/// The frames of an eval JSON held in memory (`name` names it in errors): what the
/// eval-JSON fuzz target drives.
pub fn predictions_of(text: &str, name: &str) -> Result<Vec<Prediction>> {
    let value: serde_json::Value = serde_json::from_str(text).map_err(|e| Error::new(format!("{name}: {e}")))?;
    let frames = value.get("predictions").cloned().ok_or_else(|| {
        Error::new(format!("{name}: no \"predictions\": not an evaluation written by ria eval --json"))
    })?;
    let frames: Vec<Prediction> = serde_json::from_value(frames)
        .map_err(|e| Error::new(format!("{name}: its predictions: {e} (written by an older ria? evaluate again)")))?;
    // Every frame has as many reasons, true reasons, actions and true actions as the
    // first (found by fuzzing: a ragged file made the metrics index out of bounds).
    if let Some(first) = frames.first() {
        let sizes = |p: &Prediction| [p.reasons.len(), p.truth.len(), p.actions.len(), p.true_actions.len()];
        let (want, first_name) = (sizes(first), &first.file_name);
        if want[0] != want[1] || want[2] != want[3] {
            return Err(Error::new(format!(
                "{name}: {first_name} has {} predicted and {} true reasons, {} predicted and {} true actions",
                want[0], want[1], want[2], want[3]
            )));
        }
        if let Some(p) = frames.iter().find(|p| sizes(p) != want) {
            return Err(Error::new(format!(
                "{name}: {} has {:?} reasons, truths, actions and true actions, {first_name} {want:?}",
                p.file_name,
                sizes(p)
            )));
        }
    }
    for p in &frames {
        p.bleu_counts.check().map_err(|e| Error::new(format!("{name}: {}: its BLEU counts: {e}", p.file_name)))?;
    }
    Ok(frames)
}
