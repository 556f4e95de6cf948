//! The `ria` command line: parses the command and dispatches it. Each command's flags,
//! configuration and `run` live in src/cli/<command>.rs.

use clap::{Parser, Subcommand};
use ria::cli;
use std::process::ExitCode;

#[derive(Parser)]
#[command(
    name = "ria",
    version,
    about = "Reason-Induced Attention: explainable driving decisions on a from-scratch CPU engine"
)]
struct Cli {
    /// Threads for parallel kernels (default: all cores; also RIA_THREADS).
    #[arg(long, global = true)]
    threads: Option<usize>,
    #[command(subcommand)]
    command: Command,
}

/// The commands in the order a newcomer meets them: the demo, the pieces it runs, the
/// paper's table, then the tools for looking inside.
#[derive(Subcommand)]
enum Command {
    /// Generate scenes, train a small model, evaluate and audit it, write a report: start here.
    Demo(cli::demo::DemoArgs),
    /// Write a synthetic data set of driving scenes in BDD-OIA's layout.
    Generate(cli::generate::GenerateArgs),
    /// Train a model (teacher forcing, checkpoints every epoch and on Ctrl-C).
    Train(Box<cli::train::TrainArgs>),
    /// The paper's Table 2 metrics (BLEU-4, F1, mF1) of a checkpoint on a labelled split.
    Eval(cli::eval::EvalArgs),
    /// Reasons, actions and per-word attention pictures for images, with an HTML report.
    Explain(cli::explain::ExplainArgs),
    /// How faithful a checkpoint's explanations are: counterfactuals, sanity checks, grounding.
    Audit(cli::audit::AuditArgs),
    /// Table 2's figures for predictors that never look at the image (label files only).
    Baselines(cli::baselines::BaselinesArgs),
    /// Two evaluations of the same frames, figure by figure, with paired intervals.
    Compare(cli::compare::CompareArgs),
    /// The paper's Table 2: its three models trained, evaluated and audited, beside its figures.
    Reproduce(cli::reproduce::ReproduceArgs),
    /// A checkpoint's configuration, tensors and value statistics; a run folder's history.
    Inspect(cli::inspect::InspectArgs),
    /// Every layer of an encoder: torchvision path, output shape, parameters, mult-adds.
    Summary(cli::summary::SummaryArgs),
    /// Run a checkpoint on one image and keep every named intermediate value.
    Trace(cli::trace::TraceArgs),
    /// Check every op's and block's backward against central finite differences (f64).
    Gradcheck(cli::gradcheck::GradcheckArgs),
}

fn main() -> ExitCode {
    // Die quietly when the reader of our output goes away (`ria summary | head`).
    // SAFETY: setting the actions of two signals before any thread starts.
    unsafe {
        libc::signal(libc::SIGPIPE, libc::SIG_DFL);
        // A write past the file-size limit (`ulimit -f`) is then an error naming the
        // file, whose temporary is removed (src/io.rs), not a death in mid-write.
        libc::signal(libc::SIGXFSZ, libc::SIG_IGN);
    }
    ria::tune_allocator();
    let args = Cli::parse();
    if let Err(e) = cli::set_up_threads(args.threads) {
        eprintln!("error: {e}");
        return ExitCode::FAILURE;
    }
    if let Command::Train(a) = &args.command {
        if a.runs_outside_the_pool() {
            return run(args.command);
        }
    }
    ria::run_in_pool(|| run(args.command))
}

fn run(command: Command) -> ExitCode {
    let result = match command {
        Command::Gradcheck(a) => return cli::gradcheck::run(&a),
        Command::Generate(a) => cli::generate::run(&a),
        Command::Train(a) => cli::train::run(&a),
        Command::Eval(a) => cli::eval::run(&a),
        Command::Audit(a) => cli::audit::run(&a),
        Command::Baselines(a) => cli::baselines::run(&a),
        Command::Compare(a) => cli::compare::run(&a),
        Command::Explain(a) => cli::explain::run(&a),
        Command::Demo(a) => cli::demo::run(&a),
        Command::Summary(a) => cli::summary::run(&a),
        Command::Trace(a) => cli::trace::run(&a),
        Command::Inspect(a) => cli::inspect::run(&a),
        Command::Reproduce(a) => cli::reproduce::run(&a),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e}");
            ExitCode::FAILURE
        }
    }
}

#[cfg(test)]
mod tests {
    /// Every flag of every command says what it is in `--help`.
    #[test]
    fn every_flag_has_help() {
        use clap::CommandFactory;
        let cli = super::Cli::command();
        let mut missing = Vec::new();
        for cmd in cli.get_subcommands() {
            for arg in cmd.get_arguments() {
                let help = arg.get_help().map(|h| h.to_string()).unwrap_or_default();
                if help.trim().is_empty() && arg.get_long() != Some("help") {
                    missing.push(format!(
                        "ria {} --{}",
                        cmd.get_name(),
                        arg.get_long().unwrap_or(arg.get_id().as_str())
                    ));
                }
            }
        }
        assert!(missing.is_empty(), "flags without help: {}", missing.join(", "));
    }
}
