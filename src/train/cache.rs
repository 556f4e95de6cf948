//! The frozen-encoder feature cache: with `--freeze-encoder` the encoder is a fixed
//! function, so each training frame's regions X are computed once, written to
//! safetensors shards under `cache/`, and later epochs train the decoder alone; the
//! validation frames likewise, so validating an epoch runs the decoder alone too.
//! Memory holds at most two shards; an epoch visits the shards in a shuffled order and
//! the frames of each shard in a shuffled order.
//!
//! With attention supervision a shard also holds each frame's pooled reason masks
//! (`attention_targets`, [n, R, S], masks.rs), so the epochs read no mask files either.

use crate::data::bddoia::Sample;
use crate::data::loader::{load_images, load_masks};
use crate::data::masks::{batch_targets, ReasonMasks};
use crate::data::reasons::Vocabulary;
use crate::error::{Error, Result};
use crate::models::RiaModel;
use crate::params::ParamStore;
use crate::pool::BufferPool;
use crate::rng::Rng;
use crate::tape::Tape;
use crate::tensor::Tensor;
use crate::weights::{read_tensors, save_tensors};
use std::cell::RefCell;
use std::collections::BTreeMap;
use std::io::Write;
use std::path::{Path, PathBuf};

pub const SHARD: usize = 256;

pub struct FeatureCache {
    dir: PathBuf,
    /// The shards' name prefix.
    split: String,
    len: usize,
    /// [S, f] of one frame.
    row_shape: Vec<usize>,
    /// R·S values of one frame's attention targets, when the cache holds them.
    target_len: Option<usize>,
    /// At most two shards in memory.
    loaded: RefCell<Vec<LoadedShard>>,
}

/// (shard index, its regions, its attention targets)
type LoadedShard = (usize, Tensor<f32>, Option<Tensor<f32>>);

/// What every shard's features depend on besides its frames: the encoder's
/// configuration, the frame size and a digest of every encoder tensor (weights and batch
/// norm statistics). The bits do not depend on the CPU's vector unit (tests/it/golden.rs),
/// so it is not part of the key.
fn encoder_key(model: &RiaModel, store: &ParamStore<f32>) -> String {
    let cfg = &model.cfg;
    let mut digest = crate::rng::fnv1a64(b"");
    for e in store.entries().iter().filter(|e| e.name.starts_with("encoder.")) {
        let bytes: &[u8] = bytemuck::cast_slice(&e.value.data);
        digest = crate::rng::fnv1a64_continue(digest, e.name.as_bytes());
        digest = crate::rng::fnv1a64_continue(digest, bytes);
    }
    format!("{:?} {}x{} weights {digest:016x}", cfg.encoder, cfg.image_h, cfg.image_w)
}

/// A shard's key: everything that made its bytes. Its frames (each image's name, size
/// and modification time; with targets, each mask's too), the encoder (`encoder_key`),
/// the grid and whether it holds attention targets. A shard whose stored key differs in
/// any of them is recomputed, and the log says which.
fn shard_key(
    encoder: &str,
    frames: &[Sample],
    (h, w): (usize, usize),
    target_shape: Option<[usize; 2]>,
    with_masks: bool,
) -> Result<BTreeMap<String, String>> {
    let stamp = |p: &Path| -> Result<String> {
        let meta = std::fs::metadata(p).map_err(|e| Error::new(format!("{}: {e}", p.display())))?;
        let modified = meta.modified().ok().and_then(|t| t.duration_since(std::time::UNIX_EPOCH).ok());
        Ok(format!("{} {} {}", p.display(), meta.len(), modified.map_or(0, |d| d.as_nanos())))
    };
    let mut files = Vec::new();
    for s in frames {
        files.push(stamp(&s.image)?);
        if let (true, Some(mask)) = (with_masks, &s.mask) {
            files.push(stamp(mask)?);
        }
    }
    Ok(BTreeMap::from([
        ("files".to_string(), files.join("\n")),
        ("encoder".to_string(), encoder.to_string()),
        ("grid".to_string(), format!("{h}x{w}")),
        ("targets".to_string(), target_shape.map_or("none".into(), |[r, s]| format!("{r}x{s}"))),
    ]))
}

impl FeatureCache {
    fn shard_path(dir: &Path, split: &str, k: usize) -> PathBuf {
        dir.join(format!("{split}_{k:05}.safetensors"))
    }

    /// Computes (or finds, when a previous run of this folder wrote them) the regions of
    /// every frame of `split` ("train", "val": the shards' names), and with `targets`
    /// (the vocabulary of the reasons) their attention targets. `part` = (rank, ranks):
    /// this rank computes the shards k with k mod ranks = rank (one process: (0, 1));
    /// the caller waits for every rank before reading (`Run::set_up_on`).
    #[allow(clippy::too_many_arguments)]
    pub fn build(
        dir: &Path,
        split: &str,
        model: &RiaModel,
        store: &mut ParamStore<f32>,
        samples: &[Sample],
        batch: usize,
        targets: Option<&Vocabulary>,
        (rank, ranks): (usize, usize),
        log: &mut dyn Write,
    ) -> Result<Self> {
        std::fs::create_dir_all(dir).map_err(|e| Error::new(format!("{}: {e}", dir.display())))?;
        let cfg = &model.cfg;
        let (h, w) = cfg.feature_size();
        let row_shape = vec![h * w, cfg.encoder.feature_dim()];
        let target_shape = targets.map(|v| [v.reason_count(), h * w]);
        let shards = samples.len().div_ceil(SHARD);
        let encoder = encoder_key(model, store);
        let mut computed = 0;
        for k in (rank..shards).step_by(ranks.max(1)) {
            let path = Self::shard_path(dir, split, k);
            let frames = &samples[k * SHARD..((k + 1) * SHARD).min(samples.len())];
            let key = shard_key(&encoder, frames, (h, w), target_shape, targets.is_some())?;
            match crate::weights::read_metadata(&path).ok() {
                Some(found) if found == key => continue,
                Some(found) if path.exists() => {
                    let why = key.keys().find(|k| found.get(*k) != key.get(*k)).map_or("its key", |k| k.as_str());
                    writeln!(log, "feature cache: {} was made for another {why}: recomputing it", path.display()).ok();
                }
                _ => {}
            }
            let mut rows = Vec::new();
            let mut target_rows = Vec::new();
            let mut pool = BufferPool::for_inference();
            for chunk in frames.chunks(batch.max(1)) {
                let refs: Vec<&Sample> = chunk.iter().collect();
                let images = load_images(&refs, cfg.image_h, cfg.image_w)?;
                if let Some(vocab) = targets {
                    let masks = load_masks(&refs)?;
                    let masks: Vec<Option<&ReasonMasks>> = masks.iter().map(Option::as_ref).collect();
                    target_rows.extend(batch_targets(&masks, vocab.set, vocab.reason_count(), (h, w)).data);
                }
                let mut tape = Tape::inference(store);
                tape.set_pool(pool.hand_over());
                let x = tape.input(images);
                let regions = model.encoder.features(&mut tape, x, false);
                rows.extend_from_slice(tape.data(regions));
                pool = tape.into_pool();
            }
            let n = frames.len();
            let mut tensors = vec![("regions".to_string(), Tensor::from_vec([n, row_shape[0], row_shape[1]], rows))];
            if let Some([r, s]) = target_shape {
                tensors.push(("attention_targets".to_string(), Tensor::from_vec([n, r, s], target_rows)));
            }
            save_tensors(&path, &tensors, &key)?;
            computed += n;
        }
        writeln!(
            log,
            "feature cache: {} {split} frames in {} shards under {} ({computed} computed now)",
            samples.len(),
            shards,
            dir.display()
        )
        .ok();
        Ok(FeatureCache {
            dir: dir.to_path_buf(),
            split: split.to_string(),
            len: samples.len(),
            row_shape,
            target_len: target_shape.map(|[r, s]| r * s),
            loaded: RefCell::new(Vec::new()),
        })
    }

    /// Shards in a shuffled order, frames shuffled within each.
    pub fn epoch_order(&self, seed: u64, epoch: usize) -> Vec<usize> {
        let mut rng = Rng::new(seed ^ (epoch as u64 + 1).wrapping_mul(0x2545_F491_4F6C_DD1D));
        let mut shards: Vec<usize> = (0..self.len.div_ceil(SHARD)).collect();
        rng.shuffle(&mut shards);
        let mut order = Vec::with_capacity(self.len);
        for k in shards {
            let mut frames: Vec<usize> = (k * SHARD..((k + 1) * SHARD).min(self.len)).collect();
            rng.shuffle(&mut frames);
            order.extend(frames);
        }
        order
    }

    /// The region features [B, S, f] of the frames `idx`, and their attention targets
    /// [B, R, S] when the cache holds them.
    pub fn features(&self, idx: &[usize]) -> Result<(Tensor<f32>, Option<Tensor<f32>>)> {
        let row = self.row_shape[0] * self.row_shape[1];
        let mut data = Vec::with_capacity(idx.len() * row);
        let mut targets = Vec::new();
        for &i in idx {
            let k = i / SHARD;
            let mut loaded = self.loaded.borrow_mut();
            if !loaded.iter().any(|(s, _, _)| *s == k) {
                let path = Self::shard_path(&self.dir, &self.split, k);
                let mut tensors: BTreeMap<String, Tensor<f32>> = read_tensors(&path)?.into_iter().collect();
                let regions = tensors
                    .remove("regions")
                    .ok_or_else(|| Error::new(format!("{}: no regions tensor", path.display())))?;
                let shard_targets = match self.target_len {
                    Some(_) => Some(
                        tensors
                            .remove("attention_targets")
                            .ok_or_else(|| Error::new(format!("{}: no attention_targets tensor", path.display())))?,
                    ),
                    None => None,
                };
                if loaded.len() == 2 {
                    loaded.remove(0);
                }
                loaded.push((k, regions, shard_targets));
            }
            let (_, shard, shard_targets) = loaded.iter().find(|(s, _, _)| *s == k).expect("just loaded");
            let r = i - k * SHARD;
            data.extend_from_slice(&shard.data[r * row..(r + 1) * row]);
            if let (Some(len), Some(t)) = (self.target_len, shard_targets) {
                targets.extend_from_slice(&t.data[r * len..(r + 1) * len]);
            }
        }
        let regions = Tensor::from_vec([idx.len(), self.row_shape[0], self.row_shape[1]], data);
        let targets = self.target_len.map(|len| {
            let (r, s) = (len / self.row_shape[0], self.row_shape[0]);
            Tensor::from_vec([idx.len(), r, s], targets)
        });
        Ok((regions, targets))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Three shards on disk (each frame's one region feature is its index): frames from
    /// any shard come back right, memory never holds more than two shards, and an
    /// epoch's order is a permutation that visits each shard's frames together.
    #[test]
    fn at_most_two_shards_are_in_memory_and_an_epoch_visits_shard_by_shard() {
        let dir = std::env::temp_dir().join(format!("ria-cache-test-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let len = 2 * SHARD + 10;
        for k in 0..3 {
            let frames: Vec<f32> = (k * SHARD..((k + 1) * SHARD).min(len)).map(|i| i as f32).collect();
            let t = Tensor::from_vec([frames.len(), 1, 1], frames);
            save_tensors(&FeatureCache::shard_path(&dir, "train", k), &[("regions".into(), t)], &BTreeMap::new())
                .unwrap();
        }
        let cache = FeatureCache {
            dir: dir.clone(),
            split: "train".into(),
            len,
            row_shape: vec![1, 1],
            target_len: None,
            loaded: RefCell::new(Vec::new()),
        };
        for idx in [vec![0, 300], vec![2 * SHARD + 3, 1], vec![2 * SHARD + 9, SHARD, 5], vec![257]] {
            let (regions, targets) = cache.features(&idx).unwrap();
            assert_eq!(regions.data, idx.iter().map(|&i| i as f32).collect::<Vec<_>>());
            assert!(targets.is_none());
            assert!(cache.loaded.borrow().len() <= 2, "{} shards in memory", cache.loaded.borrow().len());
        }
        let order = cache.epoch_order(7, 0);
        let mut sorted = order.clone();
        sorted.sort_unstable();
        assert_eq!(sorted, (0..len).collect::<Vec<_>>());
        let shard_changes = order.windows(2).filter(|w| w[0] / SHARD != w[1] / SHARD).count();
        assert_eq!(shard_changes, 2, "each shard's frames are visited together");
        assert_ne!(order, cache.epoch_order(7, 1), "another epoch, another order");
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
