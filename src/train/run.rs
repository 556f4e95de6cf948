//! A training run's parts: everything set up and checked before anything is written
//! (`Run::set_up`, setup.rs), one optimizer step (`Run::train_step`), one validation pass
//! (`Run::validate`) and the end of an epoch (`Run::end_epoch`). `train::train` is the
//! loop over them.

use super::batch::Batch;
use super::cache::FeatureCache;
use super::config::{ScheduleKind, TrainConfig};
use super::lock::FolderLock;
use super::loss::batch_loss;
use super::parallel::{self, RankTime};
use super::paths::RunPaths;
use super::state::{save_state, EpochMetrics, OptimizerState, Progress};
use crate::data::bddoia::Sample;
use crate::data::reasons::Vocabulary;
use crate::describe::DescribeOptions;
use crate::dist::batchnorm::SyncBatchNorm;
use crate::dist::{gather, reduce_gradients, share, step_totals, Collective, CommTimer};
use crate::error::{Error, Result};
use crate::eval::report::{explanations, predict, report, sentences, EvalReport};
use crate::models::RiaModel;
use crate::optim::{clip_grad_norm, StepLr};
use crate::params::ParamStore;
use crate::pool::BufferPool;
use crate::rng::Rng;
use crate::tape::Tape;
use std::io::Write;
use std::sync::Arc;

/// Everything a run holds between steps.
pub struct Run {
    pub cfg: TrainConfig,
    pub paths: RunPaths,
    pub vocab: Vocabulary,
    pub train_set: Vec<Sample>,
    pub val_set: Vec<Sample>,
    /// With `--pair-twins`: the training frames as the units an epoch shuffles (a frame
    /// and its twin together, every other frame alone).
    pub units: Option<Vec<Vec<usize>>>,
    pub store: ParamStore<f32>,
    pub model: RiaModel,
    pub optimizer: OptimizerState,
    pub progress: Progress,
    /// With a frozen encoder, the training frames' features.
    pub cache: Option<FeatureCache>,
    /// The validation frames' regions, with a frozen encoder.
    pub val_cache: Option<FeatureCache>,
    /// The ranks this run trains on (`dist::Single` in one process; src/dist/mod.rs).
    pub dist: Arc<dyn Collective>,
    /// This rank's time in communication since the epoch began.
    pub comm: CommTimer,
    /// The last step's buffers, for the next step's tape (src/pool.rs), and the
    /// number of frames that step had (a different number needs other lengths).
    pub(super) pool: BufferPool<f32>,
    pub(super) pool_frames: usize,
    /// The run folder, held for the run (rank 0; None on the other ranks).
    pub(super) lock: Option<FolderLock>,
}

/// What one validation pass measured.
pub struct Validation {
    /// The training objective, teacher-forced, averaged over the frames.
    pub loss: f64,
    /// Greedy decoding: F1, BLEU-4 and the rest.
    pub report: EvalReport,
}

impl Run {
    /// From now on every buffer the steps take from their pool is filled with NaN
    /// first: for the test that every op taking one writes all of it (tests/it/pool.rs).
    #[doc(hidden)]
    pub fn poison_pool(&mut self) {
        self.pool = BufferPool::poisoned();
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
                let mut rng = Rng::new(self.cfg.seed ^ (epoch as u64 + 1).wrapping_mul(0x2545_F491_4F6C_DD1D));
                match &self.units {
                    Some(units) => {
                        let mut order: Vec<&Vec<usize>> = units.iter().collect();
                        rng.shuffle(&mut order);
                        order.into_iter().flatten().copied().collect()
                    }
                    None => {
                        let mut order: Vec<usize> = (0..self.train_set.len()).collect();
                        rng.shuffle(&mut order);
                        order
                    }
                }
            }
        }
    }

    /// One optimizer step on the frames `idx` of the training set: the loss on a
    /// recording tape, backward, clipping, the update. Returns the batch's loss.
    pub fn train_step(&mut self, idx: &[usize]) -> Result<f64> {
        self.step(idx, false).map(|(loss, _)| loss)
    }

    /// `train_step` on the global batch `idx`, of which this rank computes its share;
    /// `stop`: this rank was asked to stop. Returns the batch's loss and whether any
    /// rank was asked to stop (all ranks then stop after the same step).
    pub fn step(&mut self, idx: &[usize], stop: bool) -> Result<(f64, bool)> {
        let mine = &idx[share(idx.len(), self.dist.rank(), self.dist.size())];
        self.store.zero_grads();
        let loss = if mine.is_empty() { 0.0 } else { self.local_loss_backward(mine, idx.len())? };
        let (loss, stop) = self.sum_over_ranks(loss, stop)?;
        if !loss.is_finite() {
            return Err(self.diverged(loss));
        }
        if self.cfg.clip > 0.0 {
            clip_grad_norm(&mut self.store, self.cfg.clip);
        }
        self.optimizer.optimizer().step(&mut self.store);
        self.share_batch_statistics()?;
        let p = &mut self.progress;
        (p.step, p.batch, p.epoch_loss_sum, p.epoch_batches) =
            (p.step + 1, p.batch + 1, p.epoch_loss_sum + loss, p.epoch_batches + 1);
        Ok((loss, stop))
    }

    /// The gradients, the batch's loss and the stop flags summed over the ranks (one
    /// process: as they are).
    fn sum_over_ranks(&mut self, loss: f64, stop: bool) -> Result<(f64, bool)> {
        if self.dist.size() == 1 {
            return Ok((loss, stop));
        }
        let (dist, store) = (self.dist.clone(), &mut self.store);
        self.comm.time(|| {
            reduce_gradients(&*dist, store, &[])?;
            step_totals(&*dist, loss, stop)
        })
    }

    /// The error a non-finite loss stops the run with.
    fn diverged(&self, loss: f64) -> Error {
        let p = &self.progress;
        Error::new(format!(
            "the loss became {loss} at epoch {} batch {} (step {}): stopped; {} holds the last good checkpoint",
            p.epoch + 1,
            p.batch,
            p.step + 1,
            self.paths.model().display()
        ))
    }

    /// With per-rank batch statistics (data-parallel, batch norm not synchronized),
    /// rank 0's running statistics become every rank's, as PyTorch's
    /// DistributedDataParallel broadcasts its buffers.
    fn share_batch_statistics(&mut self) -> Result<()> {
        if self.dist.size() == 1 || self.cfg.freeze_encoder || self.cfg.sync_batchnorm {
            return Ok(());
        }
        let dist = self.dist.clone();
        self.comm.time(|| crate::dist::broadcast_store(&*dist, &mut self.store, false, true))
    }

    /// The loss of this rank's frames `mine` of a global batch of `global` frames, as
    /// their share of the batch's loss (Σ over `mine` / `global`), with its gradients
    /// accumulated into the store.
    fn local_loss_backward(&mut self, mine: &[usize], global: usize) -> Result<f64> {
        let samples: Vec<&Sample> = mine.iter().map(|&i| &self.train_set[i]).collect();
        let (cfg, model, vocab) = (&self.cfg, &self.model, &self.vocab);
        let batch = Batch::load(self.cache.as_ref(), mine, &samples, model, vocab, cfg)?;
        let mut tape = Tape::new(&mut self.store);
        if self.pool_frames != mine.len() {
            self.pool.clear();
            self.pool_frames = mine.len();
        }
        tape.set_pool(std::mem::take(&mut self.pool));
        let sync = (cfg.sync_batchnorm && self.dist.size() > 1).then(|| SyncBatchNorm::new(self.dist.clone()));
        if let Some(s) = &sync {
            tape.sync_batchnorm(s.clone());
        }
        let (features, targets) = batch.features(&mut tape, model, !cfg.freeze_encoder);
        let mut loss = batch_loss(&mut tape, model, features, &samples, vocab, cfg, targets.as_ref());
        if mine.len() != global {
            // batch_loss is the mean over `mine`: × |mine| / B makes it Σ / B.
            loss = tape.scale(loss, mine.len() as f64 / global as f64);
        }
        let value = tape.data(loss)[0] as f64;
        self.pool = tape.backward_into_pool(loss);
        // A cross-rank sum inside batch norm failed (another rank stopped): the step ends here.
        sync.map_or(Ok(()), |s| s.failure())?;
        Ok(value)
    }

    /// Every rank's compute and communication time in an epoch of `seconds` (wall time),
    /// gathered on every rank; the communication timer restarts.
    pub fn rank_times(&mut self, seconds: f64) -> Result<Vec<RankTime>> {
        let comm = std::mem::take(&mut self.comm).communication.as_secs_f64();
        parallel::gather_times(&*self.dist, seconds, comm)
    }

    /// One pass over the validation frames: each batch encoded once, then its
    /// teacher-forced loss and its greedy decoding (for F1 and BLEU-4).
    pub fn validate(&mut self) -> Result<Validation> {
        let (cfg, model, vocab) = (&self.cfg, &self.model, &self.vocab);
        let (val_set, val_cache, store) = (&self.val_set, &self.val_cache, &mut self.store);
        let size = cfg.batch_size.max(1);
        let chunks: Vec<&[Sample]> = val_set.chunks(size).collect();
        let mut pool = BufferPool::for_inference();
        // The batches shared out over the ranks; each rank then holds every batch's
        // loss and sentences (one process: all of them, computed here).
        let pieces = gather(&*self.dist, chunks.len(), |k| {
            let refs: Vec<&Sample> = chunks[k].iter().collect();
            let idx: Vec<usize> = (k * size..k * size + refs.len()).collect();
            let batch = Batch::load(val_cache.as_ref(), &idx, &refs, model, vocab, cfg)?;
            let mut tape = Tape::inference(store);
            tape.set_pool(pool.hand_over());
            let (features, targets) = batch.features(&mut tape, model, false);
            let loss = batch_loss(&mut tape, model, features, &refs, vocab, cfg, targets.as_ref());
            let loss_sum = tape.data(loss)[0] as f64 * refs.len() as f64;
            let explanations = model.describe_features(&mut tape, features, vocab, &DescribeOptions::default());
            pool = tape.into_pool();
            Ok((loss_sum, sentences(explanations)))
        })?;
        let (mut sum, mut predictions) = (0.0, Vec::with_capacity(val_set.len()));
        for (chunk, (loss_sum, sentences)) in chunks.iter().zip(pieces) {
            let refs: Vec<&Sample> = chunk.iter().collect();
            sum += loss_sum;
            predictions.extend(predict(&refs, vocab, explanations(vocab, sentences)));
        }
        let loss = sum / val_set.len().max(1) as f64;
        Ok(Validation { loss, report: report(predictions, val_set, vocab, model.cfg.feature_size(), 1)? })
    }

    /// The end of an epoch: its metrics logged and plotted, the schedule's next rate, the
    /// best weights kept, and a checkpoint.
    pub fn end_epoch(&mut self, val: &Validation, seconds: f64, images: usize) -> Result<EpochMetrics> {
        let ranks = if self.dist.size() > 1 { self.rank_times(seconds)? } else { Vec::new() };
        let lead = self.dist.rank() == 0;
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
            ranks,
        };
        p.history.push(metrics.clone());
        p.lr = next_lr(&self.cfg, p, val.loss);
        self.optimizer.optimizer().set_lr(p.lr);
        (p.epoch, p.batch, p.epoch_loss_sum, p.epoch_batches) = (p.epoch + 1, 0, 0.0, 0);
        if metrics.val_f1 > p.best_val_f1 {
            p.best_val_f1 = metrics.val_f1;
            if lead {
                self.model.save(&self.store, &self.paths.best())?;
            }
        }
        self.checkpoint()?;
        // The log after the checkpoint, so that it never shows an epoch the state does
        // not hold (a full disk stops the run at the checkpoint); `--resume` rewrites it
        // from the state's history.
        if lead {
            let lines: Vec<String> =
                self.progress.history.iter().map(|m| serde_json::to_string(m).expect("metrics serialize")).collect();
            crate::io::write_atomic(&self.paths.metrics(), (lines.join("\n") + "\n").as_bytes())?;
            super::curves::plot_history(&self.paths.curves(), &self.progress.history)?;
        }
        Ok(metrics)
    }

    /// At the end of the run: the final model's statistics of its training frames
    /// (`crate::familiarity`) written into `model.safetensors`, so that `ria explain`
    /// can tell an input unlike them.
    pub fn stamp_familiarity(&mut self, log: &mut dyn Write) -> Result<()> {
        let fam = crate::familiarity::Familiarity::measure(
            &self.model,
            &mut self.store,
            &self.train_set,
            &self.val_set,
            self.cfg.batch_size,
        )?;
        writeln!(
            log,
            "familiarity: statistics of {} training frames; thresholds ({} × the 99th percentile of {} held-out frames) {:.2} for the features, {:.2} for the pixels, {:.2} for the layout, {:.2} for the texture",
            fam.frames,
            crate::familiarity::MARGIN,
            fam.held_out,
            fam.features.threshold,
            fam.pixels.threshold,
            fam.layout.threshold,
            fam.texture.as_ref().map_or(f64::NAN, |t| t.threshold)
        )
        .ok();
        self.model.save_with(&self.store, &self.paths.model(), &[fam.metadata_entry()])
    }

    /// Whether model.safetensors holds this run's weights, bit for bit, and its
    /// familiarity statistics: what a finished run leaves.
    pub fn model_file_is_final(&self) -> bool {
        let path = self.paths.model();
        let Ok((_, saved)) = RiaModel::load(&path) else { return false };
        let same = self.store.entries().iter().all(|e| {
            saved.id(&e.name).is_some_and(|id| {
                let bits = |d: &[f32]| d.iter().map(|v| v.to_bits()).collect::<Vec<_>>();
                bits(&saved.entry(id).value.data) == bits(&e.value.data)
            })
        });
        same && matches!(crate::familiarity::Familiarity::of_checkpoint(&path), Ok(Some(_)))
    }

    /// The latest weights and the resumable state, each written atomically (by rank 0:
    /// every rank holds the same).
    pub fn checkpoint(&self) -> Result<()> {
        if self.dist.rank() != 0 {
            return Ok(());
        }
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
