//! `ria train`: settings from the defaults, then an optional JSON file, then flags,
//! merged in one place (`TrainConfig::merge`); or `--resume RUN` with the run's own.

use crate::dist::threads;
use crate::error::{Error, Result};
use crate::train::config::TrainConfig;
use crate::train::{train, train_on, Outcome};
use std::io::Write;
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;

/// Train a model (teacher forcing, checkpoints every epoch and on Ctrl-C). Flags
/// override the config file, which overrides the defaults (the authors' settings); the
/// settings' flags are `TrainConfig`'s own (`--batch-size` is `batch_size`).
#[derive(clap::Args, Debug)]
struct TrainFlags {
    /// A JSON file with any of the settings below (snake_case names).
    #[arg(long)]
    config: Option<PathBuf>,
    /// Continue the run in this folder where it stopped, with its own settings (with
    /// --epochs: to that many).
    #[arg(long)]
    resume: Option<PathBuf>,
    /// Frame size HEIGHTxWIDTH in pixels, frames resized to it [default: 180x320].
    #[arg(long, value_parser = super::parse_size)]
    size: Option<(usize, usize)>,
    /// Train as N data-parallel ranks simulated on threads of this process: the same
    /// model `mpirun -n N` trains (a check of a cluster run, or of the scheme).
    #[arg(long, value_parser = super::positive)]
    simulate_ranks: Option<usize>,
    #[command(flatten)]
    settings: TrainConfig,
}

/// `ria train`'s flags, and which settings the command line gave (clap's value
/// sources): only those override the config file, even where one equals its default.
#[derive(Debug)]
pub struct TrainArgs {
    pub config: Option<PathBuf>,
    pub resume: Option<PathBuf>,
    pub size: Option<(usize, usize)>,
    pub simulate_ranks: Option<usize>,
    /// The settings as parsed: the defaults where no flag was given.
    pub settings: TrainConfig,
    /// The settings given on the command line, by name (`batch_size`, `image_h`, …).
    pub given: Vec<String>,
}

impl clap::FromArgMatches for TrainArgs {
    fn from_arg_matches(m: &clap::ArgMatches) -> std::result::Result<Self, clap::Error> {
        let flags = TrainFlags::from_arg_matches(m)?;
        let on_command_line = |id: &str| m.value_source(id) == Some(clap::parser::ValueSource::CommandLine);
        // The flags' ids (clap also lists the argument groups, named after the structs).
        let settings = serde_json::to_value(&flags.settings).unwrap_or_default();
        let is_flag = |id: &str| NOT_SETTINGS.contains(&id) || settings.get(id).is_some();
        let mut given: Vec<String> =
            m.ids().map(|id| id.as_str()).filter(|id| is_flag(id) && on_command_line(id)).map(String::from).collect();
        if flags.size.is_some() {
            given.extend(["image_h".into(), "image_w".into()]);
        }
        let mut settings = flags.settings;
        if let Some((h, w)) = flags.size {
            (settings.image_h, settings.image_w) = (h, w);
        }
        let TrainFlags { config, resume, size, simulate_ranks, .. } = flags;
        Ok(TrainArgs { config, resume, size, simulate_ranks, settings, given })
    }
    fn update_from_arg_matches(&mut self, m: &clap::ArgMatches) -> std::result::Result<(), clap::Error> {
        *self = Self::from_arg_matches(m)?;
        Ok(())
    }
}

impl clap::Args for TrainArgs {
    fn augment_args(cmd: clap::Command) -> clap::Command {
        TrainFlags::augment_args(cmd)
    }
    fn augment_args_for_update(cmd: clap::Command) -> clap::Command {
        TrainFlags::augment_args_for_update(cmd)
    }
}

/// The settings' names that are flags of their own, not settings.
const NOT_SETTINGS: [&str; 4] = ["config", "resume", "size", "simulate_ranks"];

impl TrainArgs {
    /// Simulated ranks are threads of their own whose kernels hand work to the pool (and
    /// broadcast to every pool thread, kernels/src/matmul.rs): the command must not hold
    /// one of the pool's threads while it waits for them.
    pub fn runs_outside_the_pool(&self) -> bool {
        self.simulate_ranks.is_some_and(|n| n > 1)
    }

    /// The settings given on the command line, as a JSON object by their names.
    fn given_settings(&self) -> Result<serde_json::Map<String, serde_json::Value>> {
        let all = serde_json::to_value(&self.settings).map_err(|e| Error::new(format!("the flags: {e}")))?;
        let all = all.as_object().cloned().unwrap_or_default();
        Ok(all.into_iter().filter(|(name, _)| self.given.iter().any(|g| g == name)).collect())
    }

    /// The run's settings: defaults ← `--config` file ← flags.
    pub fn config(&self) -> Result<TrainConfig> {
        TrainConfig::merge(self.config.as_deref(), serde_json::Value::Object(self.given_settings()?))
    }

    /// The settings of the run `--resume` continues: its own, with `--epochs` when
    /// given. Any other setting or `--config` cannot apply to a run under way, and is
    /// refused by name.
    pub fn resumed(&self, dir: &std::path::Path) -> Result<TrainConfig> {
        let mut refused: Vec<String> = self
            .given
            .iter()
            .filter(|g| !NOT_SETTINGS.contains(&g.as_str()) && g.as_str() != "epochs" && g.as_str() != "image_w")
            .map(|g| if g == "image_h" { "--size".to_string() } else { format!("--{}", g.replace('_', "-")) })
            .collect();
        if self.config.is_some() {
            refused.insert(0, "--config".into());
        }
        if let Some(first) = refused.first() {
            return Err(Error::new(format!(
                "{first}: --resume continues {} with its own settings (config.json); only --epochs may change",
                dir.display()
            )));
        }
        let mut saved = TrainConfig::of_run(dir)?;
        if self.given.iter().any(|g| g == "epochs") {
            saved.epochs = self.settings.epochs;
        }
        Ok(saved)
    }
}

/// Ctrl-C (SIGINT) and SIGTERM set this flag; the training loop saves and returns.
pub fn stop_flag() -> Arc<AtomicBool> {
    let flag = Arc::new(AtomicBool::new(false));
    let f = flag.clone();
    // A second handler cannot be installed; a process trains once, so ignore that case.
    let _ = ctrlc::set_handler(move || f.store(true, Ordering::SeqCst));
    flag
}

/// Trains with the flags' settings, or continues the run `--resume` names (its own
/// settings, `--epochs` raising its epoch count when given); under mpirun as this
/// process's rank, which `mpi` starts.
pub fn run(args: &TrainArgs, mpi: Option<super::MpiStart>) -> Result<()> {
    let stop = stop_flag();
    let (cfg, resuming) = match &args.resume {
        Some(dir) => (args.resumed(dir)?, true),
        None => (args.config()?, false),
    };
    let out = cfg.out.clone();
    if !resuming && out == TrainConfig::default().out && !args.given.iter().any(|g| g == "out") {
        eprintln!("run folder: {} (the default; --out DIR names another)", out.display());
    }
    let outcome = match (args.simulate_ranks, super::mpi_processes(mpi)?) {
        (Some(_), Some(n)) => {
            return Err(Error::new(format!("--simulate-ranks under mpirun ({n} processes): use one or the other")))
        }
        (Some(n), None) if n > 1 => threads::first_failure(threads::run(n, |dist| {
            let (mut quiet, mut loud) = (std::io::sink(), std::io::stderr());
            let log: &mut dyn Write = if dist.rank() == 0 { &mut loud } else { &mut quiet };
            train_on(cfg.clone(), resuming, &stop, log, dist)
        }))?,
        (_, None) => train(cfg, resuming, &stop, &mut std::io::stderr())?,
        (None, Some(_)) => train_mpi(cfg, resuming, &stop, mpi)?,
    };
    match outcome {
        Outcome::Finished => {
            println!("trained: {}", out.join("model.safetensors").display());
            Ok(())
        }
        Outcome::AlreadyFinished { epochs } => {
            let noun = if epochs == 1 { "epoch" } else { "epochs" };
            println!(
                "{} has finished its {epochs} {noun}: nothing to train. To train it further: ria train --resume {} --epochs N (N > {epochs})",
                out.display(),
                out.display()
            );
            Ok(())
        }
        Outcome::Interrupted { .. } => {
            Err(Error::new(format!("interrupted; continue with: ria train --resume {}", out.display())))
        }
    }
}

/// Trains as this process's MPI rank; rank 0 logs. An error on one rank aborts the job
/// with its message (the others may be waiting in a collective): at once on rank 0,
/// after 3 s on the others, so that a refused run's rank 0 has undone its folder first.
fn train_mpi(cfg: TrainConfig, resuming: bool, stop: &AtomicBool, mpi: Option<super::MpiStart>) -> Result<Outcome> {
    let dist = super::mpi_collective(mpi)?;
    let (mut quiet, mut loud) = (std::io::sink(), std::io::stderr());
    let log: &mut dyn Write = if dist.rank() == 0 { &mut loud } else { &mut quiet };
    let out = train_on(cfg, resuming, stop, log, dist.clone());
    if let Err(e) = &out {
        // Rank 0 ends the job itself once it has put the run folder back as it was (a
        // refused set-up removes what it made); another rank first gives it the time to,
        // and ends the job only if rank 0 did not (it may wait in a collective).
        if dist.rank() != 0 {
            std::thread::sleep(std::time::Duration::from_secs(3));
        }
        dist.abort(&format!("rank {}: {e}", dist.rank()));
    }
    out
}
