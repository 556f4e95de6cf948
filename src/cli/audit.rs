//! `ria audit`: how faithful a checkpoint's explanations are on a labelled split
//! (src/audit/, docs/explain.md).

use crate::audit::{audit, AuditConfig, AuditReport};
use crate::cli::eval::samples;
use crate::data::bddoia::SplitMode;
use crate::error::{Error, Result};
use crate::models::RiaModel;
use std::path::{Path, PathBuf};

/// The command's flags.
#[derive(clap::Args, Debug)]
pub struct AuditArgs {
    /// A ria checkpoint.
    #[arg(long)]
    pub weights: PathBuf,
    /// A data set folder in BDD-OIA's layout (reason masks, when present, are used).
    #[arg(long)]
    pub data: PathBuf,
    /// train, val or test
    #[arg(long, default_value = "test")]
    pub split: String,
    /// official (the data set's files) or seeded (80/20)
    #[arg(long, default_value = "official")]
    pub split_mode: String,
    /// Audit at most this many frames of the split (its first ones).
    #[arg(long)]
    pub count: Option<usize>,
    /// Seed of the permuted attention and the random cells.
    #[arg(long, default_value_t = 2022)]
    pub seed: u64,
    /// Points of each deletion curve after the first.
    #[arg(long, default_value_t = 16)]
    pub deletion_steps: usize,
    /// Mask the fewest most attended cells holding this share of a reason's attention.
    #[arg(long, default_value_t = 0.5)]
    pub mask_share: f64,
    #[arg(long, default_value_t = 16)]
    pub batch_size: usize,
    /// Also write the figures as JSON here.
    #[arg(long)]
    pub json: Option<PathBuf>,
}

/// Audits the checkpoint on the split the flags name.
pub fn audit_checkpoint(args: &AuditArgs) -> Result<AuditReport> {
    if args.batch_size == 0 {
        return Err(Error::new("--batch-size must be at least 1"));
    }
    if args.deletion_steps == 0 {
        return Err(Error::new("--deletion-steps must be at least 1"));
    }
    if !(args.mask_share > 0.0 && args.mask_share <= 1.0) {
        return Err(Error::new(format!("--mask-share {}: expected a share in (0, 1]", args.mask_share)));
    }
    let mode = match args.split_mode.as_str() {
        "official" => SplitMode::Official,
        "seeded" => SplitMode::Seeded,
        other => return Err(Error::new(format!("--split-mode {other}: expected official or seeded"))),
    };
    let (model, mut store) = RiaModel::load(&args.weights)?;
    let vocab = model.vocabulary()?;
    let mut set = samples(&args.data, &args.split, mode, args.seed, &vocab)?;
    if let Some(n) = args.count {
        if n == 0 {
            return Err(Error::new("--count must be at least 1"));
        }
        set.truncate(n);
    }
    let cfg = AuditConfig {
        batch: args.batch_size,
        seed: args.seed,
        deletion_steps: args.deletion_steps,
        mask_share: args.mask_share,
    };
    audit(&model, &mut store, &set, &vocab, &cfg)
}

pub fn run(args: &AuditArgs) -> Result<()> {
    let report = audit_checkpoint(args)?;
    println!("audit of {} on the {} split of {}\n", args.weights.display(), args.split, args.data.display());
    print!("{}", report.table());
    if let Some(path) = &args.json {
        write_json(&report, path)?;
        println!("\nwritten to {}", path.display());
    }
    Ok(())
}

pub fn write_json(report: &AuditReport, path: &Path) -> Result<()> {
    let text = serde_json::to_string_pretty(report).expect("the audit report serializes");
    crate::io::write_atomic(path, text.as_bytes())
}
