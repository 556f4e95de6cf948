//! A run's training curves as a picture.

use super::state::EpochMetrics;
use crate::error::Result;
use std::path::Path;

/// The training curves (the paper's Figure 4): losses on one axis, validation scores on
/// another, since they live on different scales.
pub fn plot_history(path: &Path, history: &[EpochMetrics]) -> Result<()> {
    use crate::draw::plot::{plot_panels, save_png, Panel, Series};
    let series = |name: &str, color, value: fn(&EpochMetrics) -> f64| Series {
        name: name.to_string(),
        color,
        points: history.iter().map(|m| (m.epoch as f64, value(m))).collect(),
        band: Vec::new(),
    };
    let panels = [
        Panel {
            title: "loss per epoch (training objective)".into(),
            series: vec![
                series("train loss", [0.1, 0.3, 0.8], |m| m.train_loss),
                series("val loss", [0.9, 0.4, 0.1], |m| m.val_loss),
            ],
            y_range: None,
        },
        Panel {
            title: "validation scores (greedy decoding)".into(),
            series: vec![
                series("val F1", [0.1, 0.6, 0.2], |m| m.val_f1),
                series("val BLEU-4", [0.6, 0.2, 0.7], |m| m.val_bleu4),
            ],
            y_range: Some((0.0, 1.0)),
        },
    ];
    save_png(&plot_panels(&panels, "epoch"), path)
}
