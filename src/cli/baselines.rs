//! `ria baselines`: Table 2's figures for predictors that never look at the image, from
//! a data set's label files alone (src/eval/baselines.rs).

use crate::data::bddoia::load_labels;
use crate::data::reasons::ReasonSet;
use crate::error::{Error, Result};
use crate::eval::baselines::{baselines, Baselines};
use std::path::PathBuf;

/// Blind baselines: what Table 2's figures are without looking at the images.
#[derive(clap::Args, Debug)]
pub struct BaselinesArgs {
    /// A data set folder: BDD-OIA's label files (images are not read), or the one-file
    /// form gt_4a_21r_{train,val,test}.json.
    #[arg(long)]
    pub data: PathBuf,
    /// The split evaluated: train, val or test (the constants are chosen on train).
    #[arg(long, default_value = "test")]
    pub split: String,
    /// six (the paper's) or twenty_one.
    #[arg(long, default_value = "six", value_parser = super::serde_name::<ReasonSet>)]
    pub reasons: ReasonSet,
    /// Prior sampling's draws, averaged.
    #[arg(long, default_value_t = 200, value_parser = super::positive)]
    pub draws: usize,
    /// Seeds prior sampling's draws.
    #[arg(long, default_value_t = 2022)]
    pub seed: u64,
    /// Also write the figures as JSON here.
    #[arg(long)]
    pub json: Option<PathBuf>,
    /// Overwrite the --json file if it exists.
    #[arg(long)]
    pub force: bool,
}

/// The baselines of a data set's split, the constants chosen on its training split;
/// frames with none of the set's reasons are left out of both (the paper's subset).
pub fn of_data(
    data: &std::path::Path,
    split: &str,
    set: ReasonSet,
    draws: usize,
    seed: u64,
) -> Result<(Baselines, String)> {
    if !crate::data::bddoia::SPLITS.contains(&split) {
        return Err(Error::new(format!("--split {split}: expected train, val or test")));
    }
    let (train, train_stats) = load_labels(data, "train", set, true)?;
    let (truth, stats) = load_labels(data, split, set, true)?;
    let note = format!(
        "{} {split} frames of {} ({}); constants chosen on {} train frames ({})",
        truth.len(),
        data.display(),
        stats.words(),
        train.len(),
        train_stats.words()
    );
    Ok((baselines(set, &train, &truth, draws, seed), note))
}

pub fn run(args: &BaselinesArgs) -> Result<()> {
    super::refuse_existing(args.json.as_deref(), args.force)?;
    let (b, note) = of_data(&args.data, &args.split, args.reasons, args.draws, args.seed)?;
    println!("blind baselines on {note}\n");
    println!("{:<16} {:>8} {:>8} {:>8} {:>8} {:>8}", "", "BLEU-4", "F1", "mF1", "act F1", "act mF1");
    print!("{}", b.table());
    if let Some(path) = &args.json {
        crate::io::write_json(path, &b)?;
        println!("\nwritten to {}", path.display());
    }
    Ok(())
}
