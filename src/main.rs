//! The `ria` command line.

use clap::{Parser, Subcommand};
use std::path::PathBuf;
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
    /// Every layer of an encoder: torchvision path, output shape, parameters, mult-adds.
    Summary {
        /// resnet50 or mobilenet_v2
        #[arg(long, default_value = "resnet50")]
        arch: String,
        /// Input size HEIGHTxWIDTH.
        #[arg(long, default_value = "180x320")]
        input: String,
        /// ResNet: the stem's channels (64); MobileNetV2: the width multiplier (1.0).
        #[arg(long)]
        width: Option<f64>,
        /// At most this many blocks per stage (a smaller model).
        #[arg(long)]
        depth: Option<usize>,
    },
    /// Run a checkpoint on one image and keep every named intermediate value.
    Trace {
        /// A ria checkpoint (.safetensors).
        #[arg(long)]
        weights: PathBuf,
        /// A JPEG or PNG image.
        #[arg(long)]
        image: PathBuf,
        /// Write the values to this safetensors file.
        #[arg(long)]
        out: Option<PathBuf>,
        /// Longest sentence, in words.
        #[arg(long, default_value_t = 40)]
        max_len: usize,
        /// Overwrite --out if it exists.
        #[arg(long)]
        force: bool,
    },
}

fn main() -> ExitCode {
    // Die quietly when the reader of our output goes away (`ria summary | head`).
    // SAFETY: restoring the default action of a signal before any thread starts.
    unsafe {
        libc::signal(libc::SIGPIPE, libc::SIG_DFL);
    }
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
    let result = match cli.command {
        Command::Gradcheck { cases, seed, only } => return ria::cli::gradcheck::run(cases, seed, only.as_deref()),
        Command::Summary { arch, input, width, depth } => ria::cli::summary::run(&arch, &input, width, depth),
        Command::Trace { weights, image, out, max_len, force } => {
            ria::cli::trace::run(&weights, &image, out.as_deref(), max_len, force)
        }
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e}");
            ExitCode::FAILURE
        }
    }
}
