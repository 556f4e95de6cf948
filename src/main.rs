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
    /// Write a synthetic data set of driving scenes in BDD-OIA's layout.
    Generate {
        /// The folder to write (refused if it holds anything, unless --force).
        #[arg(long)]
        out: PathBuf,
        #[arg(long, default_value_t = 1000)]
        count: usize,
        #[arg(long, default_value_t = 2022)]
        seed: u64,
        /// Frame size HEIGHTxWIDTH.
        #[arg(long, default_value = "180x320")]
        size: String,
        #[arg(long)]
        force: bool,
    },
    /// Train a model (teacher forcing, checkpoints every epoch and on Ctrl-C).
    Train(Box<TrainArgs>),
    /// The paper's Table 2 metrics (BLEU-4, F1, mF1) of a checkpoint on a labelled split.
    Eval {
        #[arg(long)]
        weights: PathBuf,
        #[arg(long)]
        data: PathBuf,
        /// train, val or test
        #[arg(long, default_value = "test")]
        split: String,
        /// official (the data set's files) or seeded (80/20)
        #[arg(long, default_value = "official")]
        split_mode: String,
        #[arg(long, default_value_t = 2022)]
        seed: u64,
        /// Also write the report as JSON here.
        #[arg(long)]
        json: Option<PathBuf>,
        #[arg(long, default_value_t = 16)]
        batch_size: usize,
        /// Beam width (1: greedy decoding).
        #[arg(long, default_value_t = 1)]
        beam: usize,
    },
    /// How faithful a checkpoint's explanations are: grounding on the reason masks, and
    /// what happens to the decisions when the attention or the attended pixels change.
    Audit(ria::cli::audit::AuditArgs),
    /// Reasons, actions and per-word attention pictures for images, with an HTML report.
    Explain {
        /// A ria checkpoint (default: the shipped weights/demo.safetensors).
        #[arg(long)]
        weights: Option<PathBuf>,
        /// Labelled images from a data set folder, marked right or wrong in the report.
        #[arg(long)]
        data: Option<PathBuf>,
        #[arg(long, default_value = "test")]
        split: String,
        #[arg(long, default_value_t = 12)]
        count: usize,
        /// Where the figures and report.html go.
        #[arg(long, default_value = "explain")]
        out: PathBuf,
        #[arg(long)]
        force: bool,
        /// Beam width (1: greedy decoding).
        #[arg(long, default_value_t = 1)]
        beam: usize,
        /// Image files (JPEG or PNG).
        images: Vec<PathBuf>,
    },
    /// Generate a synthetic data set, train a small model on it, evaluate it and write a report.
    Demo {
        #[arg(long, default_value = "demo")]
        out: PathBuf,
        /// Frames to generate (70 % train, 15 % val, 15 % test).
        #[arg(long, default_value_t = 3000)]
        count: usize,
        #[arg(long, default_value_t = 10)]
        epochs: usize,
        #[arg(long, default_value_t = 2022)]
        seed: u64,
        /// Overwrite the demo folder.
        #[arg(long)]
        force: bool,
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

/// Flags override the config file, which overrides the defaults (the authors' settings).
#[derive(clap::Args)]
struct TrainArgs {
    /// A JSON file with any of the settings below (snake_case names).
    #[arg(long)]
    config: Option<PathBuf>,
    /// Continue the run in this folder where it stopped.
    #[arg(long)]
    resume: Option<PathBuf>,
    /// A data set folder in BDD-OIA's layout.
    #[arg(long)]
    data: Option<PathBuf>,
    /// The run folder.
    #[arg(long)]
    out: Option<PathBuf>,
    /// mobilenet_v2 or resnet50
    #[arg(long)]
    arch: Option<String>,
    #[arg(long)]
    width: Option<f64>,
    #[arg(long)]
    depth: Option<usize>,
    /// The input gate of eq. 5.
    #[arg(long)]
    gate: bool,
    /// Train the decoder only, on cached encoder features.
    #[arg(long)]
    freeze_encoder: bool,
    /// Initial weights (a ria checkpoint, or a torchvision backbone).
    #[arg(long)]
    weights: Option<PathBuf>,
    /// Frame size HEIGHTxWIDTH.
    #[arg(long)]
    size: Option<String>,
    #[arg(long)]
    hidden: Option<usize>,
    #[arg(long)]
    embed: Option<usize>,
    /// six or twenty_one
    #[arg(long)]
    reasons: Option<String>,
    /// official or seeded (80/20)
    #[arg(long)]
    split: Option<String>,
    #[arg(long, allow_hyphen_values = true)]
    epochs: Option<i64>,
    #[arg(long, allow_hyphen_values = true)]
    batch_size: Option<i64>,
    /// sgd, adam or adamw
    #[arg(long)]
    optimizer: Option<String>,
    #[arg(long, allow_hyphen_values = true)]
    lr: Option<f64>,
    #[arg(long)]
    momentum: Option<f64>,
    #[arg(long)]
    weight_decay: Option<f64>,
    /// Clip gradients to this global norm (0: off).
    #[arg(long)]
    clip: Option<f64>,
    /// none, step or plateau
    #[arg(long)]
    schedule: Option<String>,
    #[arg(long)]
    gamma: Option<f64>,
    /// λ of the doubly stochastic attention penalty.
    #[arg(long)]
    attention_reg: Option<f64>,
    /// λ of attention supervision with the reason masks (Liu et al. 2017; needs masks).
    #[arg(long)]
    attention_supervision: Option<f64>,
    /// The LSTM's first state: mean (from the mean region, the paper) or zeros.
    #[arg(long)]
    init_state: Option<String>,
    /// The encoder's output stride: 32, or 16 (the last stage dilated).
    #[arg(long)]
    feature_stride: Option<usize>,
    /// Count the padding after <EOS> in the loss.
    #[arg(long)]
    include_padding: bool,
    #[arg(long)]
    seed: Option<u64>,
    #[arg(long)]
    max_train: Option<usize>,
    /// Validate on at most this many frames each epoch.
    #[arg(long)]
    max_val: Option<usize>,
    /// Fail on a missing image instead of skipping it.
    #[arg(long)]
    strict_images: bool,
    /// Overwrite a run folder that holds anything.
    #[arg(long)]
    force: bool,
}

impl TrainArgs {
    /// The settings, the run to resume, and the epoch count when --epochs was given.
    #[allow(clippy::type_complexity)]
    fn into_config(
        self,
    ) -> Result<(ria::train::config::TrainConfig, Option<PathBuf>, Option<usize>), ria::error::Error> {
        use ria::error::Error;
        let mut c = match &self.config {
            Some(p) => ria::cli::train::read_config(p)?,
            None => ria::train::config::TrainConfig::default(),
        };
        let enum_value = |flag: &str, v: &str| -> Result<serde_json::Value, Error> {
            serde_json::from_str(&format!("\"{v}\""))
                .map_err(|_| Error::new(format!("--{flag} {v}: not a valid value")))
        };
        let count = |flag: &str, v: i64| -> Result<usize, Error> {
            usize::try_from(v)
                .ok()
                .filter(|&n| n > 0)
                .ok_or_else(|| Error::new(format!("--{flag} {v}: must be at least 1")))
        };
        if let Some(v) = self.data {
            c.data = v;
        }
        if let Some(v) = self.out {
            c.out = v;
        }
        if let Some(v) = self.arch {
            c.arch = v;
        }
        if self.width.is_some() {
            c.width = self.width;
        }
        if self.depth.is_some() {
            c.depth = self.depth;
        }
        c.gate |= self.gate;
        c.freeze_encoder |= self.freeze_encoder;
        if self.weights.is_some() {
            c.weights = self.weights;
        }
        if let Some(s) = self.size {
            let (h, w) = ria::cli::summary::parse_size(&s)?;
            c.image_h = h;
            c.image_w = w;
        }
        if let Some(v) = self.hidden {
            c.hidden = v;
        }
        if let Some(v) = self.embed {
            c.embed = v;
        }
        if let Some(v) = self.reasons {
            c.reasons = serde_json::from_value(enum_value("reasons", &v)?)
                .map_err(|_| Error::new(format!("--reasons {v}: expected six or twenty_one")))?;
        }
        if let Some(v) = self.split {
            c.split = serde_json::from_value(enum_value("split", &v)?)
                .map_err(|_| Error::new(format!("--split {v}: expected official or seeded")))?;
        }
        let epochs = self.epochs.map(|v| count("epochs", v)).transpose()?;
        if let Some(v) = epochs {
            c.epochs = v;
        }
        if let Some(v) = self.batch_size {
            c.batch_size = count("batch-size", v)?;
        }
        if let Some(v) = self.optimizer {
            c.optimizer = serde_json::from_value(enum_value("optimizer", &v)?)
                .map_err(|_| Error::new(format!("--optimizer {v}: expected sgd, adam or adamw")))?;
        }
        if let Some(v) = self.lr {
            c.lr = v;
        }
        if let Some(v) = self.momentum {
            c.momentum = v;
        }
        if let Some(v) = self.weight_decay {
            c.weight_decay = v;
        }
        if let Some(v) = self.clip {
            c.clip = v;
        }
        if let Some(v) = self.schedule {
            c.schedule = serde_json::from_value(enum_value("schedule", &v)?)
                .map_err(|_| Error::new(format!("--schedule {v}: expected none, step or plateau")))?;
        }
        if let Some(v) = self.gamma {
            c.gamma = v;
        }
        if let Some(v) = self.attention_reg {
            c.attention_reg = v;
        }
        if let Some(v) = self.attention_supervision {
            c.attention_supervision = v;
        }
        if let Some(v) = self.init_state {
            c.init_state = serde_json::from_value(enum_value("init-state", &v)?)
                .map_err(|_| Error::new(format!("--init-state {v}: expected mean or zeros")))?;
        }
        if let Some(v) = self.feature_stride {
            c.feature_stride = v;
        }
        c.include_padding |= self.include_padding;
        if let Some(v) = self.seed {
            c.seed = v;
        }
        if self.max_train.is_some() {
            c.max_train = self.max_train;
        }
        if self.max_val.is_some() {
            c.max_val = self.max_val;
        }
        c.strict_images |= self.strict_images;
        c.force |= self.force;
        Ok((c, self.resume, epochs))
    }
}

fn parse_split_mode(text: &str) -> Result<ria::data::bddoia::SplitMode, ria::error::Error> {
    match text {
        "official" => Ok(ria::data::bddoia::SplitMode::Official),
        "seeded" => Ok(ria::data::bddoia::SplitMode::Seeded),
        other => Err(ria::error::Error::new(format!("--split-mode {other}: expected official or seeded"))),
    }
}

fn main() -> ExitCode {
    // Die quietly when the reader of our output goes away (`ria summary | head`).
    // SAFETY: restoring the default action of a signal before any thread starts.
    unsafe {
        libc::signal(libc::SIGPIPE, libc::SIG_DFL);
    }
    ria::tune_allocator();
    let cli = Cli::parse();
    if cli.threads == Some(0) {
        eprintln!("error: --threads must be at least 1");
        return ExitCode::FAILURE;
    }
    // The whole command runs on a thread of the pool (`ria::run_in_pool`), with the
    // main thread's stack size.
    let pool = rayon::ThreadPoolBuilder::new().num_threads(cli.threads.unwrap_or(0)).stack_size(8 << 20);
    if let Err(e) = pool.build_global() {
        eprintln!("error: could not set up {} threads: {e}", cli.threads.unwrap_or(0));
        return ExitCode::FAILURE;
    }
    ria::run_in_pool(|| run(cli.command))
}

fn run(command: Command) -> ExitCode {
    let result = match command {
        Command::Gradcheck { cases, seed, only } => return ria::cli::gradcheck::run(cases, seed, only.as_deref()),
        Command::Generate { out, count, seed, size, force } => ria::cli::generate::run(&out, count, seed, &size, force),
        Command::Train(args) => {
            args.into_config().and_then(|(cfg, resume, epochs)| ria::cli::train::run(cfg, resume, epochs))
        }
        Command::Eval { weights, data, split, split_mode, seed, json, batch_size, beam } => {
            parse_split_mode(&split_mode).and_then(|mode| {
                ria::cli::eval::run(&weights, &data, &split, mode, seed, json.as_deref(), batch_size, beam)
            })
        }
        Command::Explain { weights, data, split, count, out, force, beam, images } => {
            let opts = ria::cli::explain::ExplainOptions {
                weights,
                images,
                data,
                split,
                count,
                out,
                force,
                beam,
                ..Default::default()
            };
            ria::cli::explain::run(&opts).map(|_| ())
        }
        Command::Audit(args) => ria::cli::audit::run(&args),
        Command::Demo { out, count, epochs, seed, force } => ria::cli::demo::run(&out, count, epochs, seed, force),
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
