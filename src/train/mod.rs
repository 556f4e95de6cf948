//! Training: teacher forcing on the paper's loss, with checkpoints that let a run stop at
//! any moment (Ctrl-C saves one) and continue exactly where it was.
//!
//! A run folder holds `config.json` (every setting), `model.safetensors` (the latest
//! weights, loadable by `ria eval` and `ria explain`), `best.safetensors` (the weights with
//! the best validation F1), `state.safetensors` (optimizer, schedule, position, history),
//! `metrics.jsonl` (one line per epoch) and `curves.png` (the training curves).

pub mod batch;
pub mod cache;
pub mod check;
mod check_table;
pub mod config;
mod curves;
pub mod demo;
pub mod fingerprint;
pub mod lock;
mod loss;
pub mod parallel;
mod paths;
pub mod run;
mod setup;
pub mod state;

use crate::dist::Collective;
use crate::error::Result;
pub use config::{model_config, TrainConfig};
pub use loss::{batch_loss, batch_reason_targets};
pub use paths::RunPaths;
use run::Run;
use std::io::{IsTerminal, Write};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::Instant;

/// How a run ended.
#[derive(Clone, Debug, PartialEq)]
pub enum Outcome {
    Finished,
    /// `--resume` of a run that had already trained its `epochs`: nothing was done.
    AlreadyFinished {
        epochs: usize,
    },
    /// Stopped on request after saving a checkpoint.
    Interrupted {
        epoch: usize,
        batch: usize,
    },
}

/// Trains (or, with `resume`, continues: `cfg` is then the run's own, see
/// `TrainConfig::of_run`) the run `cfg.out` describes. `stop` is checked after every
/// step: when set, a checkpoint is written and the run returns.
pub fn train(cfg: TrainConfig, resume: bool, stop: &AtomicBool, log: &mut dyn Write) -> Result<Outcome> {
    train_on(cfg, resume, stop, log, crate::dist::single())
}

/// `train` as one of `dist`'s ranks: every rank runs this with the same settings; rank 0
/// shows the progress and writes the run folder (src/dist/mod.rs has the scheme).
pub fn train_on(
    cfg: TrainConfig,
    resume: bool,
    stop: &AtomicBool,
    log: &mut dyn Write,
    dist: Arc<dyn Collective>,
) -> Result<Outcome> {
    let mut run = Run::set_up_on(cfg, resume, log, dist.clone())?;
    if resume && run.progress.epoch >= run.cfg.epochs {
        // A stop between the finished state's write and model.safetensors' (the copy,
        // then its familiarity stamp) leaves an older copy beside a finished state.
        if dist.rank() == 0 && !run.model_file_is_final() {
            let path = run.paths.model();
            writeln!(log, "{}: not the finished run's weights and statistics (the run stopped between its last two writes): written again", path.display()).ok();
            run.stamp_familiarity(log)?;
        }
        return Ok(Outcome::AlreadyFinished { epochs: run.progress.epoch });
    }
    if dist.size() > 1 {
        writeln!(log, "data-parallel: {}, each batch of {} shared out", dist.describe(), run.cfg.batch_size).ok();
    }
    while run.progress.epoch < run.cfg.epochs {
        let order = run.epoch_order();
        let started = Instant::now();
        let display = EpochDisplay::new(&run);
        let (batches, size) = (run.batches_per_epoch(), run.cfg.batch_size);
        let mut images = 0;
        while run.progress.batch < batches {
            let idx = &order[run.progress.batch * size..((run.progress.batch + 1) * size).min(order.len())];
            let (loss, stopping) = run.step(idx, stop.load(Ordering::SeqCst))?;
            images += idx.len();
            display.step(&run, loss, images as f64 / started.elapsed().as_secs_f64().max(1e-9), log);
            if stopping {
                display.abandon();
                run.checkpoint()?;
                let (epoch, batch) = (run.progress.epoch, run.progress.batch);
                let dir = run.paths.dir.display();
                writeln!(
                    log,
                    "interrupted: checkpoint saved at epoch {} batch {batch}; continue with --resume {dir}",
                    epoch + 1
                )
                .ok();
                return Ok(Outcome::Interrupted { epoch, batch });
            }
            let every = run.cfg.checkpoint_every;
            if every > 0 && run.progress.step.is_multiple_of(every as u64) && run.progress.batch < batches {
                run.checkpoint()?;
            }
        }
        display.finish();
        let val = run.validate()?;
        let m = run.end_epoch(&val, started.elapsed().as_secs_f64(), images)?;
        writeln!(
            log,
            "epoch {}/{}: train loss {:.4}, val loss {:.4}, val F1 {:.3}, val BLEU-4 {:.3}, lr {:.2e}, {:.0} s",
            m.epoch, run.cfg.epochs, m.train_loss, m.val_loss, m.val_f1, m.val_bleu4, m.lr, m.seconds
        )
        .ok();
        for t in &m.ranks {
            let share = 100.0 * t.communication_seconds / (t.compute_seconds + t.communication_seconds).max(1e-9);
            writeln!(
                log,
                "  rank {}: compute {:.1} s, communication {:.1} s ({share:.1} %)",
                t.rank, t.compute_seconds, t.communication_seconds
            )
            .ok();
        }
        // Every rank must take the same decision: the stop flags are summed.
        let mut flag = [stop.load(Ordering::SeqCst) as u8 as f32];
        dist.all_reduce_f32(&mut flag)?;
        if flag[0] > 0.0 {
            return Ok(Outcome::Interrupted { epoch: run.progress.epoch, batch: 0 });
        }
    }
    if dist.rank() == 0 {
        run.stamp_familiarity(log)?;
    }
    Ok(Outcome::Finished)
}

/// An epoch's progress: a bar on a terminal, otherwise a log line every 20 batches.
struct EpochDisplay {
    bar: Option<indicatif::ProgressBar>,
}

impl EpochDisplay {
    fn new(run: &Run) -> Self {
        let bar = (run.dist.rank() == 0 && std::io::stderr().is_terminal()).then(|| {
            let b = indicatif::ProgressBar::new(run.batches_per_epoch() as u64);
            b.set_style(
                indicatif::ProgressStyle::with_template("epoch {prefix} [{bar:30}] {pos}/{len} {msg} eta {eta}")
                    .expect("a valid template")
                    .progress_chars("=> "),
            );
            b.set_prefix(format!("{}/{}", run.progress.epoch + 1, run.cfg.epochs));
            b.set_position(run.progress.batch as u64);
            b
        });
        EpochDisplay { bar }
    }
    fn step(&self, run: &Run, loss: f64, rate: f64, log: &mut dyn Write) {
        let (batch, batches) = (run.progress.batch, run.batches_per_epoch());
        match &self.bar {
            Some(b) => {
                b.set_position(batch as u64);
                b.set_message(format!("loss {loss:.4} {rate:.1} img/s"));
            }
            None if batch.is_multiple_of(20) || batch == batches => {
                let (epoch, epochs) = (run.progress.epoch + 1, run.cfg.epochs);
                writeln!(log, "epoch {epoch}/{epochs} batch {batch}/{batches} loss {loss:.4} {rate:.1} img/s").ok();
            }
            None => {}
        }
    }
    fn abandon(&self) {
        if let Some(b) = &self.bar {
            b.abandon();
        }
    }
    fn finish(self) {
        if let Some(b) = self.bar {
            b.finish_and_clear();
        }
    }
}
