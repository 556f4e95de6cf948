//! The `ria` command line.

use clap::{Parser, Subcommand};
use std::process::ExitCode;

#[derive(Parser)]
#[command(
    name = "ria",
    version,
    about = "Reason-Induced Attention: explainable driving decisions on a from-scratch CPU engine"
)]
struct Cli {
    /// Threads for parallel kernels (default: all cores; also RIA_THREADS).
    #[arg(long, global = true, env = "RIA_THREADS")]
    threads: Option<usize>,
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Check every op's and block's backward against central finite differences (f64).
    Gradcheck {
        /// Random configurations drawn per op or block.
        #[arg(long, default_value_t = 5)]
        cases: usize,
        /// Seed of the configurations (the same seed draws the same cases).
        #[arg(long, default_value_t = 2022)]
        seed: u64,
        /// Only the checks whose name contains this text.
        #[arg(long)]
        only: Option<String>,
    },
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    if let Some(threads) = cli.threads {
        if threads == 0 {
            eprintln!("error: --threads must be at least 1");
            return ExitCode::FAILURE;
        }
        if let Err(e) = rayon::ThreadPoolBuilder::new().num_threads(threads).build_global() {
            eprintln!("error: could not set up {threads} threads: {e}");
            return ExitCode::FAILURE;
        }
    }
    match cli.command {
        Command::Gradcheck { cases, seed, only } => ria::cli::gradcheck::run(cases, seed, only.as_deref()),
    }
}
