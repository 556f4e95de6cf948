//! `ria eval`: the paper's Table 2 metrics of a checkpoint on a labelled split.

use crate::data::bddoia::{load_named_split, SplitMode};
use crate::error::{Error, Result};
use crate::eval::report::{evaluate, EvalReport};
use crate::models::RiaModel;
use std::path::PathBuf;

/// The paper's Table 2 metrics (BLEU-4, F1, mF1) of a checkpoint on a labelled split.
#[derive(clap::Args, Debug, Clone)]
pub struct EvalArgs {
    #[arg(long)]
    pub weights: PathBuf,
    #[arg(long)]
    pub data: PathBuf,
    /// train, val or test
    #[arg(long, default_value = "test")]
    pub split: String,
    /// official (the data set's files) or seeded (80/20)
    #[arg(long, default_value = "official", value_parser = super::serde_name::<SplitMode>)]
    pub split_mode: SplitMode,
    #[arg(long, default_value_t = 2022)]
    pub seed: u64,
    /// Also write the report as JSON here.
    #[arg(long)]
    pub json: Option<PathBuf>,
    #[arg(long, default_value_t = 16, value_parser = super::positive)]
    pub batch_size: usize,
    /// Beam width (1: greedy decoding).
    #[arg(long, default_value_t = 1)]
    pub beam: usize,
}

/// Evaluates the checkpoint on the split the flags name.
pub fn evaluate_checkpoint(args: &EvalArgs) -> Result<EvalReport> {
    if args.beam == 0 {
        return Err(Error::new("--beam must be at least 1 (1 decodes greedily)"));
    }
    let (model, mut store) = RiaModel::load(&args.weights)?;
    let vocab = model.vocabulary()?;
    let set = load_named_split(&args.data, &args.split, args.split_mode, args.seed, vocab.set)?;
    evaluate(&model, &mut store, &set, &vocab, args.batch_size, args.beam)
}

pub fn run(args: &EvalArgs) -> Result<()> {
    let report = evaluate_checkpoint(args)?;
    println!("{} on the {} split of {}\n", args.weights.display(), args.split, args.data.display());
    print!("{}", report.table());
    if let Some(path) = &args.json {
        crate::io::write_json(path, &report)?;
        println!("\nwritten to {}", path.display());
    }
    Ok(())
}
