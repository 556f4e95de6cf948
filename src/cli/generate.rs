//! `ria generate`: a synthetic data set in BDD-OIA's layout.

use crate::cli::summary::parse_size;
use crate::data::reasons::ReasonSet;
use crate::data::synthetic::generate;
use crate::error::Result;
use std::path::Path;
use std::time::Instant;

pub fn run(out: &Path, count: usize, seed: u64, size: &str, force: bool) -> Result<()> {
    let (h, w) = parse_size(size)?;
    let start = Instant::now();
    let report = generate(out, count, seed, w, h, force)?;
    println!("{} frames of {h}×{w} in {} ({:.1} s)", report.count, out.display(), start.elapsed().as_secs_f64());
    for (split, n) in &report.per_split {
        println!("  {split}: {n}");
    }
    let phrases = ReasonSet::Six.phrases();
    for (p, n) in phrases.iter().zip(report.reason_counts) {
        println!("  {p:<28} {n:>6} ({:.0} %)", 100.0 * n as f64 / report.count as f64);
    }
    Ok(())
}
