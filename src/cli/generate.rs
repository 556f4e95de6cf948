//! `ria generate`: a synthetic data set in BDD-OIA's layout.

use crate::data::reasons::ReasonSet;
use crate::data::synthetic::{generate_with, GenerateConfig};
use crate::error::Result;
use std::path::PathBuf;
use std::time::Instant;

/// Write a synthetic data set of driving scenes in BDD-OIA's layout.
#[derive(clap::Args, Debug)]
pub struct GenerateArgs {
    /// The folder to write (refused if it holds anything, unless --force).
    #[arg(long)]
    pub out: PathBuf,
    /// Frames to write (70 % train, 15 % val, 15 % test).
    #[arg(long, default_value_t = 1000)]
    pub count: usize,
    /// Seeds every scene (frame i's scene depends only on the seed and i).
    #[arg(long, default_value_t = 2022)]
    pub seed: u64,
    /// Frame size HEIGHTxWIDTH.
    #[arg(long, default_value = "180x320", value_parser = super::parse_size)]
    pub size: (usize, usize),
    /// Overwrite a folder that holds anything.
    #[arg(long)]
    pub force: bool,
    /// Also write each frame's counterfactuals (each true reason's cause removed) and
    /// invariance edits as images under counterfactuals/, with their masks and an index.
    #[arg(long)]
    pub counterfactuals: bool,
    /// Counterfactual pairs for training: every second training frame is its
    /// predecessor with one cause removed (ria train --pair-twins batches them together).
    #[arg(long)]
    pub twins: bool,
}

pub fn run(args: &GenerateArgs) -> Result<()> {
    let (h, w) = args.size;
    let start = Instant::now();
    let cfg = GenerateConfig {
        count: args.count,
        seed: args.seed,
        width: w,
        height: h,
        overwrite: args.force,
        counterfactuals: args.counterfactuals,
        twins: args.twins,
    };
    let report = generate_with(&args.out, &cfg)?;
    println!("{} frames of {h}×{w} in {} ({:.1} s)", report.count, args.out.display(), start.elapsed().as_secs_f64());
    if args.counterfactuals {
        println!("  {} counterfactual and invariance images in counterfactuals/", report.counterfactuals);
    }
    for (split, n) in &report.per_split {
        println!("  {split}: {n}");
    }
    let phrases = ReasonSet::Six.phrases();
    for (p, n) in phrases.iter().zip(report.reason_counts) {
        println!("  {p:<28} {n:>6} ({:.0} %)", 100.0 * n as f64 / report.count as f64);
    }
    Ok(())
}
