//! Setting a run up: the settings, the folder and the data checked before anything is
//! written, then the config, the model or the checkpoint to resume, and the feature
//! caches, every rank agreeing at each step (`Run::set_up`).

use super::cache::FeatureCache;
use super::config::model_config;
use super::config::{ScheduleKind, TrainConfig};
use super::fingerprint::DataFingerprint;
use super::lock::{FolderLock, LOCK_FILE};
use super::parallel;
use super::paths::RunPaths;
use super::run::Run;
use super::state::{load_state, read_progress, OptimizerState, Progress};
use crate::data::bddoia::{load_splits, LoadOptions, MissingImages, Sample};
use crate::data::reasons::Vocabulary;
use crate::dist::{agree, Collective, CommTimer};
use crate::error::{Error, Result};
use crate::models::RiaModel;
use crate::optim::ReduceOnPlateau;
use crate::params::ParamStore;
use crate::pool::BufferPool;
use crate::rng::Rng;
use crate::weights::{self, LoadOptions as WeightOptions};
use std::io::Write;
use std::path::Path;
use std::sync::Arc;

impl Run {
    /// Checks the settings, the folder and the data, and only then writes the run's
    /// `config.json`; builds the model (or restores the checkpoint to resume) and, with
    /// a frozen encoder, the feature cache.
    pub fn set_up(cfg: TrainConfig, resume: bool, log: &mut dyn Write) -> Result<Run> {
        Self::set_up_on(cfg, resume, log, crate::dist::single())
    }

    /// `set_up` as one of `dist`'s ranks (data-parallel training, src/dist/mod.rs):
    /// rank 0 checks and prepares the run folder and writes into it; every rank loads
    /// the data and builds the model; the ranks must agree on the settings and the data;
    /// the parameters are then rank 0's everywhere; with a frozen encoder each rank
    /// computes its share of the feature cache. A failure on any rank fails every rank
    /// with its message.
    pub fn set_up_on(cfg: TrainConfig, resume: bool, log: &mut dyn Write, dist: Arc<dyn Collective>) -> Result<Run> {
        // Rank 0 writes the folder, and holds it from before anything is read or written
        // until the run ends (`lock`); a second writer is refused at once.
        let lead = dist.rank() == 0;
        let lock = agree(&*dist, if lead { FolderLock::acquire(&cfg.out).map(Some) } else { Ok(None) })?;
        match Self::set_up_locked(cfg, resume, log, dist) {
            Ok(mut run) => {
                run.lock = lock;
                Ok(run)
            }
            Err(e) => {
                if let Some(l) = lock {
                    l.undo();
                }
                Err(e)
            }
        }
    }

    /// The set-up's steps in the order that keeps its promise (every check before the
    /// first write, every rank agreeing at each step), kept in one function so that the
    /// order can be read top to bottom.
    fn set_up_locked(cfg: TrainConfig, resume: bool, log: &mut dyn Write, dist: Arc<dyn Collective>) -> Result<Run> {
        let paths = RunPaths { dir: cfg.out.clone() };
        let lead = dist.rank() == 0;
        if !resume {
            agree(
                &*dist,
                cfg.validate().and_then(|_| if lead { check_run_folder(&paths.dir, cfg.force) } else { Ok(()) }),
            )?;
        }
        let (train_set, val_set) = agree(&*dist, load_data(&cfg, log))?;
        // The data the run began on, and a resumed run refused on other data before
        // anything is written.
        let fingerprint = agree(&*dist, DataFingerprint::of(&cfg.data, &train_set, &val_set))?;
        if resume && paths.state().exists() {
            agree(&*dist, same_data(&paths, &fingerprint, log))?;
        }
        let units = if cfg.pair_twins { Some(agree(&*dist, twin_units(&cfg, &train_set, log))?) } else { None };
        parallel::check_ranks(&*dist, &cfg, &train_set, &val_set)?;
        if !resume {
            let masks = cfg.attention_supervision > 0.0;
            agree(&*dist, if lead { check_frames(&train_set, &val_set, masks) } else { Ok(()) })?;
        }
        // The model and its initial weights before anything is written: a missing or
        // mismatched --weights file leaves the folder as it was.
        let mut store = ParamStore::<f32>::new();
        let model = RiaModel::new(&mut store, model_config(&cfg)?, &mut Rng::new(cfg.seed));
        // A run killed before its first checkpoint resumes from the beginning.
        let checkpoint = resume && paths.state().exists();
        if let (false, Some(init)) = (checkpoint, &cfg.weights) {
            agree(&*dist, load_initial_weights(&mut store, init, log))?;
        }
        agree(&*dist, if lead { write_config(&cfg, &paths, resume) } else { Ok(()) })?;
        parallel::check_shared_folder(&*dist, &paths)?;
        let mut optimizer = OptimizerState::new(cfg.optimizer, cfg.lr, cfg.momentum, cfg.weight_decay);
        let state = checkpoint.then(|| load_state(&paths.state(), &mut optimizer, &mut store));
        let progress = agree(&*dist, starting_progress(&cfg, &paths, resume, state, fingerprint, log))?;
        crate::dist::broadcast_store(&*dist, &mut store, true, true)?;
        if cfg.freeze_encoder {
            store.set_requires_grad("encoder.", false);
        }
        optimizer.optimizer().set_lr(progress.lr);
        let vocab = Vocabulary::new(cfg.reasons);
        let (cache, val_cache) = match cfg.freeze_encoder {
            true => {
                let sets = (train_set.as_slice(), val_set.as_slice());
                let (train, val) = feature_caches(&cfg, &paths, &vocab, &model, &mut store, sets, &*dist, log)?;
                (Some(train), Some(val))
            }
            false => (None, None),
        };
        let comm = CommTimer::default();
        Ok(Run {
            cfg,
            paths,
            vocab,
            train_set,
            val_set,
            units,
            store,
            model,
            optimizer,
            progress,
            cache,
            val_cache,
            dist,
            comm,
            pool: BufferPool::new(),
            pool_frames: 0,
            lock: None,
        })
    }
}

/// `--resume` on the data the run began on, or refused naming what changed. A state
/// written before runs kept their data's fingerprint is resumed, and the log says it
/// was not checked.
fn same_data(paths: &RunPaths, now: &DataFingerprint, log: &mut dyn Write) -> Result<()> {
    match read_progress(&paths.state())?.data {
        Some(began) => {
            let changes = began.changes(now);
            if changes.is_empty() {
                return Ok(());
            }
            Err(Error::new(format!(
                "{}: the data changed since this run began ({}): resuming would continue a run that matches neither the old data nor the new; resume it on the data it began with, or start afresh with --force (or another --out)",
                paths.dir.display(),
                changes.join("; ")
            )))
        }
        None => {
            writeln!(log, "note: {} holds no fingerprint of its data (an older ria wrote it): resumed without checking that the data is the same", paths.state().display()).ok();
            Ok(())
        }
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
    if cfg.permute_labels {
        permute_labels(&mut train_set, cfg.seed);
    }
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
        "data: {} training, {} validation frames from {} (training split: {})",
        train_set.len(),
        val_set.len(),
        cfg.data.display(),
        splits.train.stats.words()
    )
    .ok();
    Ok((train_set, val_set))
}

/// `--pair-twins`: the training frames grouped into units, each twin (scenes.jsonl) with
/// the frame it was made from; refused where a pair could not share a batch.
fn twin_units(cfg: &TrainConfig, train_set: &[Sample], log: &mut dyn Write) -> Result<Vec<Vec<usize>>> {
    if cfg.freeze_encoder {
        return Err(Error::new("--pair-twins: not with --freeze-encoder (the feature cache orders its own shards)"));
    }
    if cfg.batch_size % 2 == 1 {
        return Err(Error::new(format!(
            "--pair-twins needs an even --batch-size, so that each pair shares a batch; got {}",
            cfg.batch_size
        )));
    }
    let index: std::collections::HashMap<&str, usize> =
        train_set.iter().enumerate().map(|(i, s)| (s.file_name.as_str(), i)).collect();
    let mut paired = vec![false; train_set.len()];
    let mut units = Vec::new();
    for (original, twin) in crate::data::synthetic::load_twins(&cfg.data)? {
        if let (Some(&a), Some(&b)) = (index.get(original.as_str()), index.get(twin.as_str())) {
            if !paired[a] && !paired[b] {
                paired[a] = true;
                paired[b] = true;
                units.push(vec![a, b]);
            }
        }
    }
    if units.is_empty() {
        return Err(Error::new(format!(
            "--pair-twins: {} records no twins among the training frames (ria generate --twins writes them)",
            cfg.data.join(crate::data::synthetic::SCENES_FILE).display()
        )));
    }
    writeln!(log, "twins: {} pairs, {} frames alone", units.len(), paired.iter().filter(|p| !**p).count()).ok();
    units.extend((0..train_set.len()).filter(|&i| !paired[i]).map(|i| vec![i]));
    units.sort();
    Ok(units)
}

/// Each frame takes the labels (reasons, actions, masks) of another, by a permutation the
/// seed draws: the images stay, what they are said to show is shuffled.
pub fn permute_labels(samples: &mut [Sample], seed: u64) {
    let mut order: Vec<usize> = (0..samples.len()).collect();
    Rng::new(seed ^ 0x7065_726D_7574_6521).shuffle(&mut order);
    let labels: Vec<_> = order
        .iter()
        .map(|&i| (samples[i].reasons.clone(), samples[i].dataset_actions.clone(), samples[i].mask.clone()))
        .collect();
    for (s, (reasons, actions, mask)) in samples.iter_mut().zip(labels) {
        s.reasons = reasons;
        s.dataset_actions = actions;
        s.mask = mask;
    }
}

/// `--weights`: a ria checkpoint, or else a torchvision backbone as the encoder.
fn load_initial_weights(store: &mut ParamStore<f32>, init: &Path, log: &mut dyn Write) -> Result<()> {
    let init = &RiaModel::checkpoint_file(init)?;
    let report = weights::load(store, init, &WeightOptions { encoder_only: false })
        .or_else(|_| weights::load(store, init, &WeightOptions { encoder_only: true }))?;
    let backbone = if report.backbone { " (a backbone, as the encoder)" } else { "" };
    writeln!(log, "initial weights: {} tensors from {}{backbone}", report.loaded, init.display()).ok();
    Ok(())
}

/// A new run refuses a folder that holds anything, unless told to overwrite.
fn check_run_folder(dir: &Path, force: bool) -> Result<()> {
    if dir.exists() && !force {
        let entries = std::fs::read_dir(dir).map_err(|e| Error::new(format!("{}: {e}", dir.display())))?;
        let non_empty = entries.flatten().any(|e| e.file_name() != LOCK_FILE);
        if non_empty {
            return Err(Error::new(format!(
                "{} exists and is not empty: pass --force to overwrite it, or --resume to continue it",
                dir.display()
            )));
        }
    }
    Ok(())
}

/// Every frame's file read and its header checked (`data::image::check_file`: format,
/// size, a JPEG's end), and with `masks` every training frame's reason mask decoded,
/// before a new run writes anything, so that a corrupt frame or mask is refused with
/// nothing left behind; the first bad one in split order is named.
fn check_frames(train: &[Sample], val: &[Sample], masks: bool) -> Result<()> {
    use rayon::prelude::*;
    let checked: Vec<Result<()>> =
        train.par_iter().chain(val.par_iter()).map(|s| crate::data::image::check_file(&s.image)).collect();
    checked.into_iter().collect::<Result<()>>()?;
    if masks {
        let decoded: Vec<Result<()>> = train
            .par_iter()
            .filter_map(|s| s.mask.as_deref())
            .map(|m| crate::data::masks::ReasonMasks::load(m).map(|_| ()))
            .collect();
        decoded.into_iter().collect::<Result<()>>()?;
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

/// A new run's folder and config.json; on `--resume RUN --epochs N`, config.json
/// rewritten with the count it now trains to (rank 0 only).
fn write_config(cfg: &TrainConfig, paths: &RunPaths, resume: bool) -> Result<()> {
    if !resume {
        return prepare_run_folder(&paths.dir).and_then(|_| crate::io::write_json(&paths.config(), cfg));
    }
    match TrainConfig::of_run(&paths.dir).is_ok_and(|saved| saved.epochs != cfg.epochs) {
        true => crate::io::write_json(&paths.config(), cfg),
        false => Ok(()),
    }
}

/// Where the run starts: the loaded state's position (`state`, a checkpoint's), else
/// the beginning, with the plateau schedule set up and the data's fingerprint kept.
fn starting_progress(
    cfg: &TrainConfig,
    paths: &RunPaths,
    resume: bool,
    state: Option<Result<Progress>>,
    fingerprint: DataFingerprint,
    log: &mut dyn Write,
) -> Result<Progress> {
    let mut progress = match state {
        Some(loaded) => {
            let progress = loaded?;
            if progress.epoch < cfg.epochs {
                let (epoch, batch, step) = (progress.epoch + 1, progress.batch, progress.step);
                writeln!(log, "resuming at epoch {epoch} batch {batch} (step {step})").ok();
            }
            progress
        }
        None => {
            if resume {
                writeln!(log, "no checkpoint in {} yet: starting the run from the beginning", paths.dir.display()).ok();
            }
            let mut progress = Progress::start(cfg.lr);
            if cfg.schedule == ScheduleKind::Plateau {
                progress.plateau =
                    Some(ReduceOnPlateau { factor: cfg.gamma, patience: cfg.patience, ..ReduceOnPlateau::new() });
            }
            progress
        }
    };
    progress.data = Some(fingerprint);
    Ok(progress)
}

/// A frozen encoder's features of the training and validation frames, from the run's
/// cache or computed into it (this rank's share of them).
#[allow(clippy::too_many_arguments)]
fn feature_caches(
    cfg: &TrainConfig,
    paths: &RunPaths,
    vocab: &Vocabulary,
    model: &RiaModel,
    store: &mut ParamStore<f32>,
    (train_set, val_set): (&[Sample], &[Sample]),
    dist: &dyn Collective,
    log: &mut dyn Write,
) -> Result<(FeatureCache, FeatureCache)> {
    let targets = (cfg.attention_supervision > 0.0).then_some(vocab);
    let (dir, batch) = (paths.cache(), cfg.batch_size);
    let part = (dist.rank(), dist.size());
    let train = FeatureCache::build(&dir, "train", model, store, train_set, batch, targets, part, log);
    let train = agree(dist, train)?;
    let val = FeatureCache::build(&dir, "val", model, store, val_set, batch, targets, part, log);
    Ok((train, agree(dist, val)?))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn permuted_labels_are_the_same_labels_on_other_frames() {
        let samples: Vec<Sample> = (0..40)
            .map(|i| Sample {
                file_name: format!("f{i}.jpg"),
                image: format!("f{i}.jpg").into(),
                reasons: (0..6).map(|r| (i >> r) & 1 == 1).collect(),
                dataset_actions: vec![i % 2 == 0; 4],
                mask: Some(format!("m{i}.png").into()),
            })
            .collect();
        let mut permuted = samples.clone();
        permute_labels(&mut permuted, 3);
        let key = |s: &Sample| (s.reasons.clone(), s.mask.clone());
        let mut before: Vec<_> = samples.iter().map(key).collect();
        let mut after: Vec<_> = permuted.iter().map(key).collect();
        let moved = samples.iter().zip(&permuted).filter(|(a, b)| a.mask != b.mask).count();
        assert!(moved > 30, "most frames get another frame's labels: {moved} of 40");
        for (a, b) in samples.iter().zip(&permuted) {
            assert_eq!(a.image, b.image, "the images stay");
            // Each frame's mask travels with its reasons.
            let source: usize =
                b.mask.as_ref().unwrap().to_str().unwrap()[1..].trim_end_matches(".png").parse().unwrap();
            assert_eq!(b.reasons, samples[source].reasons);
        }
        before.sort();
        after.sort();
        assert_eq!(before, after, "a permutation: the same labels, each once");
    }
}
