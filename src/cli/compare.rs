//! `ria compare`: two evaluations of the same frames, figure by figure, with the interval
//! of each difference over paired resamples (src/eval/intervals.rs).

use crate::error::Result;
use crate::eval::intervals::{compare, Difference};
use crate::eval::predictions::predictions;
use crate::eval::stats::Bootstrap;
use std::path::PathBuf;

/// Two evaluations (ria eval --json) of the same frames: each figure's difference with its
/// 95 % interval; "A is higher" only where the interval excludes 0.
#[derive(clap::Args, Debug)]
pub struct CompareArgs {
    /// The first evaluation's JSON (A).
    pub a: PathBuf,
    /// The second's (B).
    pub b: PathBuf,
    /// Paired resamples of the frames.
    #[arg(long, default_value_t = 1000, value_parser = super::positive)]
    pub bootstrap: usize,
    /// Seeds the resamples.
    #[arg(long, default_value_t = 2022)]
    pub seed: u64,
    /// Also write the differences as JSON here.
    #[arg(long)]
    pub json: Option<PathBuf>,
    /// Overwrite the --json file if it exists.
    #[arg(long)]
    pub force: bool,
}

pub fn run(args: &CompareArgs) -> Result<()> {
    super::refuse_existing(args.json.as_deref(), args.force)?;
    let (a, b) = (predictions(&args.a)?, predictions(&args.b)?);
    let boot = Bootstrap { resamples: args.bootstrap, seed: args.seed };
    let diffs = compare(&a, &b, &boot)?;
    println!(
        "A = {}\nB = {}\n{} frames, {} paired resamples\n",
        args.a.display(),
        args.b.display(),
        a.len(),
        args.bootstrap
    );
    if let Some(short) = crate::eval::evidence::shortfall(a.len(), crate::eval::evidence::MIN_FRAMES, "frames") {
        println!("Too few frames to tell the two apart: {short}. Every figure's verdict is \"cannot judge\".\n");
    }
    print!("{}", table(&diffs));
    if let Some(path) = &args.json {
        crate::io::write_json(path, &diffs)?;
        println!("\nwritten to {}", path.display());
    }
    Ok(())
}

fn table(diffs: &[Difference]) -> String {
    let mut s = format!(
        "{:<18} {:>8} {:>8} {:>9} {:>20} {:>9}  {}\n",
        "figure", "A", "B", "A − B", "95 % interval", "A higher", ""
    );
    for d in diffs {
        let ci = d.difference_ci95.map_or("–".to_string(), |[lo, hi]| format!("{lo:+.3} … {hi:+.3}"));
        s += &format!(
            "{:<18} {:>8.3} {:>8.3} {:>+9.3} {:>20} {:>8.1}%  {}\n",
            d.figure,
            d.a,
            d.b,
            d.difference,
            ci,
            100.0 * d.a_higher_share,
            match d.verdict {
                "a is higher" => "A is higher",
                "b is higher" => "B is higher",
                other => other,
            }
        );
    }
    s
}
