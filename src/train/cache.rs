//! The frozen-encoder feature cache: with `--freeze-encoder` the encoder is a fixed
//! function, so each training frame's regions X are computed once, written to
//! safetensors shards under `cache/`, and later epochs train the decoder alone.
//! Memory holds at most two shards; an epoch visits the shards in a shuffled order and
//! the frames of each shard in a shuffled order.

use crate::data::bddoia::Sample;
use crate::data::loader::load_images;
use crate::error::{Error, Result};
use crate::models::RiaModel;
use crate::params::ParamStore;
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
    len: usize,
    /// [S, f] of one frame.
    row_shape: Vec<usize>,
    loaded: RefCell<Vec<(usize, Tensor<f32>)>>,
}

impl FeatureCache {
    fn shard_path(dir: &Path, k: usize) -> PathBuf {
        dir.join(format!("train_{k:05}.safetensors"))
    }

    /// Computes (or finds, when a previous run of this folder wrote them) the regions of
    /// every training frame.
    pub fn build(
        dir: &Path,
        model: &RiaModel,
        store: &mut ParamStore<f32>,
        samples: &[Sample],
        batch: usize,
        log: &mut dyn Write,
    ) -> Result<Self> {
        std::fs::create_dir_all(dir).map_err(|e| Error::new(format!("{}: {e}", dir.display())))?;
        let cfg = &model.cfg;
        let (h, w) = cfg.feature_size();
        let row_shape = vec![h * w, cfg.encoder.feature_dim()];
        let shards = samples.len().div_ceil(SHARD);
        let mut computed = 0;
        for k in 0..shards {
            let path = Self::shard_path(dir, k);
            let names: Vec<String> =
                samples[k * SHARD..((k + 1) * SHARD).min(samples.len())].iter().map(|s| s.file_name.clone()).collect();
            if path.exists()
                && crate::weights::read_metadata(&path).ok().and_then(|m| m.get("files").cloned())
                    == Some(names.join("\n"))
            {
                continue;
            }
            let mut rows = Vec::new();
            for chunk in samples[k * SHARD..((k + 1) * SHARD).min(samples.len())].chunks(batch.max(1)) {
                let refs: Vec<&Sample> = chunk.iter().collect();
                let images = load_images(&refs, cfg.image_h, cfg.image_w)?;
                let mut tape = Tape::inference(store);
                let x = tape.input(images);
                let regions = model.encoder.regions(&mut tape, x, false);
                rows.extend_from_slice(tape.data(regions));
            }
            let n = names.len();
            let tensor = Tensor::from_vec([n, row_shape[0], row_shape[1]], rows);
            save_tensors(
                &path,
                &[("regions".to_string(), tensor)],
                &BTreeMap::from([("files".to_string(), names.join("\n"))]),
            )?;
            computed += n;
        }
        writeln!(
            log,
            "feature cache: {} frames in {} shards under {} ({computed} computed now)",
            samples.len(),
            shards,
            dir.display()
        )
        .ok();
        Ok(FeatureCache { dir: dir.to_path_buf(), len: samples.len(), row_shape, loaded: RefCell::new(Vec::new()) })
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

    /// The regions [B, S, f] of the frames `idx`.
    pub fn regions(&self, idx: &[usize]) -> Result<Tensor<f32>> {
        let row = self.row_shape[0] * self.row_shape[1];
        let mut data = Vec::with_capacity(idx.len() * row);
        for &i in idx {
            let k = i / SHARD;
            let mut loaded = self.loaded.borrow_mut();
            if !loaded.iter().any(|(s, _)| *s == k) {
                let path = Self::shard_path(&self.dir, k);
                let t = read_tensors(&path)?
                    .into_iter()
                    .find(|(n, _)| n == "regions")
                    .map(|(_, t)| t)
                    .ok_or_else(|| Error::new(format!("{}: no regions tensor", path.display())))?;
                if loaded.len() == 2 {
                    loaded.remove(0);
                }
                loaded.push((k, t));
            }
            let shard = &loaded.iter().find(|(s, _)| *s == k).expect("just loaded").1;
            let r = i - k * SHARD;
            data.extend_from_slice(&shard.data[r * row..(r + 1) * row]);
        }
        Ok(Tensor::from_vec([idx.len(), self.row_shape[0], self.row_shape[1]], data))
    }
}
