//! Training: teacher forcing on the paper's loss, with checkpoints that let a run stop at
//! any moment (Ctrl-C saves one) and continue exactly where it was.
//!
//! A run folder holds `config.json` (every setting), `model.safetensors` (the latest
//! weights, loadable by `ria eval` and `ria explain`), `best.safetensors` (the weights with
//! the best validation F1), `state.safetensors` (optimizer, schedule, position, history),
//! `metrics.jsonl` (one line per epoch) and `curves.png` (the training curves).

pub mod cache;
pub mod config;
pub mod state;

use crate::data::bddoia::{load_splits, LoadOptions as DataOptions, MissingImages, Sample};
use crate::data::loader::{load_images, load_masks, supervision_targets, teacher_forcing};
use crate::data::masks::{batch_targets, ReasonMasks};
use crate::data::reasons::Vocabulary;
use crate::error::{Error, Result};
use crate::eval::report::evaluate;
use crate::models::{EncoderConfig, ModelConfig, RiaModel};
use crate::optim::{clip_grad_norm, ReduceOnPlateau};
use crate::params::ParamStore;
use crate::rng::Rng;
use crate::tape::{Tape, Var};
use crate::tensor::Tensor;
use crate::weights::{self, LoadOptions};
use config::{ScheduleKind, TrainConfig};
use state::{load_state, save_state, EpochMetrics, OptimizerState, Progress};
use std::io::{IsTerminal, Write};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Instant;

/// How a run ended.
#[derive(Clone, Debug, PartialEq)]
pub enum Outcome {
    Finished,
    /// Stopped on request after saving a checkpoint.
    Interrupted {
        epoch: usize,
        batch: usize,
    },
}

pub struct RunPaths {
    pub dir: PathBuf,
}

impl RunPaths {
    pub fn config(&self) -> PathBuf {
        self.dir.join("config.json")
    }
    pub fn model(&self) -> PathBuf {
        self.dir.join("model.safetensors")
    }
    pub fn best(&self) -> PathBuf {
        self.dir.join("best.safetensors")
    }
    pub fn state(&self) -> PathBuf {
        self.dir.join("state.safetensors")
    }
    pub fn metrics(&self) -> PathBuf {
        self.dir.join("metrics.jsonl")
    }
    pub fn curves(&self) -> PathBuf {
        self.dir.join("curves.png")
    }
    pub fn cache(&self) -> PathBuf {
        self.dir.join("cache")
    }
}

/// The model a training configuration describes.
pub fn model_config(cfg: &TrainConfig) -> Result<ModelConfig> {
    Ok(ModelConfig {
        encoder: EncoderConfig::from_arch_with_stride(&cfg.arch, cfg.width, cfg.depth, cfg.feature_stride)?,
        hidden: cfg.hidden,
        embed: cfg.embed,
        gate: cfg.gate,
        init_state: cfg.init_state,
        tokens: Vocabulary::new(cfg.reasons).tokens,
        image_h: cfg.image_h,
        image_w: cfg.image_w,
    })
}

/// The loss of one batch on a recording tape: eq. 4 averaged over the batch (padding
/// left out unless asked), plus the attention penalty and the attention supervision
/// when their λ > 0. `reason_targets` [B, R, S]: the batch's pooled reason masks
/// (masks.rs), needed with supervision only.
fn batch_loss(
    tape: &mut Tape<'_, f32>,
    model: &RiaModel,
    regions: Var,
    samples: &[&Sample],
    vocab: &Vocabulary,
    cfg: &TrainConfig,
    reason_targets: Option<&Tensor<f32>>,
) -> Var {
    let (inputs, targets) = teacher_forcing(samples, vocab);
    let steps = model.decoder.teacher_forcing(tape, regions, &inputs);
    let ignore = if cfg.include_padding { -1 } else { vocab.null() as i64 };
    let mut loss = model.decoder.loss(tape, &steps, &targets, ignore);
    let alphas: Vec<Var> = steps.iter().map(|s| s.alpha).collect();
    if cfg.attention_reg > 0.0 {
        let penalty = tape.attention_penalty(&alphas, cfg.attention_reg);
        loss = tape.add(loss, penalty);
    }
    if let (true, Some(reason_targets)) = (cfg.attention_supervision > 0.0, reason_targets) {
        let beta = supervision_targets(samples, vocab, reason_targets);
        let supervision = tape.attention_supervision(&alphas, beta, cfg.attention_supervision);
        loss = tape.add(loss, supervision);
    }
    loss
}

/// The pooled reason masks [B, R, S] of a batch, when attention is supervised.
fn batch_reason_targets(samples: &[&Sample], model: &RiaModel, vocab: &Vocabulary) -> Result<Tensor<f32>> {
    let masks = load_masks(samples)?;
    let refs: Vec<Option<&ReasonMasks>> = masks.iter().map(Option::as_ref).collect();
    Ok(batch_targets(&refs, vocab.set, vocab.reason_count(), model.cfg.feature_size()))
}

/// The order of the training frames in an epoch: a seeded shuffle, the same on resume.
fn epoch_order(len: usize, seed: u64, epoch: usize) -> Vec<usize> {
    let mut order: Vec<usize> = (0..len).collect();
    Rng::new(seed ^ (epoch as u64 + 1).wrapping_mul(0x2545_F491_4F6C_DD1D)).shuffle(&mut order);
    order
}

/// Trains (or, with `resume`, continues: `cfg` is then the run's own, see `TrainConfig::of_run`)
/// the run `cfg.out` describes. `stop` is checked
/// after every step: when set, a checkpoint is written and the run returns.
pub fn train(cfg: TrainConfig, resume: bool, stop: &AtomicBool, log: &mut dyn Write) -> Result<Outcome> {
    let paths = RunPaths { dir: cfg.out.clone() };
    // Everything is checked (settings, folder, data) before anything is written.
    if !resume {
        cfg.validate()?;
        check_run_folder(&paths.dir, cfg.force)?;
    }
    let vocab = Vocabulary::new(cfg.reasons);
    let data_opts = DataOptions {
        set: cfg.reasons,
        missing_images: if cfg.strict_images { MissingImages::Fail } else { MissingImages::Skip },
        require_reason: false,
    };
    let splits = load_splits(&cfg.data, cfg.split, cfg.seed, &data_opts)?;
    let mut train_set = splits.train.samples;
    if let Some(m) = cfg.max_train {
        train_set.truncate(m.max(1));
    }
    let mut val_set = splits.val.samples;
    if let Some(m) = cfg.max_val {
        val_set.truncate(m.max(1));
    }
    if cfg.attention_supervision > 0.0 && !train_set.iter().any(|s| s.mask.is_some()) {
        return Err(Error::new(format!(
            "--attention-supervision needs reason masks, and none of the {} training frames has one ({}/masks/<stem>.png, see docs/usage.md)",
            train_set.len(),
            cfg.data.display()
        )));
    }
    if !resume {
        prepare_run_folder(&paths.dir)?;
        crate::io::write_atomic(
            &paths.config(),
            serde_json::to_string_pretty(&cfg).expect("config serializes").as_bytes(),
        )?;
    }
    writeln!(
        log,
        "data: {} training, {} validation frames from {} ({:?})",
        train_set.len(),
        val_set.len(),
        cfg.data.display(),
        splits.train.stats
    )
    .ok();

    let mut store = ParamStore::<f32>::new();
    let model = RiaModel::new(&mut store, model_config(&cfg)?, &mut Rng::new(cfg.seed));
    let mut optimizer = OptimizerState::new(cfg.optimizer, cfg.lr, cfg.momentum, cfg.weight_decay);
    let mut progress = Progress {
        epoch: 0,
        batch: 0,
        step: 0,
        lr: cfg.lr,
        plateau: None,
        epoch_loss_sum: 0.0,
        epoch_batches: 0,
        best_val_f1: -1.0,
        history: Vec::new(),
    };
    if cfg.schedule == ScheduleKind::Plateau {
        progress.plateau =
            Some(ReduceOnPlateau { factor: cfg.gamma, patience: cfg.patience, ..ReduceOnPlateau::new() });
    }
    // A run killed before its first checkpoint resumes from the beginning.
    let checkpoint = resume && paths.state().exists();
    if checkpoint {
        progress = load_state(&paths.state(), &mut optimizer, &mut store)?;
        writeln!(log, "resuming at epoch {} batch {} (step {})", progress.epoch + 1, progress.batch, progress.step)
            .ok();
    } else if resume {
        writeln!(log, "no checkpoint in {} yet: starting the run from the beginning", paths.dir.display()).ok();
    }
    if let (false, Some(init)) = (checkpoint, &cfg.weights) {
        let report = weights::load(&mut store, init, &LoadOptions { encoder_only: false })
            .or_else(|_| weights::load(&mut store, init, &LoadOptions { encoder_only: true }))?;
        writeln!(
            log,
            "initial weights: {} tensors from {}{}",
            report.loaded,
            init.display(),
            if report.backbone { " (a backbone, as the encoder)" } else { "" }
        )
        .ok();
    }
    if cfg.freeze_encoder {
        store.set_requires_grad("encoder.", false);
    }
    optimizer.optimizer().set_lr(progress.lr);
    let cache = if cfg.freeze_encoder {
        let targets = (cfg.attention_supervision > 0.0).then_some(&vocab);
        Some(cache::FeatureCache::build(&paths.cache(), &model, &mut store, &train_set, cfg.batch_size, targets, log)?)
    } else {
        None
    };

    let batches_per_epoch = train_set.len().div_ceil(cfg.batch_size);
    let interactive = std::io::stderr().is_terminal();
    while progress.epoch < cfg.epochs {
        let epoch = progress.epoch;
        let order = match &cache {
            Some(c) => c.epoch_order(cfg.seed, epoch),
            None => epoch_order(train_set.len(), cfg.seed, epoch),
        };
        let started = Instant::now();
        let bar = interactive.then(|| {
            let b = indicatif::ProgressBar::new(batches_per_epoch as u64);
            b.set_style(
                indicatif::ProgressStyle::with_template("epoch {prefix} [{bar:30}] {pos}/{len} {msg} eta {eta}")
                    .expect("template")
                    .progress_chars("=> "),
            );
            b.set_prefix(format!("{}/{}", epoch + 1, cfg.epochs));
            b.set_position(progress.batch as u64);
            b
        });
        let mut images_done = 0usize;
        while progress.batch < batches_per_epoch {
            let idx = &order[progress.batch * cfg.batch_size..((progress.batch + 1) * cfg.batch_size).min(order.len())];
            let samples: Vec<&Sample> = idx.iter().map(|&i| &train_set[i]).collect();
            store.zero_grads();
            let loss_value = {
                let mut tape = Tape::new(&mut store);
                let (regions, reason_targets) = match &cache {
                    Some(c) => {
                        let (x, targets) = c.features(idx)?;
                        (tape.input(x), targets)
                    }
                    None => {
                        let images = load_images(&samples, cfg.image_h, cfg.image_w)?;
                        let targets = (cfg.attention_supervision > 0.0)
                            .then(|| batch_reason_targets(&samples, &model, &vocab))
                            .transpose()?;
                        let x = tape.input(images);
                        (model.encoder.features(&mut tape, x, !cfg.freeze_encoder), targets)
                    }
                };
                let loss = batch_loss(&mut tape, &model, regions, &samples, &vocab, &cfg, reason_targets.as_ref());
                let value = tape.data(loss)[0] as f64;
                if !value.is_finite() {
                    return Err(Error::new(format!(
                        "the loss became {value} at epoch {} batch {} (step {}): stopped; {} holds the last good checkpoint",
                        epoch + 1,
                        progress.batch,
                        progress.step + 1,
                        paths.model().display()
                    )));
                }
                tape.backward(loss);
                value
            };
            if cfg.clip > 0.0 {
                clip_grad_norm(&mut store, cfg.clip);
            }
            optimizer.optimizer().step(&mut store);
            progress.step += 1;
            progress.batch += 1;
            progress.epoch_loss_sum += loss_value;
            progress.epoch_batches += 1;
            images_done += samples.len();
            let rate = images_done as f64 / started.elapsed().as_secs_f64().max(1e-9);
            match &bar {
                Some(b) => {
                    b.set_position(progress.batch as u64);
                    b.set_message(format!("loss {loss_value:.4} {rate:.1} img/s"));
                }
                None => {
                    if progress.batch.is_multiple_of(20) || progress.batch == batches_per_epoch {
                        writeln!(
                            log,
                            "epoch {}/{} batch {}/{} loss {loss_value:.4} {rate:.1} img/s",
                            epoch + 1,
                            cfg.epochs,
                            progress.batch,
                            batches_per_epoch
                        )
                        .ok();
                    }
                }
            }
            if stop.load(Ordering::SeqCst) {
                if let Some(b) = &bar {
                    b.abandon();
                }
                model.save(&store, &paths.model())?;
                save_state(&paths.state(), &progress, &optimizer, &store)?;
                writeln!(
                    log,
                    "interrupted: checkpoint saved at epoch {} batch {}; continue with --resume {}",
                    epoch + 1,
                    progress.batch,
                    paths.dir.display()
                )
                .ok();
                return Ok(Outcome::Interrupted { epoch, batch: progress.batch });
            }
        }
        if let Some(b) = bar {
            b.finish_and_clear();
        }
        // Validation: the loss under teacher forcing, and what greedy decoding writes.
        let val_loss = validation_loss(&model, &mut store, &val_set, &vocab, &cfg)?;
        let report = evaluate(&model, &mut store, &val_set, &vocab, cfg.batch_size.max(16), 1)?;
        let metrics = EpochMetrics {
            epoch: epoch + 1,
            train_loss: progress.epoch_loss_sum / progress.epoch_batches.max(1) as f64,
            val_loss,
            val_f1: report.reasons.f1,
            val_bleu4: report.bleu4,
            lr: progress.lr,
            seconds: started.elapsed().as_secs_f64(),
            images_per_second: images_done as f64 / started.elapsed().as_secs_f64().max(1e-9),
        };
        writeln!(
            log,
            "epoch {}/{}: train loss {:.4}, val loss {:.4}, val F1 {:.3}, val BLEU-4 {:.3}, lr {:.2e}, {:.0} s",
            metrics.epoch,
            cfg.epochs,
            metrics.train_loss,
            metrics.val_loss,
            metrics.val_f1,
            metrics.val_bleu4,
            metrics.lr,
            metrics.seconds
        )
        .ok();
        progress.history.push(metrics.clone());
        let lines: Vec<String> =
            progress.history.iter().map(|m| serde_json::to_string(m).expect("metrics serialize")).collect();
        crate::io::write_atomic(&paths.metrics(), (lines.join("\n") + "\n").as_bytes())?;
        // The schedule sets the next epoch's rate.
        progress.lr = match cfg.schedule {
            ScheduleKind::None => progress.lr,
            ScheduleKind::Step => {
                crate::optim::StepLr { base_lr: cfg.lr, step_size: cfg.step_size.max(1), gamma: cfg.gamma }
                    .lr_at(epoch + 1)
            }
            ScheduleKind::Plateau => progress.plateau.as_mut().expect("plateau state").step(val_loss, progress.lr),
        };
        optimizer.optimizer().set_lr(progress.lr);
        progress.epoch += 1;
        progress.batch = 0;
        progress.epoch_loss_sum = 0.0;
        progress.epoch_batches = 0;
        if metrics.val_f1 > progress.best_val_f1 {
            progress.best_val_f1 = metrics.val_f1;
            model.save(&store, &paths.best())?;
        }
        save_state(&paths.state(), &progress, &optimizer, &store)?;
        model.save(&store, &paths.model())?;
        plot_history(&paths.curves(), &progress.history)?;
        if stop.load(Ordering::SeqCst) {
            return Ok(Outcome::Interrupted { epoch: progress.epoch, batch: 0 });
        }
    }
    Ok(Outcome::Finished)
}

fn validation_loss(
    model: &RiaModel,
    store: &mut ParamStore<f32>,
    samples: &[Sample],
    vocab: &Vocabulary,
    cfg: &TrainConfig,
) -> Result<f64> {
    let (mut sum, mut n) = (0.0, 0);
    for chunk in samples.chunks(cfg.batch_size.max(1)) {
        let refs: Vec<&Sample> = chunk.iter().collect();
        let images = load_images(&refs, cfg.image_h, cfg.image_w)?;
        let targets =
            (cfg.attention_supervision > 0.0).then(|| batch_reason_targets(&refs, model, vocab)).transpose()?;
        let mut tape = Tape::inference(store);
        let x = tape.input(images);
        let regions = model.encoder.features(&mut tape, x, false);
        let loss = batch_loss(&mut tape, model, regions, &refs, vocab, cfg, targets.as_ref());
        sum += tape.data(loss)[0] as f64 * chunk.len() as f64;
        n += chunk.len();
    }
    Ok(sum / n.max(1) as f64)
}

/// The training curves (the paper's Figure 4): losses on one axis, validation scores on
/// another, since they live on different scales.
fn plot_history(path: &Path, history: &[EpochMetrics]) -> Result<()> {
    use crate::draw::plot::{plot_panels, save_png, Panel, Series};
    let series = |name: &str, color, value: fn(&EpochMetrics) -> f64| Series {
        name: name.to_string(),
        color,
        points: history.iter().map(|m| (m.epoch as f64, value(m))).collect(),
    };
    let panels = [
        Panel {
            title: "loss per epoch (training objective)".into(),
            series: vec![
                series("train loss", [0.1, 0.3, 0.8], |m| m.train_loss),
                series("val loss", [0.9, 0.4, 0.1], |m| m.val_loss),
            ],
            y_range: None,
        },
        Panel {
            title: "validation scores (greedy decoding)".into(),
            series: vec![
                series("val F1", [0.1, 0.6, 0.2], |m| m.val_f1),
                series("val BLEU-4", [0.6, 0.2, 0.7], |m| m.val_bleu4),
            ],
            y_range: Some((0.0, 1.0)),
        },
    ];
    save_png(&plot_panels(&panels, "epoch"), path)
}

/// A new run refuses a folder that holds anything, unless told to overwrite.
fn check_run_folder(dir: &Path, force: bool) -> Result<()> {
    if dir.exists() && !force {
        let non_empty =
            std::fs::read_dir(dir).map_err(|e| Error::new(format!("{}: {e}", dir.display())))?.next().is_some();
        if non_empty {
            return Err(Error::new(format!(
                "{} exists and is not empty: pass --force to overwrite it, or --resume to continue it",
                dir.display()
            )));
        }
    }
    Ok(())
}

/// The run folder, made or (with --force, checked before) cleared of a previous run's
/// history and position.
fn prepare_run_folder(dir: &Path) -> Result<()> {
    for f in ["metrics.jsonl", "state.safetensors"] {
        let _ = std::fs::remove_file(dir.join(f));
    }
    std::fs::create_dir_all(dir).map_err(|e| Error::new(format!("{}: {e}", dir.display())))
}
