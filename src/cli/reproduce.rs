//! `ria reproduce`: the paper's Table 2 (three models on BDD-OIA) trained, evaluated and
//! audited in one resumable command (`crate::reproduce`).

use crate::error::{Error, Result};
use crate::reproduce::{reproduce, table, ReproduceConfig};
use std::path::PathBuf;

/// Train, evaluate and audit the paper's three Table 2 models; print the table beside the paper's.
#[derive(clap::Args, Debug)]
pub struct ReproduceArgs {
    /// BDD-OIA (or a data set from `ria generate`) in BDD-OIA's layout.
    #[arg(long)]
    pub data: PathBuf,
    /// The reproduction's folder: one run folder per row, the table, the figure. Run the
    /// same command again to continue an interrupted reproduction.
    #[arg(long)]
    pub out: PathBuf,
    /// torchvision ResNet50 weights (tools/export_torchvision.py) for the two ResNet rows.
    #[arg(long)]
    pub resnet50: Option<PathBuf>,
    /// torchvision MobileNetV2 weights for the MobileNet row.
    #[arg(long)]
    pub mobilenet_v2: Option<PathBuf>,
    /// Train the encoders end to end (default: frozen, on a cached feature pass).
    #[arg(long)]
    pub fine_tune: bool,
    /// A JSON file of `ria train` settings applied to all three rows over the authors'
    /// defaults (e.g. smaller encoders on synthetic data).
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Test frames each row's audit covers (0: no audit).
    #[arg(long, default_value_t = 200)]
    pub audit_count: usize,
    /// Runs of each row, with seeds s, s + 1, … (s: the settings' seed): figures are
    /// reported as mean ± std over them.
    #[arg(long, default_value_t = 1, value_parser = super::positive)]
    pub seeds: usize,
    /// Resamples of the test frames for each figure's 95 % interval (0: no intervals).
    #[arg(long, default_value_t = 1000)]
    pub bootstrap: usize,
    /// Remove and recompute the runs in --out that were made for other data or settings
    /// (without it they are refused, naming what differs).
    #[arg(long)]
    pub force: bool,
}

pub fn run(args: &ReproduceArgs) -> Result<()> {
    let cfg = ReproduceConfig {
        data: args.data.clone(),
        out: args.out.clone(),
        resnet50: args.resnet50.clone(),
        mobilenet_v2: args.mobilenet_v2.clone(),
        fine_tune: args.fine_tune,
        settings: args.config.clone(),
        audit_count: args.audit_count,
        seeds: args.seeds,
        bootstrap: args.bootstrap,
        force: args.force,
    };
    if cfg.resnet50.is_none() || cfg.mobilenet_v2.is_none() {
        eprintln!(
            "note: without --resnet50 and --mobilenet-v2 the encoders start from random weights, not ImageNet's as in the paper"
        );
    }
    let stop = super::train::stop_flag();
    let Some(result) = reproduce(&cfg, &stop, &mut std::io::stderr())? else {
        return Err(Error::new(format!(
            "interrupted; run the same command again to continue (the runs in {} keep their checkpoints)",
            args.out.display()
        )));
    };
    println!("\n{}", table(&result));
    println!("wrote {}, {}", args.out.join("reproduce.json").display(), args.out.join("curves.png").display());
    Ok(())
}
