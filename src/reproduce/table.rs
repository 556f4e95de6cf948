//! The reproduction's figures over seeds and test frames, the table as text and the
//! Figure 4 analogue.
//!
//! A row's figure is the mean over its seeds' runs. Its spread is the sample standard
//! deviation over those runs; its 95 % interval resamples the test frames (once for all
//! the seeds, `eval::intervals::Runs`), so it measures how much the mean would move on
//! other test frames of the same kind, not over other seeds. The paper's figure is "inside"
//! when it lies in that interval. A comparison of two rows resamples the frames once for
//! both and calls a difference real only where its interval excludes 0.

use super::rows::{PaperRow, ReproduceConfig};
use super::rows::{Reproduction, RowComparison, RowResult, SeedRun, COLUMNS, COMPARED, TABLE2};
use crate::error::{Error, Result};
use crate::eval::intervals::{compare_runs, Runs};
use crate::eval::stats::Bootstrap;
use crate::train::state::{read_progress, EpochMetrics};
use std::path::Path;

/// Where each of Table 2's columns sits among `eval::intervals::FIGURES`.
const IN_FIGURES: [usize; 5] = [0, 2, 3, 5, 6];

/// The eval JSON keys of Table 2's columns.
const KEYS: [&str; 5] = ["/bleu4", "/reasons/f1", "/reasons/mf1", "/actions/f1", "/actions/mf1"];

/// A run's Table 2 figures, from its eval.json.
fn five(s: &SeedRun) -> Result<[f64; 5]> {
    let mut f = [0.0; 5];
    for (v, key) in f.iter_mut().zip(KEYS) {
        *v = s.eval.pointer(key).and_then(serde_json::Value::as_f64).ok_or_else(|| {
            Error::new(format!("{}: no number at {key} (delete eval.json to evaluate again)", s.dir.display()))
        })?;
    }
    Ok(f)
}

/// Every row over its seeds, the baselines of the test frames and the paired comparisons.
pub(crate) fn summarize(cfg: &ReproduceConfig, rows: Vec<(&PaperRow, Vec<SeedRun>)>) -> Result<Reproduction> {
    let boot = |seed| Bootstrap { resamples: cfg.bootstrap, seed };
    let first = rows.first().and_then(|(_, r)| r.first()).ok_or_else(|| Error::new("reproduce: no runs"))?;
    let baselines = first.baselines.clone();
    let best = baselines.best();
    let mut results = Vec::new();
    let mut all_runs = Vec::new();
    for (row, seeds) in &rows {
        let runs = Runs::new(&seeds.iter().map(|s| s.predictions.clone()).collect::<Vec<_>>())
            .map_err(|e| e.context(row.name))?;
        let (_, ci) = runs.seed_mean(&boot(first.seed));
        let per_seed: Vec<[f64; 5]> = seeds.iter().map(five).collect::<Result<_>>()?;
        let n = per_seed.len() as f64;
        let ours: [f64; 5] = std::array::from_fn(|k| per_seed.iter().map(|f| f[k]).sum::<f64>() / n);
        let ours_std = (per_seed.len() > 1).then(|| {
            std::array::from_fn(|k| (per_seed.iter().map(|f| (f[k] - ours[k]).powi(2)).sum::<f64>() / (n - 1.0)).sqrt())
        });
        let ours_ci95: [Option<[f64; 2]>; 5] = std::array::from_fn(|k| ci[IN_FIGURES[k]]);
        let histories: Vec<Vec<EpochMetrics>> = seeds
            .iter()
            .map(|s| read_progress(&s.dir.join("state.safetensors")).map(|p| p.history))
            .collect::<Result<_>>()?;
        results.push(RowResult {
            name: row.name.to_string(),
            seeds: seeds.iter().map(|s| s.seed).collect(),
            runs: seeds.iter().map(|s| s.dir.clone()).collect(),
            ours,
            ours_std,
            ours_ci95,
            per_seed,
            paper: row.figures,
            difference: std::array::from_fn(|k| ours[k] - row.figures[k]),
            paper_inside: std::array::from_fn(|k| {
                ours_ci95[k].map(|[lo, hi]| lo <= row.figures[k] && row.figures[k] <= hi)
            }),
            margin_over_best_baseline: std::array::from_fn(|k| ours[k] - best[k]),
            test_frames: seeds[0].predictions.len(),
            epochs: histories[0].len(),
            training_seconds: histories.iter().flatten().map(|m| m.seconds).sum(),
            audit: seeds[0].audit.clone(),
        });
        all_runs.push(runs);
    }
    let comparisons = compare_rows(&results, &all_runs, &boot(first.seed))?;
    Ok(Reproduction {
        data: cfg.data.clone(),
        seeds: cfg.seeds,
        bootstrap: cfg.bootstrap,
        baselines,
        rows: results,
        comparisons,
    })
}

/// The paper's comparisons of rows (`COMPARED`): each figure's difference with its
/// interval over frames, seed by seed, and whether it is real.
fn compare_rows(results: &[RowResult], all_runs: &[Runs], boot: &Bootstrap) -> Result<Vec<RowComparison>> {
    let mut comparisons = Vec::new();
    for (a, b) in COMPARED.into_iter().filter(|&(a, b)| a < all_runs.len() && b < all_runs.len()) {
        let d = compare_runs(&all_runs[a], &all_runs[b], boot)?;
        let differences: Vec<_> = IN_FIGURES.iter().map(|&f| d[f].clone()).collect();
        let per_seed_differences: Vec<[f64; 5]> = results[a]
            .per_seed
            .iter()
            .zip(&results[b].per_seed)
            .map(|(x, y)| std::array::from_fn(|k| x[k] - y[k]))
            .collect();
        let verdicts = (0..5)
            .map(|k| {
                let side = match differences[k].verdict {
                    "a is higher" => 1.0,
                    "b is higher" => -1.0,
                    _ => return "no difference shown".to_string(),
                };
                if per_seed_differences.iter().all(|p| p[k] * side > 0.0) {
                    format!("{} is higher", if side > 0.0 { TABLE2[a].name } else { TABLE2[b].name })
                } else {
                    "not the same over seeds".to_string()
                }
            })
            .collect();
        comparisons.push(RowComparison {
            a: TABLE2[a].name.into(),
            b: TABLE2[b].name.into(),
            differences,
            per_seed_differences,
            verdicts,
        });
    }
    Ok(comparisons)
}

fn interval(ci: Option<[f64; 2]>) -> String {
    ci.map_or("–".into(), |[lo, hi]| format!("[{lo:.3}, {hi:.3}]"))
}

/// Table 2 as text: the blind baselines, then each row's figures with their spread and
/// interval beside the paper's, then the comparisons and the audits.
pub fn table(r: &Reproduction) -> String {
    let frames = r.rows.first().map_or(0, |row| row.test_frames);
    let mut s =
        format!("Table 2 on the test split of {} ({frames} frames of the paper's subset)\n\n", r.data.display());
    s += "blind baselines (no image seen; constants chosen on the train split's labels):\n";
    s += &format!("{:<16} {:>8} {:>8} {:>8} {:>8} {:>8}\n", "", "BLEU-4", "F1", "mF1", "act F1", "act mF1");
    s += &r.baselines.table();
    let seeds = if r.seeds == 1 { "one seed".to_string() } else { format!("mean ± std over {} seeds", r.seeds) };
    s += &format!(
        "\nours ({seeds}), 95 % interval over test frames ({} resamples), the paper's figure (* inside our interval), ours − best baseline:\n",
        r.bootstrap
    );
    for row in &r.rows {
        s += &format!("\n{} ({} epochs, {:.0} s of training)\n", row.name, row.epochs, row.training_seconds);
        for (k, column) in COLUMNS.iter().enumerate() {
            let spread = row.ours_std.map_or(String::new(), |sd| format!(" ± {:.3}", sd[k]));
            let inside = match row.paper_inside[k] {
                Some(true) => "*",
                Some(false) => " ",
                None => "?",
            };
            s += &format!(
                "  {:<16} {:.3}{:<8} {:<16} paper {:.3}{inside}  vs baseline {:+.3}\n",
                column,
                row.ours[k],
                spread,
                interval(row.ours_ci95[k]),
                row.paper[k],
                row.margin_over_best_baseline[k]
            );
        }
    }
    if !r.comparisons.is_empty() {
        s += "\npaired comparisons (the same test frames resampled for both rows; a difference is called real only where \
              its interval excludes 0 and every seed's difference has its sign):\n";
        for c in &r.comparisons {
            s += &format!("\n{} − {}\n", c.a, c.b);
            for (k, (column, d)) in COLUMNS.iter().zip(&c.differences).enumerate() {
                let seeds = if c.per_seed_differences.len() > 1 {
                    let v = c.per_seed_differences.iter().map(|p| p[k]);
                    let (lo, hi) = v.fold((f64::INFINITY, f64::NEG_INFINITY), |(l, h), x| (l.min(x), h.max(x)));
                    format!("seeds {lo:+.3} … {hi:+.3}")
                } else {
                    String::new()
                };
                let ci = interval(d.difference_ci95);
                s += &format!("  {column:<16} {:+.3} {ci:<18} {seeds:<24} {}\n", d.difference, c.verdicts[k]);
            }
        }
    }
    let audited: Vec<_> = r.rows.iter().filter_map(|row| row.audit.as_ref().map(|a| (row, a))).collect();
    if !audited.is_empty() {
        s += "\naudit of the first seed's run (docs/explain.md):\n";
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

/// Each row's training loss and validation F1 per epoch (the paper's Figure 4): the mean
/// over seeds, shaded ± one standard deviation when there are several.
pub(crate) fn plot_curves(out: &Path, r: &Reproduction) -> Result<()> {
    use crate::draw::plot::{plot_panels, save_png, Panel, Series};
    const COLORS: [[f32; 3]; 3] = [[0.1, 0.3, 0.8], [0.9, 0.4, 0.1], [0.1, 0.6, 0.2]];
    let mut loss = Vec::new();
    let mut f1 = Vec::new();
    for (row, color) in r.rows.iter().zip(COLORS) {
        let histories: Vec<Vec<EpochMetrics>> = row
            .runs
            .iter()
            .map(|d| read_progress(&d.join("state.safetensors")).map(|p| p.history))
            .collect::<Result<_>>()?;
        let series = |v: fn(&EpochMetrics) -> f64| {
            let epochs = histories.iter().map(Vec::len).min().unwrap_or(0);
            let (mut points, mut band) = (Vec::new(), Vec::new());
            for e in 0..epochs {
                let values: Vec<f64> = histories.iter().map(|h| v(&h[e])).collect();
                let n = values.len() as f64;
                let mean = values.iter().sum::<f64>() / n;
                let sd = if values.len() > 1 {
                    (values.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / (n - 1.0)).sqrt()
                } else {
                    0.0
                };
                points.push((histories[0][e].epoch as f64, mean));
                band.push((mean - sd, mean + sd));
            }
            let band = if histories.len() > 1 { band } else { Vec::new() };
            Series { name: row.name.to_string(), color, points, band }
        };
        loss.push(series(|m| m.train_loss));
        f1.push(series(|m| m.val_f1));
    }
    let over = if r.seeds > 1 { format!(", mean ± std over {} seeds", r.seeds) } else { String::new() };
    let panels = [
        Panel { title: format!("training loss per epoch{over}"), series: loss, y_range: None },
        Panel { title: format!("validation reasons F1, greedy{over}"), series: f1, y_range: Some((0.0, 1.0)) },
    ];
    save_png(&plot_panels(&panels, "epoch"), &out.join("curves.png"))
}
