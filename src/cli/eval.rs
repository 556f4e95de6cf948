//! `ria eval`: the paper's Table 2 metrics of a checkpoint on a labelled split, beside
//! the blind baselines of the same frames.

use super::CheckpointOnSplit;
use crate::data::bddoia::load_labels;
use crate::error::Result;
use crate::eval::report::{evaluate_with_progress, EvalReport};
use crate::familiarity::Familiarity;
use crate::models::RiaModel;
use crate::params::ParamStore;
use std::path::PathBuf;

/// The paper's Table 2 metrics (BLEU-4, F1, mF1) of a checkpoint on a labelled split.
#[derive(clap::Args, Debug, Clone)]
pub struct EvalArgs {
    #[command(flatten)]
    pub on: CheckpointOnSplit,
    /// Also write the report as JSON here.
    #[arg(long)]
    pub json: Option<PathBuf>,
    /// Overwrite the --json file if it exists.
    #[arg(long)]
    pub force: bool,
    /// Frames decoded together.
    #[arg(long, default_value_t = 16, value_parser = super::positive)]
    pub batch_size: usize,
    /// Beam width (1: greedy decoding).
    #[arg(long, default_value_t = 1, value_parser = super::positive)]
    pub beam: usize,
    /// Resamples of the frames for each figure's 95 % interval (0: no intervals).
    #[arg(long, default_value_t = 1000)]
    pub bootstrap: usize,
}

/// Evaluates the checkpoint on the split the flags name (the paper's subset of it: frames
/// with at least one of the model's reasons), its batches shared out over `dist`, with
/// the blind baselines of the same frames (their constants chosen on the train split's
/// labels, which need no images).
pub fn evaluate_checkpoint(args: &EvalArgs, dist: &dyn crate::dist::Collective) -> Result<EvalReport> {
    let (model, mut store) = crate::models::RiaModel::load(&args.on.weights)?;
    let checkpoint = crate::models::RiaModel::checkpoint_file(&args.on.weights)?;
    let familiarity = crate::familiarity::Familiarity::of_checkpoint(&checkpoint)?;
    evaluate_model(&model, &mut store, familiarity.as_ref(), args, dist, None)
}

/// `evaluate_checkpoint` on a model already in memory, with its training frames'
/// statistics if it has them (the Python package's `ria.eval`), telling `progress` of
/// each batch; `args.on.weights` is not read.
pub fn evaluate_model(
    model: &RiaModel,
    store: &mut ParamStore<f32>,
    familiarity: Option<&Familiarity>,
    args: &EvalArgs,
    dist: &dyn crate::dist::Collective,
    progress: Option<&dyn crate::progress::Progress>,
) -> Result<EvalReport> {
    let vocab = model.vocabulary()?;
    let set = args.on.load_split(&vocab, None, true)?;
    let mut report = evaluate_with_progress(model, store, &set, &vocab, args.batch_size, args.beam, dist, progress)?;
    report.attach_warnings(model, store, &vocab, &set, familiarity, args.batch_size)?;
    let (train, _) = load_labels(&args.on.data, "train", vocab.set, true)?;
    report.attach_baselines(&vocab, &train, 200, args.on.seed);
    let boot = crate::eval::stats::Bootstrap { resamples: args.bootstrap, seed: args.on.seed };
    crate::eval::intervals::attach_intervals(&mut report, &boot);
    Ok(report)
}

/// Under mpirun the batches are shared out over the processes, and rank 0 prints and
/// writes the report (the figures one process would give); `mpi` starts the rank.
pub fn run(args: &EvalArgs, mpi: Option<super::MpiStart>) -> Result<()> {
    super::refuse_existing(args.json.as_deref(), args.force)?;
    let report = match super::mpi_processes(mpi)? {
        None => evaluate_checkpoint(args, &crate::dist::Single)?,
        Some(_) => {
            let dist = super::mpi_collective(mpi)?;
            let report = match evaluate_checkpoint(args, &*dist) {
                Ok(r) => r,
                Err(e) => {
                    dist.abort(&format!("rank {}: {e}", dist.rank()));
                    return Err(e);
                }
            };
            if dist.rank() != 0 {
                return Ok(());
            }
            report
        }
    };
    let on = &args.on;
    println!(
        "{} on the {} split of {}: {} frames with a reason (the paper's subset)\n",
        on.weights.display(),
        on.split,
        on.data.display(),
        report.images
    );
    print!("{}", report.table());
    if let Some(path) = &args.json {
        crate::io::write_json(path, &report)?;
        println!("\nwritten to {}", path.display());
    }
    Ok(())
}
