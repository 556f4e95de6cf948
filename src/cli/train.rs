//! `ria train`: settings from the defaults, then an optional JSON file, then flags,
//! merged in one place (`TrainConfig::merge`); or `--resume RUN` with the run's own.

use crate::data::bddoia::SplitMode;
use crate::data::reasons::ReasonSet;
use crate::dist::threads;
use crate::error::{Error, Result};
use crate::models::InitState;
use crate::train::config::{OptimizerKind, ScheduleKind, TrainConfig};
use crate::train::{train, train_on, Outcome};
use serde::Serialize;
use std::io::Write;
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;

/// Train a model (teacher forcing, checkpoints every epoch and on Ctrl-C). Flags
/// override the config file, which overrides the defaults (the authors' settings); each
/// flag has the name of its setting in `TrainConfig` (`--batch-size` is `batch_size`).
#[derive(clap::Args, Debug, Default, Serialize)]
pub struct TrainArgs {
    /// A JSON file with any of the settings below (snake_case names).
    #[arg(long)]
    #[serde(skip)]
    pub config: Option<PathBuf>,
    /// Continue the run in this folder where it stopped (with --epochs: to that many).
    #[arg(long)]
    #[serde(skip)]
    pub resume: Option<PathBuf>,
    /// A data set folder in BDD-OIA's layout.
    #[arg(long)]
    #[serde(skip_serializing_if = "Option::is_none")]
    pub data: Option<PathBuf>,
    /// The run folder [default: runs/ria].
    #[arg(long)]
    #[serde(skip_serializing_if = "Option::is_none")]
    pub out: Option<PathBuf>,
    /// The encoder: mobilenet_v2 or resnet50 [default: mobilenet_v2].
    #[arg(long)]
    #[serde(skip_serializing_if = "Option::is_none")]
    pub arch: Option<String>,
    /// The encoder's width: MobileNetV2's multiplier in (0, 4], or ResNet's stem channels
    /// (torchvision's: 1.0 and 64) [default: torchvision's].
    #[arg(long)]
    #[serde(skip_serializing_if = "Option::is_none")]
    pub width: Option<f64>,
    /// At most this many blocks per stage (small models for tests and the demo)
    /// [default: torchvision's].
    #[arg(long)]
    #[serde(skip_serializing_if = "Option::is_none")]
    pub depth: Option<usize>,
    /// The input gate of eq. 5.
    #[arg(long)]
    #[serde(skip_serializing_if = "is_false")]
    pub gate: bool,
    /// Train the decoder only, on cached encoder features.
    #[arg(long)]
    #[serde(skip_serializing_if = "is_false")]
    pub freeze_encoder: bool,
    /// Initial weights (a ria checkpoint, or a torchvision backbone).
    #[arg(long)]
    #[serde(skip_serializing_if = "Option::is_none")]
    pub weights: Option<PathBuf>,
    /// Frame size HEIGHTxWIDTH in pixels, frames resized to it [default: 180x320].
    #[arg(long, value_parser = super::parse_size)]
    #[serde(skip)]
    pub size: Option<(usize, usize)>,
    /// d, the LSTM's hidden size and the regions' projected size [default: 128].
    #[arg(long, value_parser = super::positive)]
    #[serde(skip_serializing_if = "Option::is_none")]
    pub hidden: Option<usize>,
    /// d_e, the word embedding size [default: 128].
    #[arg(long, value_parser = super::positive)]
    #[serde(skip_serializing_if = "Option::is_none")]
    pub embed: Option<usize>,
    /// The reason set: six (the paper's) or twenty_one (BDD-OIA's) [default: six].
    #[arg(long, value_parser = super::serde_name::<ReasonSet>)]
    #[serde(skip_serializing_if = "Option::is_none")]
    pub reasons: Option<ReasonSet>,
    /// official (BDD-OIA's files) or seeded (80/20 of the training frames) [default: official].
    #[arg(long, value_parser = super::serde_name::<SplitMode>)]
    #[serde(skip_serializing_if = "Option::is_none")]
    pub split: Option<SplitMode>,
    /// Passes over the training frames [default: 15].
    #[arg(long, value_parser = super::positive, allow_hyphen_values = true)]
    #[serde(skip_serializing_if = "Option::is_none")]
    pub epochs: Option<usize>,
    /// Frames per optimizer step (the global batch over all ranks) [default: 10].
    #[arg(long, value_parser = super::positive, allow_hyphen_values = true)]
    #[serde(skip_serializing_if = "Option::is_none")]
    pub batch_size: Option<usize>,
    /// sgd, adam or adamw [default: sgd].
    #[arg(long, value_parser = super::serde_name::<OptimizerKind>)]
    #[serde(skip_serializing_if = "Option::is_none")]
    pub optimizer: Option<OptimizerKind>,
    /// The learning rate [default: 1e-3].
    #[arg(long, allow_hyphen_values = true)]
    #[serde(skip_serializing_if = "Option::is_none")]
    pub lr: Option<f64>,
    /// SGD's momentum (Adam's β₁) [default: 0.9].
    #[arg(long)]
    #[serde(skip_serializing_if = "Option::is_none")]
    pub momentum: Option<f64>,
    /// L2 weight decay (AdamW: decoupled) [default: 5e-4].
    #[arg(long)]
    #[serde(skip_serializing_if = "Option::is_none")]
    pub weight_decay: Option<f64>,
    /// Clip gradients to this global L2 norm, 0 for off [default: 5].
    #[arg(long)]
    #[serde(skip_serializing_if = "Option::is_none")]
    pub clip: Option<f64>,
    /// The learning-rate schedule: none, step or plateau [default: none].
    #[arg(long, value_parser = super::serde_name::<ScheduleKind>)]
    #[serde(skip_serializing_if = "Option::is_none")]
    pub schedule: Option<ScheduleKind>,
    /// step: epochs between cuts [default: 5].
    #[arg(long, value_parser = super::positive)]
    #[serde(skip_serializing_if = "Option::is_none")]
    pub step_size: Option<usize>,
    /// The schedule's factor at each cut [default: 0.1].
    #[arg(long)]
    #[serde(skip_serializing_if = "Option::is_none")]
    pub gamma: Option<f64>,
    /// plateau: epochs without a lower validation loss before a cut [default: 2].
    #[arg(long)]
    #[serde(skip_serializing_if = "Option::is_none")]
    pub patience: Option<usize>,
    /// λ of the doubly stochastic attention penalty [default: 0].
    #[arg(long)]
    #[serde(skip_serializing_if = "Option::is_none")]
    pub attention_reg: Option<f64>,
    /// λ of attention supervision with the reason masks (Liu et al. 2017; needs masks)
    /// [default: 0].
    #[arg(long)]
    #[serde(skip_serializing_if = "Option::is_none")]
    pub attention_supervision: Option<f64>,
    /// The LSTM's first state: mean (from the mean region, the paper) or zeros [default: mean].
    #[arg(long, value_parser = super::serde_name::<InitState>)]
    #[serde(skip_serializing_if = "Option::is_none")]
    pub init_state: Option<InitState>,
    /// The encoder's output stride: 32, or 16 (the last stage dilated) [default: 32].
    #[arg(long)]
    #[serde(skip_serializing_if = "Option::is_none")]
    pub feature_stride: Option<usize>,
    /// Count the padding after <EOS> in the loss.
    #[arg(long)]
    #[serde(skip_serializing_if = "is_false")]
    pub include_padding: bool,
    /// Seeds the initialization, the shuffles and dropout [default: 2022].
    #[arg(long)]
    #[serde(skip_serializing_if = "Option::is_none")]
    pub seed: Option<u64>,
    /// Train on at most this many frames (the first, in the split's order) [default: all].
    #[arg(long, value_parser = super::positive)]
    #[serde(skip_serializing_if = "Option::is_none")]
    pub max_train: Option<usize>,
    /// Validate on at most this many frames each epoch [default: all].
    #[arg(long, value_parser = super::positive)]
    #[serde(skip_serializing_if = "Option::is_none")]
    pub max_val: Option<usize>,
    /// Fail on a missing image instead of skipping it.
    #[arg(long)]
    #[serde(skip_serializing_if = "is_false")]
    pub strict_images: bool,
    /// Train on the training frames' labels (and reason masks) permuted among them by the
    /// seed: the data randomization check of ria audit --sanity-label-randomized.
    #[arg(long)]
    #[serde(skip_serializing_if = "is_false")]
    pub permute_labels: bool,
    /// Keep each counterfactual twin (ria generate --twins) in its original's batch.
    #[arg(long)]
    #[serde(skip_serializing_if = "is_false")]
    pub pair_twins: bool,
    /// Overwrite a run folder that holds anything.
    #[arg(long)]
    #[serde(skip_serializing_if = "is_false")]
    pub force: bool,
    /// Data-parallel runs: batch norm with the statistics of all ranks' frames.
    #[arg(long)]
    #[serde(skip_serializing_if = "is_false")]
    pub sync_batchnorm: bool,
    /// Also checkpoint every this many steps (0: each epoch and on Ctrl-C only).
    #[arg(long)]
    #[serde(skip_serializing_if = "Option::is_none")]
    pub checkpoint_every: Option<usize>,
    /// Train as N data-parallel ranks simulated on threads of this process: the same
    /// model `mpirun -n N` trains (a check of a cluster run, or of the scheme).
    #[arg(long, value_parser = super::positive)]
    #[serde(skip)]
    pub simulate_ranks: Option<usize>,
}

fn is_false(b: &bool) -> bool {
    !*b
}

impl TrainArgs {
    /// The run's settings: defaults ← `--config` file ← flags.
    pub fn config(&self) -> Result<TrainConfig> {
        let mut flags = serde_json::to_value(self).map_err(|e| Error::new(format!("the flags: {e}")))?;
        if let (Some((h, w)), Some(object)) = (self.size, flags.as_object_mut()) {
            object.insert("image_h".into(), h.into());
            object.insert("image_w".into(), w.into());
        }
        TrainConfig::merge(self.config.as_deref(), flags)
    }
}

/// Ctrl-C (SIGINT) and SIGTERM set this flag; the training loop saves and returns.
pub fn stop_flag() -> Arc<AtomicBool> {
    let flag = Arc::new(AtomicBool::new(false));
    let f = flag.clone();
    // A second handler cannot be installed; a process trains once, so ignore that case.
    let _ = ctrlc::set_handler(move || f.store(true, Ordering::SeqCst));
    flag
}

/// Trains with the flags' settings, or continues the run `--resume` names (its own
/// settings, `--epochs` raising its epoch count when given).
pub fn run(args: &TrainArgs) -> Result<()> {
    let stop = stop_flag();
    let (cfg, resuming) = match &args.resume {
        Some(dir) => {
            let mut saved = TrainConfig::of_run(dir)?;
            if let Some(e) = args.epochs {
                saved.epochs = e;
            }
            (saved, true)
        }
        None => (args.config()?, false),
    };
    let out = cfg.out.clone();
    let outcome = match (args.simulate_ranks, super::mpi_processes()?) {
        (Some(_), Some(n)) => {
            return Err(Error::new(format!("--simulate-ranks under mpirun ({n} processes): use one or the other")))
        }
        (Some(n), None) if n > 1 => threads::first_failure(threads::run(n, |dist| {
            let (mut quiet, mut loud) = (std::io::sink(), std::io::stderr());
            let log: &mut dyn Write = if dist.rank() == 0 { &mut loud } else { &mut quiet };
            train_on(cfg.clone(), resuming, &stop, log, dist)
        }))?,
        (_, None) => train(cfg, resuming, &stop, &mut std::io::stderr())?,
        (None, Some(_)) => train_mpi(cfg, resuming, &stop)?,
    };
    match outcome {
        Outcome::Finished => {
            println!("trained: {}", out.join("model.safetensors").display());
            Ok(())
        }
        Outcome::Interrupted { .. } => {
            Err(Error::new(format!("interrupted; continue with: ria train --resume {}", out.display())))
        }
    }
}

/// Trains as this process's MPI rank; rank 0 logs. An error on one rank aborts the job
/// with its message (the others are waiting in a collective).
fn train_mpi(cfg: TrainConfig, resuming: bool, stop: &AtomicBool) -> Result<Outcome> {
    let dist = super::mpi_collective()?;
    let (mut quiet, mut loud) = (std::io::sink(), std::io::stderr());
    let log: &mut dyn Write = if dist.rank() == 0 { &mut loud } else { &mut quiet };
    let out = train_on(cfg, resuming, stop, log, dist.clone());
    if let Err(e) = &out {
        dist.abort(&format!("rank {}: {e}", dist.rank()));
    }
    out
}
