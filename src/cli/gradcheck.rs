//! `ria gradcheck`: the f64 finite-difference checks of every op and block, as a table.

use crate::gradcheck::{all_checks, run as run_check, TOLERANCE};
use crate::rng::Rng;
use std::process::ExitCode;
use std::time::Instant;

/// Check every op's and block's backward against central finite differences (f64).
#[derive(clap::Args, Debug)]
pub struct GradcheckArgs {
    /// Random configurations drawn per op or block.
    #[arg(long, default_value_t = 5)]
    pub cases: usize,
    /// Seed of the configurations (the same seed draws the same cases).
    #[arg(long, default_value_t = 2022)]
    pub seed: u64,
    /// Only the checks whose name contains this text.
    #[arg(long)]
    pub only: Option<String>,
}

pub fn run(args: &GradcheckArgs) -> ExitCode {
    let (cases, seed, only) = (args.cases, args.seed, args.only.as_deref());
    if cases == 0 {
        eprintln!("error: --cases must be at least 1");
        return ExitCode::FAILURE;
    }
    let checks: Vec<_> = all_checks().into_iter().filter(|c| only.is_none_or(|o| c.name.contains(o))).collect();
    if checks.is_empty() {
        eprintln!("error: no check's name contains {:?}", only.unwrap_or_default());
        return ExitCode::FAILURE;
    }
    println!("Gradient checks: analytic backward vs central differences (h = 1e-5) in f64, seed {seed}");
    println!("error = ‖analytic − numeric‖∞ / max(‖analytic‖∞, ‖numeric‖∞), worst tensor of the worst case; pass ≤ {TOLERANCE:e}\n");
    println!(
        "{:<42} {:>5} {:>7} {:>7} {:>12}  {:<4}  worst tensor",
        "op or block", "cases", "coords", "skipped", "max rel err", ""
    );
    let mut rng = Rng::new(seed);
    let mut failures = Vec::new();
    let start = Instant::now();
    for check in &checks {
        let (mut worst, mut worst_at, mut coords, mut skipped, mut ok) = (0.0f64, String::new(), 0, 0, true);
        for _ in 0..cases {
            let mut case_rng = rng.fork();
            let case = (check.generate)(&mut case_rng);
            let outcome = run_check(case, &mut case_rng);
            coords += outcome.coords;
            skipped += outcome.skipped;
            if !outcome.passed() {
                ok = false;
                failures.push(format!(
                    "{}: {} (error {:.2e} in {})",
                    check.name, outcome.config, outcome.max_rel_error, outcome.worst
                ));
            }
            if outcome.max_rel_error >= worst {
                worst = outcome.max_rel_error;
                worst_at = outcome.worst.clone();
            }
        }
        let verdict = if ok { "pass" } else { "FAIL" };
        println!(
            "{:<42} {:>5} {:>7} {:>7} {:>12.2e}  {verdict}  {worst_at}",
            check.name, cases, coords, skipped, worst
        );
    }
    println!("\n{} checks × {cases} cases in {:.1} s", checks.len(), start.elapsed().as_secs_f64());
    if failures.is_empty() {
        println!("all passed");
        ExitCode::SUCCESS
    } else {
        println!("{} failed:", failures.len());
        for f in &failures {
            println!("  {f}");
        }
        ExitCode::FAILURE
    }
}
