//! `ria gradcheck`: the f64 finite-difference checks of every op and block, as a table;
//! with `--weights` and `--data`, the check of a trained model's own training loss on the
//! user's frames (`crate::train::check`).

use crate::error::{Error, Result};
use crate::gradcheck::{all_checks, run as run_check, TOLERANCE};
use crate::rng::Rng;
use crate::train::check::{check_model_gradients, CheckOptions, LossSettings};
use crate::train::config::TrainConfig;
use std::path::{Path, PathBuf};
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
    /// Only the checks (or, with --weights, the tensors) whose name contains this text.
    #[arg(long)]
    pub only: Option<String>,
    /// Print the first case of each check laid open: the tape it records, f, and input
    /// 0's gradient beside its central difference (for learners; with --only).
    #[arg(long, requires = "only", conflicts_with = "weights")]
    pub show_tape: bool,
    /// Check this ria checkpoint's training loss instead, on frames of --data.
    #[arg(long, requires = "data")]
    pub weights: Option<PathBuf>,
    /// The data set folder whose frames the checkpoint's loss is checked on.
    #[arg(long, requires = "weights")]
    pub data: Option<PathBuf>,
    /// train, val or test: the split the batch comes from.
    #[arg(long, default_value = "train")]
    pub split: String,
    /// Frames in the batch (the first of the split).
    #[arg(long, default_value_t = 2, value_parser = super::positive)]
    pub batch: usize,
    /// Coordinates checked per tensor (and of the input images).
    #[arg(long, default_value_t = 3, value_parser = super::positive)]
    pub coords: usize,
    /// The run's config.json, for the loss's settings (default: config.json beside
    /// --weights, else ria train's defaults).
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Also tell, for every tensor, whether a backward this share off there (its gradient
    /// times 1 + share) would fail the check: the check's own test (0.01 for 1 %).
    #[arg(long, requires = "weights", value_parser = crate::parse::finite_positive)]
    pub faults: Option<f64>,
    /// Also write the checked tensors as JSON to this file.
    #[arg(long, requires = "weights")]
    pub json: Option<PathBuf>,
    /// Overwrite the file of --json if it exists.
    #[arg(long, requires = "json")]
    pub force: bool,
}

pub fn run(args: &GradcheckArgs) -> ExitCode {
    if let Some(weights) = &args.weights {
        return match check_checkpoint(args, weights) {
            Ok(passed) if passed => ExitCode::SUCCESS,
            Ok(_) => ExitCode::FAILURE,
            Err(e) => {
                eprintln!("error: {e}");
                ExitCode::FAILURE
            }
        };
    }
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
    if args.show_tape {
        for check in &checks {
            let mut case_rng = Rng::new(seed).fork();
            let case = (check.generate)(&mut case_rng);
            println!("{}\n{}", check.name, crate::gradcheck::walkthrough(case, &mut case_rng));
        }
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

/// The loss settings: --config, else the run folder's config.json beside the weights,
/// else `ria train`'s defaults; and where they came from.
fn loss_settings(args: &GradcheckArgs, weights: &Path) -> Result<(LossSettings, String)> {
    let beside = weights.parent().map(|d| d.join("config.json")).filter(|p| p.is_file());
    let (cfg, from) = match args.config.as_ref().or(beside.as_ref()) {
        Some(path) => (TrainConfig::merge(Some(path), serde_json::json!({}))?, path.display().to_string()),
        None => (TrainConfig::default(), "ria train's defaults (no config.json beside the weights)".to_string()),
    };
    Ok((LossSettings::of(cfg), from))
}

/// `ria gradcheck --weights W --data DIR`: prints the settings and a row per tensor
/// (`ModelCheck::table`); true when all pass.
fn check_checkpoint(args: &GradcheckArgs, weights: &Path) -> Result<bool> {
    let data = args.data.as_ref().expect("clap requires --data with --weights");
    super::refuse_existing(args.json.as_deref(), args.force)?;
    let (model, store) = crate::models::RiaModel::load_as::<f64>(weights)?;
    let vocab = model.vocabulary()?;
    let (settings, from) = loss_settings(args, weights)?;
    let frames = crate::data::bddoia::load_named_split(
        data,
        &args.split,
        settings.train.split,
        args.seed,
        vocab.set,
        false,
        crate::data::bddoia::MissingImages::Skip,
    )?
    .samples;
    if frames.is_empty() {
        return Err(Error::new(format!("{}: the {} split has no frames", data.display(), args.split)));
    }
    let batch: Vec<_> = frames.iter().take(args.batch).collect();
    println!(
        "Gradient of the training loss of {} on {} {} frames of {}, in f64",
        weights.display(),
        batch.len(),
        args.split,
        data.display()
    );
    println!("loss: {}; settings from {from}", settings.described());
    println!(
        "{} coordinates per tensor, central differences h = {:e}, every ReLU, ReLU6 and max-pool held on the piece the forward at θ took (h/2 beside to find any kink not held), seed {}\nerror = ‖analytic − numeric‖∞ / max(‖analytic‖∞, ‖numeric‖∞, ρ/τ) over the coordinates above the resolution ρ; pass ≤ τ = {:e} (docs/usage.md)\n",
        args.coords,
        crate::gradcheck::STEP,
        args.seed,
        crate::gradcheck::TOLERANCE
    );
    let mut rng = crate::rng::Rng::new(args.seed);
    // Progress on a terminal only: a log file gets no carriage returns.
    let tty = std::io::IsTerminal::is_terminal(&std::io::stderr());
    let mut progress = |name: &str| {
        if tty {
            eprint!("\rchecking {name:<60}")
        }
    };
    let opts = CheckOptions { coords: args.coords, fault: None };
    let check = check_model_gradients(&model, store, &batch, &vocab, &settings, &opts, &mut rng, &mut progress)?;
    if tty {
        eprint!("\r{:<70}\r", "");
    }
    print!("{}", check.table(args.only.as_deref()));
    let sweep = args.faults.map(|share| check.fault_sweep(share));
    if let Some(sweep) = &sweep {
        println!("{}", sweep.line());
    }
    if let Some(path) = &args.json {
        let mut value = serde_json::to_value(&check).map_err(|e| Error::new(format!("serializing: {e}")))?;
        if let Some(sweep) = &sweep {
            value["faults"] = serde_json::to_value(sweep).map_err(|e| Error::new(format!("serializing: {e}")))?;
        }
        let text = serde_json::to_string_pretty(&value).map_err(|e| Error::new(format!("serializing: {e}")))?;
        crate::io::write_atomic(path, text.as_bytes())?;
    }
    Ok(check.passed())
}
