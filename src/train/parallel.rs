//! What data-parallel training checks and gathers beyond the step itself (the step is
//! `Run::step`, the communication src/dist/): that the ranks can train together (enough
//! frames per batch, the same settings and data, one shared run folder), and each
//! rank's compute and communication time per epoch.

use super::config::TrainConfig;
use super::RunPaths;
use crate::data::bddoia::Sample;
use crate::dist::{check_same, fingerprint, Collective};
use crate::error::{Error, Result};
use serde::{Deserialize, Serialize};

/// One rank's epoch: the time spent computing and the time spent communicating.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct RankTime {
    pub rank: usize,
    pub compute_seconds: f64,
    pub communication_seconds: f64,
}

/// The checks before anything is written: every batch can be shared out, and every rank
/// has the same settings and sees the same frames.
pub fn check_ranks(dist: &dyn Collective, cfg: &TrainConfig, train: &[Sample], val: &[Sample]) -> Result<()> {
    let n = dist.size();
    if n == 1 {
        return Ok(());
    }
    if cfg.batch_size < n {
        return Err(Error::new(format!(
            "{n} ranks for a global batch of {} frames: every rank needs at least one frame of each batch \
             (use at most {} ranks, or a larger --batch-size)",
            cfg.batch_size, cfg.batch_size
        )));
    }
    let last = match train.len() % cfg.batch_size {
        0 => cfg.batch_size,
        r => r,
    };
    if cfg.sync_batchnorm && last < n && !cfg.freeze_encoder {
        return Err(Error::new(format!(
            "--sync-batchnorm with {n} ranks: the last batch of each epoch holds {last} of the {} training frames, \
             fewer than the ranks (choose a batch size or a rank count that leaves every rank a frame, or \
             --max-train)",
            train.len()
        )));
    }
    let settings = serde_json::to_vec(cfg).map_err(|e| Error::new(format!("the settings: {e}")))?;
    let detail = format!("{} batch {} seed {}", cfg.arch, cfg.batch_size, cfg.seed);
    check_same(dist, "the settings", fingerprint(&settings), &detail)?;
    let detail = format!("{} training and {} validation frames", train.len(), val.len());
    check_same(dist, "the data", fingerprint(&data_listing(train, val)), &detail)
}

/// What identifies a data set for `check_ranks`: each frame's name, labels, whether it has
/// a mask, and its image file's size.
fn data_listing(train: &[Sample], val: &[Sample]) -> Vec<u8> {
    let mut b = Vec::new();
    for (split, samples) in [("train", train), ("val", val)] {
        b.extend(split.as_bytes());
        for s in samples {
            let size = std::fs::metadata(&s.image).map(|m| m.len()).unwrap_or(0);
            b.extend(s.file_name.as_bytes());
            b.extend(s.reasons.iter().map(|&r| r as u8));
            b.push(s.mask.is_some() as u8);
            b.extend(size.to_le_bytes());
        }
    }
    b
}

/// The run folder must be one that every rank reads: rank 0 wrote its config.json, and
/// every rank must find the same bytes there (the feature cache and resuming rely on it).
pub fn check_shared_folder(dist: &dyn Collective, paths: &RunPaths) -> Result<()> {
    if dist.size() == 1 {
        return Ok(());
    }
    dist.barrier()?;
    let seen = std::fs::read(paths.config());
    let (value, detail) = match &seen {
        Ok(b) => (fingerprint(b), format!("{} bytes", b.len())),
        Err(e) => (0, format!("{}: {e}", paths.config().display())),
    };
    check_same(dist, &format!("the run folder {}", paths.dir.display()), value, &detail)
        .map_err(|e| e.context("the run folder must be on a file system every rank shares"))
}

/// Every rank's (compute, communication) time of an epoch of `seconds`, in rank order.
pub fn gather_times(dist: &dyn Collective, seconds: f64, communication: f64) -> Result<Vec<RankTime>> {
    let mut buf = vec![0.0f64; 2 * dist.size()];
    buf[2 * dist.rank()] = seconds - communication;
    buf[2 * dist.rank() + 1] = communication;
    dist.all_reduce_f64(&mut buf)?;
    Ok(buf
        .chunks_exact(2)
        .enumerate()
        .map(|(rank, t)| RankTime { rank, compute_seconds: t[0], communication_seconds: t[1] })
        .collect())
}
