//! `ria generate`: a synthetic data set in BDD-OIA's layout.

use crate::data::reasons::ReasonSet;
use crate::data::synthetic::generate;
use crate::error::Result;
use std::path::PathBuf;
use std::time::Instant;

/// Write a synthetic data set of driving scenes in BDD-OIA's layout.
#[derive(clap::Args, Debug)]
pub struct GenerateArgs {
    /// The folder to write (refused if it holds anything, unless --force).
    #[arg(long)]
    pub out: PathBuf,
    #[arg(long, default_value_t = 1000)]
    pub count: usize,
    #[arg(long, default_value_t = 2022)]
    pub seed: u64,
    /// Frame size HEIGHTxWIDTH.
    #[arg(long, default_value = "180x320", value_parser = super::parse_size)]
    pub size: (usize, usize),
    #[arg(long)]
    pub force: bool,
}

pub fn run(args: &GenerateArgs) -> Result<()> {
    let (h, w) = args.size;
    let start = Instant::now();
    let report = generate(&args.out, args.count, args.seed, w, h, args.force)?;
    println!("{} frames of {h}×{w} in {} ({:.1} s)", report.count, args.out.display(), start.elapsed().as_secs_f64());
    for (split, n) in &report.per_split {
        println!("  {split}: {n}");
    }
    let phrases = ReasonSet::Six.phrases();
    for (p, n) in phrases.iter().zip(report.reason_counts) {
        println!("  {p:<28} {n:>6} ({:.0} %)", 100.0 * n as f64 / report.count as f64);
    }
    Ok(())
}
