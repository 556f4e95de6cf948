//! `ria eval`: the paper's Table 2 metrics of a checkpoint on a labelled split.

use crate::data::bddoia::{load_splits, LoadOptions, MissingImages, SplitMode};
use crate::data::reasons::Vocabulary;
use crate::error::{Error, Result};
use crate::eval::report::{evaluate, EvalReport};
use crate::models::RiaModel;
use std::path::Path;

/// Loads the split a user names (`train`, `val` or `test`) from a data set folder.
pub fn samples(
    data: &Path,
    split: &str,
    mode: SplitMode,
    seed: u64,
    vocab: &Vocabulary,
) -> Result<Vec<crate::data::bddoia::Sample>> {
    let opts = LoadOptions { set: vocab.set, missing_images: MissingImages::Skip, require_reason: false };
    let splits = load_splits(data, mode, seed, &opts)?;
    Ok(match split {
        "train" => splits.train.samples,
        "val" => splits.val.samples,
        "test" => splits.test.samples,
        other => return Err(Error::new(format!("--split {other}: expected train, val or test"))),
    })
}

#[allow(clippy::too_many_arguments)]
pub fn evaluate_checkpoint(
    weights: &Path,
    data: &Path,
    split: &str,
    mode: SplitMode,
    seed: u64,
    batch: usize,
    beam: usize,
) -> Result<EvalReport> {
    if batch == 0 {
        return Err(Error::new("--batch-size must be at least 1"));
    }
    if beam == 0 {
        return Err(Error::new("--beam must be at least 1 (1 decodes greedily)"));
    }
    let (model, mut store) = RiaModel::load(weights)?;
    let vocab = model.vocabulary()?;
    let set = samples(data, split, mode, seed, &vocab)?;
    evaluate(&model, &mut store, &set, &vocab, batch, beam)
}

#[allow(clippy::too_many_arguments)]
pub fn run(
    weights: &Path,
    data: &Path,
    split: &str,
    mode: SplitMode,
    seed: u64,
    json: Option<&Path>,
    batch: usize,
    beam: usize,
) -> Result<()> {
    let report = evaluate_checkpoint(weights, data, split, mode, seed, batch, beam)?;
    println!("{} on the {split} split of {}\n", weights.display(), data.display());
    print!("{}", report.table());
    if let Some(path) = json {
        let text = serde_json::to_string_pretty(&report).expect("the report serializes");
        crate::io::write_atomic(path, text.as_bytes())?;
        println!("\nwritten to {}", path.display());
    }
    Ok(())
}
