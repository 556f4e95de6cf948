//! The `ria` command line: the commands and their dispatch, for the two binaries that
//! run it (src/main.rs, and mpi/'s `ria-mpi`, which adds the MPI backend). Each
//! command's flags, configuration and `run` live in `src/cli/<command>.rs`.

use super::MpiStart;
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
    Demo(super::demo::DemoArgs),
    /// Write a synthetic data set of driving scenes in BDD-OIA's layout.
    Generate(super::generate::GenerateArgs),
    /// Train a model (teacher forcing, checkpoints every epoch and on Ctrl-C).
    Train(Box<super::train::TrainArgs>),
    /// The paper's Table 2 metrics (BLEU-4, F1, mF1) of a checkpoint on a labelled split.
    Eval(super::eval::EvalArgs),
    /// Reasons, actions and per-word attention pictures for images, with an HTML report.
    Explain(super::explain::ExplainArgs),
    /// How faithful a checkpoint's explanations are: counterfactuals, sanity checks, grounding.
    Audit(super::audit::AuditArgs),
    /// Table 2's figures for predictors that never look at the image (label files only).
    Baselines(super::baselines::BaselinesArgs),
    /// Two evaluations of the same frames, figure by figure, with paired intervals.
    Compare(super::compare::CompareArgs),
    /// The paper's Table 2: its three models trained, evaluated and audited, beside its figures.
    Reproduce(super::reproduce::ReproduceArgs),
    /// A checkpoint's configuration, tensors and value statistics; a run folder's history.
    Inspect(super::inspect::InspectArgs),
    /// Every layer of an encoder: torchvision path, output shape, parameters, mult-adds.
    Summary(super::summary::SummaryArgs),
    /// Run a checkpoint on one image and keep every named intermediate value.
    Trace(super::trace::TraceArgs),
    /// Check every op's and block's backward against central finite differences (f64).
    Gradcheck(super::gradcheck::GradcheckArgs),
}

/// The `ria` command line: parses the arguments and runs the command. `mpi` starts this
/// process as an MPI rank: the `ria-mpi` binary (mpi/) passes its backend, `ria` passes
/// `None` and refuses to run under mpirun.
pub fn main(mpi: Option<MpiStart>) -> ExitCode {
    // Die quietly when the reader of our output goes away (`ria summary | head`).
    // SAFETY: setting the actions of two signals before any thread starts.
    unsafe {
        libc::signal(libc::SIGPIPE, libc::SIG_DFL);
        // A write past the file-size limit (`ulimit -f`) is then an error naming the
        // file, whose temporary is removed (src/io.rs), not a death in mid-write.
        libc::signal(libc::SIGXFSZ, libc::SIG_IGN);
    }
    crate::tune_allocator();
    let args = Cli::parse();
    if let Err(e) = super::set_up_threads(args.threads) {
        eprintln!("error: {e}");
        return ExitCode::FAILURE;
    }
    if let Command::Train(a) = &args.command {
        if a.runs_outside_the_pool() {
            return run(args.command, mpi);
        }
    }
    crate::run_in_pool(|| run(args.command, mpi))
}

fn run(command: Command, mpi: Option<MpiStart>) -> ExitCode {
    let result = match command {
        Command::Gradcheck(a) => return super::gradcheck::run(&a),
        Command::Generate(a) => super::generate::run(&a),
        Command::Train(a) => super::train::run(&a, mpi),
        Command::Eval(a) => super::eval::run(&a, mpi),
        Command::Audit(a) => super::audit::run(&a),
        Command::Baselines(a) => super::baselines::run(&a),
        Command::Compare(a) => super::compare::run(&a),
        Command::Explain(a) => super::explain::run(&a),
        Command::Demo(a) => super::demo::run(&a),
        Command::Summary(a) => super::summary::run(&a),
        Command::Trace(a) => super::trace::run(&a),
        Command::Inspect(a) => super::inspect::run(&a),
        Command::Reproduce(a) => super::reproduce::run(&a),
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
