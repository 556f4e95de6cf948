//! `ria compare`: two evaluations of the same frames, figure by figure, with the interval
//! of each difference over paired resamples (src/eval/intervals.rs).

use crate::error::{Error, Result};
use crate::eval::intervals::{compare, Difference};
use crate::eval::report::Prediction;
use crate::eval::stats::Bootstrap;
use std::path::{Path, PathBuf};

/// Two evaluations (ria eval --json) of the same frames: each figure's difference with its
/// 95 % interval; "A is higher" only where the interval excludes 0.
#[derive(clap::Args, Debug)]
pub struct CompareArgs {
    /// The first evaluation's JSON (A).
    pub a: PathBuf,
    /// The second's (B).
    pub b: PathBuf,
    /// Paired resamples of the frames.
    #[arg(long, default_value_t = 1000, value_parser = super::positive)]
    pub bootstrap: usize,
    /// Seeds the resamples.
    #[arg(long, default_value_t = 2022)]
    pub seed: u64,
    /// Also write the differences as JSON here.
    #[arg(long)]
    pub json: Option<PathBuf>,
    /// Overwrite the --json file if it exists.
    #[arg(long)]
    pub force: bool,
}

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

pub fn run(args: &CompareArgs) -> Result<()> {
    super::refuse_existing(args.json.as_deref(), args.force)?;
    let (a, b) = (predictions(&args.a)?, predictions(&args.b)?);
    let boot = Bootstrap { resamples: args.bootstrap, seed: args.seed };
    let diffs = compare(&a, &b, &boot)?;
    println!(
        "A = {}\nB = {}\n{} frames, {} paired resamples\n",
        args.a.display(),
        args.b.display(),
        a.len(),
        args.bootstrap
    );
    if let Some(short) = crate::eval::evidence::shortfall(a.len(), crate::eval::evidence::MIN_FRAMES, "frames") {
        println!("Too few frames to tell the two apart: {short}. Every figure's verdict is \"cannot judge\".\n");
    }
    print!("{}", table(&diffs));
    if let Some(path) = &args.json {
        crate::io::write_json(path, &diffs)?;
        println!("\nwritten to {}", path.display());
    }
    Ok(())
}

fn table(diffs: &[Difference]) -> String {
    let mut s = format!(
        "{:<18} {:>8} {:>8} {:>9} {:>20} {:>9}  {}\n",
        "figure", "A", "B", "A − B", "95 % interval", "A higher", ""
    );
    for d in diffs {
        let ci = d.difference_ci95.map_or("–".to_string(), |[lo, hi]| format!("{lo:+.3} … {hi:+.3}"));
        s += &format!(
            "{:<18} {:>8.3} {:>8.3} {:>+9.3} {:>20} {:>8.1}%  {}\n",
            d.figure,
            d.a,
            d.b,
            d.difference,
            ci,
            100.0 * d.a_higher_share,
            match d.verdict {
                "a is higher" => "A is higher",
                "b is higher" => "B is higher",
                other => other,
            }
        );
    }
    s
}
