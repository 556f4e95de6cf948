//! A training run's parts: everything set up and checked before anything is written
//! (`Run::set_up`), one optimizer step (`Run::train_step`), one validation pass
//! (`Run::validate`) and the end of an epoch (`Run::end_epoch`). `train::train` is the
//! loop over them.

use super::cache::FeatureCache;
use super::config::{ScheduleKind, TrainConfig};
use super::state::{load_state, save_state, EpochMetrics, OptimizerState, Progress};
use super::{batch_loss, batch_reason_targets, model_config, RunPaths};
use crate::data::bddoia::{load_splits, LoadOptions, MissingImages, Sample};
use crate::data::loader::load_images;
use crate::data::reasons::Vocabulary;
use crate::describe::DescribeOptions;
use crate::error::{Error, Result};
use crate::eval::report::{predict, report, EvalReport};
use crate::models::RiaModel;
use crate::optim::{clip_grad_norm, ReduceOnPlateau, StepLr};
use crate::params::ParamStore;
use crate::rng::Rng;
use crate::tape::Tape;
use crate::weights::{self, LoadOptions as WeightOptions};
use std::io::Write;
use std::path::Path;

/// Everything a run holds between steps.
pub struct Run {
    pub cfg: TrainConfig,
    pub paths: RunPaths,
    pub vocab: Vocabulary,
    pub train_set: Vec<Sample>,
    pub val_set: Vec<Sample>,
    pub store: ParamStore<f32>,
    pub model: RiaModel,
    pub optimizer: OptimizerState,
    pub progress: Progress,
    /// With a frozen encoder, the training frames' features.
    pub cache: Option<FeatureCache>,
    /// The validation frames' regions, with a frozen encoder.
    pub val_cache: Option<FeatureCache>,
}

/// What one validation pass measured.
pub struct Validation {
    /// The training objective, teacher-forced, averaged over the frames.
    pub loss: f64,
    /// Greedy decoding: F1, BLEU-4 and the rest.
    pub report: EvalReport,
}

impl Run {
    /// Checks the settings, the folder and the data, and only then writes the run's
    /// `config.json`; builds the model (or restores the checkpoint to resume) and, with
    /// a frozen encoder, the feature cache.
    pub fn set_up(cfg: TrainConfig, resume: bool, log: &mut dyn Write) -> Result<Run> {
        let paths = RunPaths { dir: cfg.out.clone() };
        if !resume {
            cfg.validate()?;
            check_run_folder(&paths.dir, cfg.force)?;
        }
        let (train_set, val_set) = load_data(&cfg, log)?;
        if !resume {
            prepare_run_folder(&paths.dir)?;
            crate::io::write_json(&paths.config(), &cfg)?;
        }
        let mut store = ParamStore::<f32>::new();
        let model = RiaModel::new(&mut store, model_config(&cfg)?, &mut Rng::new(cfg.seed));
        let mut optimizer = OptimizerState::new(cfg.optimizer, cfg.lr, cfg.momentum, cfg.weight_decay);
        let mut progress = Progress::start(cfg.lr);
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
            load_initial_weights(&mut store, init, log)?;
        }
        if cfg.freeze_encoder {
            store.set_requires_grad("encoder.", false);
        }
        optimizer.optimizer().set_lr(progress.lr);
        let vocab = Vocabulary::new(cfg.reasons);
        let (cache, val_cache) = match cfg.freeze_encoder {
            true => {
                let targets = (cfg.attention_supervision > 0.0).then_some(&vocab);
                let (dir, batch) = (paths.cache(), cfg.batch_size);
                let train = FeatureCache::build(&dir, "train", &model, &mut store, &train_set, batch, targets, log)?;
                let val = FeatureCache::build(&dir, "val", &model, &mut store, &val_set, batch, targets, log)?;
                (Some(train), Some(val))
            }
            false => (None, None),
        };
        Ok(Run { cfg, paths, vocab, train_set, val_set, store, model, optimizer, progress, cache, val_cache })
    }

    pub fn batches_per_epoch(&self) -> usize {
        self.train_set.len().div_ceil(self.cfg.batch_size)
    }

    /// The order of the training frames in the current epoch: a seeded shuffle, the same
    /// on resume (the cache's shards shuffled, then the frames within each).
    pub fn epoch_order(&self) -> Vec<usize> {
        let epoch = self.progress.epoch;
        match &self.cache {
            Some(c) => c.epoch_order(self.cfg.seed, epoch),
            None => {
                let mut order: Vec<usize> = (0..self.train_set.len()).collect();
                Rng::new(self.cfg.seed ^ (epoch as u64 + 1).wrapping_mul(0x2545_F491_4F6C_DD1D)).shuffle(&mut order);
                order
            }
        }
    }

    /// One optimizer step on the frames `idx` of the training set: the loss on a
    /// recording tape, backward, clipping, the update. Returns the batch's loss.
    pub fn train_step(&mut self, idx: &[usize]) -> Result<f64> {
        let samples: Vec<&Sample> = idx.iter().map(|&i| &self.train_set[i]).collect();
        let (cfg, model, vocab) = (&self.cfg, &self.model, &self.vocab);
        self.store.zero_grads();
        let value = {
            let mut tape = Tape::new(&mut self.store);
            let (features, reason_targets) = match &self.cache {
                Some(c) => {
                    let (x, targets) = c.features(idx)?;
                    (tape.input(x), targets)
                }
                None => {
                    let images = load_images(&samples, cfg.image_h, cfg.image_w)?;
                    let supervised = cfg.attention_supervision > 0.0;
                    let targets = supervised.then(|| batch_reason_targets(&samples, model, vocab)).transpose()?;
                    let x = tape.input(images);
                    (model.encoder.features(&mut tape, x, !cfg.freeze_encoder), targets)
                }
            };
            let loss = batch_loss(&mut tape, model, features, &samples, vocab, cfg, reason_targets.as_ref());
            let value = tape.data(loss)[0] as f64;
            if !value.is_finite() {
                let p = &self.progress;
                return Err(Error::new(format!(
                    "the loss became {value} at epoch {} batch {} (step {}): stopped; {} holds the last good checkpoint",
                    p.epoch + 1,
                    p.batch,
                    p.step + 1,
                    self.paths.model().display()
                )));
            }
            tape.backward(loss);
            value
        };
        if self.cfg.clip > 0.0 {
            clip_grad_norm(&mut self.store, self.cfg.clip);
        }
        self.optimizer.optimizer().step(&mut self.store);
        let p = &mut self.progress;
        (p.step, p.batch, p.epoch_loss_sum, p.epoch_batches) =
            (p.step + 1, p.batch + 1, p.epoch_loss_sum + value, p.epoch_batches + 1);
        Ok(value)
    }

    /// One pass over the validation frames: each batch encoded once, then its
    /// teacher-forced loss and its greedy decoding (for F1 and BLEU-4).
    pub fn validate(&mut self) -> Result<Validation> {
        let (cfg, model, vocab) = (&self.cfg, &self.model, &self.vocab);
        let (mut sum, mut predictions) = (0.0, Vec::with_capacity(self.val_set.len()));
        let size = cfg.batch_size.max(1);
        for (k, chunk) in self.val_set.chunks(size).enumerate() {
            let refs: Vec<&Sample> = chunk.iter().collect();
            let supervised = cfg.attention_supervision > 0.0;
            let mut tape = Tape::inference(&mut self.store);
            let (features, targets) = match &self.val_cache {
                Some(c) => {
                    let idx: Vec<usize> = (k * size..k * size + chunk.len()).collect();
                    let (x, targets) = c.features(&idx)?;
                    (tape.input(x), targets)
                }
                None => {
                    let images = load_images(&refs, cfg.image_h, cfg.image_w)?;
                    let targets = supervised.then(|| batch_reason_targets(&refs, model, vocab)).transpose()?;
                    let x = tape.input(images);
                    (model.encoder.features(&mut tape, x, false), targets)
                }
            };
            let loss = batch_loss(&mut tape, model, features, &refs, vocab, cfg, targets.as_ref());
            sum += tape.data(loss)[0] as f64 * chunk.len() as f64;
            let explanations = model.describe_features(&mut tape, features, vocab, &DescribeOptions::default());
            predictions.extend(predict(&refs, vocab, explanations));
        }
        let loss = sum / self.val_set.len().max(1) as f64;
        Ok(Validation { loss, report: report(predictions, &self.val_set, vocab, model.cfg.feature_size(), 1)? })
    }

    /// The end of an epoch: its metrics logged and plotted, the schedule's next rate, the
    /// best weights kept, and a checkpoint.
    pub fn end_epoch(&mut self, val: &Validation, seconds: f64, images: usize) -> Result<EpochMetrics> {
        let p = &mut self.progress;
        let metrics = EpochMetrics {
            epoch: p.epoch + 1,
            train_loss: p.epoch_loss_sum / p.epoch_batches.max(1) as f64,
            val_loss: val.loss,
            val_f1: val.report.reasons.f1,
            val_bleu4: val.report.bleu4,
            lr: p.lr,
            seconds,
            images_per_second: images as f64 / seconds.max(1e-9),
        };
        p.history.push(metrics.clone());
        let lines: Vec<String> =
            p.history.iter().map(|m| serde_json::to_string(m).expect("metrics serialize")).collect();
        crate::io::write_atomic(&self.paths.metrics(), (lines.join("\n") + "\n").as_bytes())?;
        p.lr = next_lr(&self.cfg, p, val.loss);
        self.optimizer.optimizer().set_lr(p.lr);
        (p.epoch, p.batch, p.epoch_loss_sum, p.epoch_batches) = (p.epoch + 1, 0, 0.0, 0);
        if metrics.val_f1 > p.best_val_f1 {
            p.best_val_f1 = metrics.val_f1;
            self.model.save(&self.store, &self.paths.best())?;
        }
        self.checkpoint()?;
        super::plot_history(&self.paths.curves(), &self.progress.history)?;
        Ok(metrics)
    }

    /// The latest weights and the resumable state, each written atomically.
    pub fn checkpoint(&self) -> Result<()> {
        save_state(&self.paths.state(), &self.progress, &self.optimizer, &self.store)?;
        self.model.save(&self.store, &self.paths.model())
    }
}

/// The schedule's rate for the epoch after `p.epoch` (optim/schedule.rs).
fn next_lr(cfg: &TrainConfig, p: &mut Progress, val_loss: f64) -> f64 {
    match cfg.schedule {
        ScheduleKind::None => p.lr,
        ScheduleKind::Step => {
            StepLr { base_lr: cfg.lr, step_size: cfg.step_size.max(1), gamma: cfg.gamma }.lr_at(p.epoch + 1)
        }
        ScheduleKind::Plateau => p.plateau.as_mut().expect("a plateau schedule has its state").step(val_loss, p.lr),
    }
}

/// The training and validation frames, checked against what the settings need.
fn load_data(cfg: &TrainConfig, log: &mut dyn Write) -> Result<(Vec<Sample>, Vec<Sample>)> {
    let opts = LoadOptions {
        set: cfg.reasons,
        missing_images: if cfg.strict_images { MissingImages::Fail } else { MissingImages::Skip },
        require_reason: false,
    };
    let splits = load_splits(&cfg.data, cfg.split, cfg.seed, &opts)?;
    let mut train_set = splits.train.samples;
    train_set.truncate(cfg.max_train.unwrap_or(usize::MAX).max(1));
    let mut val_set = splits.val.samples;
    val_set.truncate(cfg.max_val.unwrap_or(usize::MAX).max(1));
    if cfg.attention_supervision > 0.0 && !train_set.iter().any(|s| s.mask.is_some()) {
        return Err(Error::new(format!(
            "--attention-supervision needs reason masks, and none of the {} training frames has one ({}/masks/<stem>.png, see docs/usage.md)",
            train_set.len(),
            cfg.data.display()
        )));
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
    Ok((train_set, val_set))
}

/// `--weights`: a ria checkpoint, or else a torchvision backbone as the encoder.
fn load_initial_weights(store: &mut ParamStore<f32>, init: &Path, log: &mut dyn Write) -> Result<()> {
    let report = weights::load(store, init, &WeightOptions { encoder_only: false })
        .or_else(|_| weights::load(store, init, &WeightOptions { encoder_only: true }))?;
    let backbone = if report.backbone { " (a backbone, as the encoder)" } else { "" };
    writeln!(log, "initial weights: {} tensors from {}{backbone}", report.loaded, init.display()).ok();
    Ok(())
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
