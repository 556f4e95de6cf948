//! `ria audit`: how faithful a checkpoint's explanations are on a labelled split
//! (src/audit/, docs/explain.md).

use super::CheckpointOnSplit;
use crate::audit::{audit, AuditConfig, AuditInputs, AuditReport};
use crate::data::synthetic::Shift;
use crate::error::{Error, Result};
use crate::eval::stats::Bootstrap;
use std::path::PathBuf;

/// How faithful a checkpoint's explanations are: grounding on the reason masks, and
/// what happens to the decisions when the attention or the attended pixels change.
#[derive(clap::Args, Debug)]
pub struct AuditArgs {
    #[command(flatten)]
    pub on: CheckpointOnSplit,
    /// Audit at most this many frames of the split (its first ones).
    #[arg(long, value_parser = super::positive)]
    pub count: Option<usize>,
    /// Points of each deletion curve after the first.
    #[arg(long, default_value_t = 16, value_parser = super::positive)]
    pub deletion_steps: usize,
    /// Mask the fewest most attended cells holding this share of a reason's attention.
    #[arg(long, default_value_t = 0.5, value_parser = crate::parse::finite)]
    pub mask_share: f64,
    /// Frames encoded together.
    #[arg(long, default_value_t = 16, value_parser = super::positive)]
    pub batch_size: usize,
    /// Resamples of the frames for each figure's 95 % interval (0: no intervals).
    #[arg(long, default_value_t = 1000)]
    pub bootstrap: usize,
    /// Compare the attention with Grad-CAM, input × gradient and integrated gradients on
    /// this many of the first frames (0: no comparison).
    #[arg(long, default_value_t = 100)]
    pub methods_count: usize,
    /// Points of each integrated-gradients path.
    #[arg(long, default_value_t = 32, value_parser = super::positive)]
    pub ig_steps: usize,
    /// Run the sanity checks (the model randomized layer by layer) on this many of the
    /// first frames (0: not run).
    #[arg(long, default_value_t = 100)]
    pub sanity_count: usize,
    /// A model of the same setup trained independently (another seed): the sanity
    /// checks' reference band. Repeat for more.
    #[arg(long)]
    pub sanity_reference: Vec<PathBuf>,
    /// A model trained on permuted labels (ria train --permute-labels): the data
    /// randomization check.
    #[arg(long)]
    pub sanity_label_randomized: Option<PathBuf>,
    /// Film the audited scenes again under each of these shifts, comma-separated, and
    /// report the counterfactual figures and the explanation's stability under each:
    /// size=HxW, brightness=B, contrast=C, blur=S, jpeg=Q, noise=N, pitch=P (docs/explain.md).
    /// Needs the data set's scenes.jsonl.
    #[arg(long)]
    pub shifts: Option<String>,
    /// Run ROAD (removal by noisy linear imputation) on the attention of this many of the
    /// first frames (0: not run).
    #[arg(long, default_value_t = 100)]
    pub road_count: usize,
    /// Audit uniform maps in place of each reason's attention: an explanation that says
    /// nothing, to see which tests tell it from the attention (docs/explain.md).
    #[arg(long)]
    pub uniform_maps: bool,
    /// Also write the figures as JSON here.
    #[arg(long)]
    pub json: Option<PathBuf>,
    /// Overwrite the --json file if it exists.
    #[arg(long)]
    pub force: bool,
}

impl AuditArgs {
    /// The audit's settings, checked.
    pub fn config(&self) -> Result<AuditConfig> {
        if !(self.mask_share > 0.0 && self.mask_share <= 1.0) {
            return Err(Error::new(format!("--mask-share {}: expected a share in (0, 1]", self.mask_share)));
        }
        if self.sanity_count == 0 && (!self.sanity_reference.is_empty() || self.sanity_label_randomized.is_some()) {
            return Err(Error::new(
                "--sanity-reference and --sanity-label-randomized are models for the sanity checks, which --sanity-count 0 turns off: drop them, or give a count",
            ));
        }
        Ok(AuditConfig {
            batch: self.batch_size,
            seed: self.on.seed,
            deletion_steps: self.deletion_steps,
            mask_share: self.mask_share,
            bootstrap: Bootstrap { resamples: self.bootstrap, seed: self.on.seed },
            methods_frames: self.methods_count,
            ig_steps: self.ig_steps,
            sanity_frames: self.sanity_count,
            shifts: self.shifts.as_deref().map(Shift::parse_list).transpose()?.unwrap_or_default(),
            road_frames: self.road_count,
            uniform_maps: self.uniform_maps,
        })
    }
}

/// Audits the checkpoint on the split the flags name.
pub fn audit_checkpoint(args: &AuditArgs) -> Result<AuditReport> {
    args.config()?; // the flags, checked before the checkpoint is read
    let (model, mut store) = crate::models::RiaModel::load(&args.on.weights)?;
    let checkpoint = crate::models::RiaModel::checkpoint_file(&args.on.weights)?;
    let familiarity = crate::familiarity::Familiarity::of_checkpoint(&checkpoint)?;
    audit_model(&model, &mut store, familiarity.as_ref(), args, None)
}

/// `audit_checkpoint` on a model already in memory, with its training frames'
/// statistics if it has them (the Python package's `ria.audit`), telling `progress`
/// of each batch; `args.on.weights` is not read.
pub fn audit_model(
    model: &crate::models::RiaModel,
    store: &mut crate::params::ParamStore<f32>,
    familiarity: Option<&crate::familiarity::Familiarity>,
    args: &AuditArgs,
    progress: Option<&dyn crate::progress::Progress>,
) -> Result<AuditReport> {
    let cfg = args.config()?;
    let vocab = model.vocabulary()?;
    let set = args.on.load_split(&vocab, args.count, false)?;
    let scenes = crate::data::synthetic::load_scenes(&args.on.data)?;
    let inputs = AuditInputs {
        scenes: scenes.as_ref(),
        data: Some(&args.on.data),
        familiarity,
        references: crate::audit::load_models(&args.sanity_reference)?,
        label_randomized: crate::audit::load_models(args.sanity_label_randomized.as_slice())?.pop(),
        progress,
    };
    audit(model, store, &set, &vocab, &cfg, inputs)
}

pub fn run(args: &AuditArgs) -> Result<()> {
    super::refuse_existing(args.json.as_deref(), args.force)?;
    let report = audit_checkpoint(args)?;
    let on = &args.on;
    println!("audit of {} on the {} split of {}\n", on.weights.display(), on.split, on.data.display());
    print!("{}", report.table());
    if let Some(path) = &args.json {
        crate::io::write_json(path, &report)?;
        println!("\nwritten to {}", path.display());
    }
    Ok(())
}
