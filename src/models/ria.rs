//! The whole model: encoder and decoder under one configuration, saved with the weights.

use super::decoder::{Decoder, DecoderConfig, InitState};
use super::encoder::{Encoder, EncoderConfig};
use crate::error::{Error, Result};
use crate::params::ParamStore;
use crate::rng::Rng;
use crate::weights;
use ria_kernels::Float;
use std::collections::BTreeMap;
use std::path::Path;

/// The largest input side a configuration may ask for (the frames are resized to it).
pub const MAX_INPUT_SIDE: usize = 16_384;

/// The metadata key under which a checkpoint stores its `ModelConfig` as JSON.
pub const CONFIG_KEY: &str = "ria.model";

#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct ModelConfig {
    pub encoder: EncoderConfig,
    /// d: the decoder's hidden size.
    pub hidden: usize,
    /// d_e: the word embedding size.
    pub embed: usize,
    /// The input gate of eq. 5.
    pub gate: bool,
    /// h_0, c_0 from the mean region (the paper) or zeros; checkpoints written before
    /// the option have none and mean the paper's.
    #[serde(default)]
    pub init_state: InitState,
    /// The vocabulary, by token id: its size is the decoder's output size.
    pub tokens: Vec<String>,
    /// Input images are resized to image_h × image_w.
    pub image_h: usize,
    pub image_w: usize,
}

impl ModelConfig {
    pub fn decoder(&self) -> DecoderConfig {
        DecoderConfig {
            feature_dim: self.encoder.feature_dim(),
            hidden: self.hidden,
            embed: self.embed,
            vocab: self.tokens.len(),
            gate: self.gate,
            init_state: self.init_state,
        }
    }
    /// The id of a token, or an error naming it.
    pub fn token_id(&self, token: &str) -> Result<usize> {
        self.tokens
            .iter()
            .position(|t| t == token)
            .ok_or_else(|| Error::new(format!("the vocabulary has no token {token}")))
    }
    /// A configuration read from a file, checked before a model is built from it: sizes
    /// at least 1 and small enough that no count overflows, an input side of at most
    /// [`MAX_INPUT_SIDE`], a vocabulary holding the decoder's special tokens.
    pub fn check(&self) -> Result<()> {
        let bad = |what: String| Err(Error::new(format!("the model configuration is not usable: {what}")));
        const MAX_SIZE: usize = 1 << 20;
        for (name, v) in
            [("hidden", self.hidden), ("embed", self.embed), ("image_h", self.image_h), ("image_w", self.image_w)]
        {
            if v == 0 || v > MAX_SIZE {
                return bad(format!("{name} is {v}, expected 1 to {MAX_SIZE}"));
            }
        }
        if self.image_h.max(self.image_w) > MAX_INPUT_SIDE {
            return bad(format!("the input size {}×{} is over {MAX_INPUT_SIDE} a side", self.image_h, self.image_w));
        }
        if self.tokens.len() < 2 || self.tokens.len() > MAX_SIZE {
            return bad(format!("{} tokens", self.tokens.len()));
        }
        if !matches!(self.encoder.stride(), 16 | 32) {
            return bad(format!("output stride {}, expected 16 or 32", self.encoder.stride()));
        }
        match &self.encoder {
            EncoderConfig::ResNet(r) => {
                if r.width == 0 || r.width > 4096 || r.layers.iter().any(|&n| n == 0 || n > 1024) {
                    return bad(format!("ResNet width {} and layers {:?}", r.width, r.layers));
                }
            }
            EncoderConfig::MobileNetV2(m) => {
                if !(m.width > 0.0 && m.width <= 64.0) || m.max_repeats == Some(0) {
                    return bad(format!("MobileNetV2 width {} and depth {:?}", m.width, m.max_repeats));
                }
            }
        }
        Ok(())
    }
    /// Feature map size h × w for the configured input.
    pub fn feature_size(&self) -> (usize, usize) {
        self.encoder.feature_size(self.image_h, self.image_w)
    }
}

#[derive(Clone, Debug)]
pub struct RiaModel {
    pub cfg: ModelConfig,
    pub encoder: Encoder,
    pub decoder: Decoder,
}

impl RiaModel {
    /// Registers the encoder under `encoder.` and the decoder under `decoder.`.
    pub fn new<T: Float>(store: &mut ParamStore<T>, cfg: ModelConfig, rng: &mut Rng) -> Self {
        let encoder = Encoder::new(store, "encoder", cfg.encoder, rng);
        let decoder = Decoder::new(store, "decoder", cfg.decoder(), rng);
        RiaModel { cfg, encoder, decoder }
    }

    /// The checkpoint metadata that lets `load` rebuild this model.
    pub fn metadata(&self) -> BTreeMap<String, String> {
        let json = serde_json::to_string(&self.cfg).expect("a ModelConfig serializes");
        BTreeMap::from([(CONFIG_KEY.to_string(), json)])
    }

    pub fn save<T: Float>(&self, store: &ParamStore<T>, path: &Path) -> Result<()> {
        weights::save(store, path, &self.metadata())
    }

    /// `save` with more metadata entries beside the configuration.
    pub fn save_with<T: Float>(&self, store: &ParamStore<T>, path: &Path, extra: &[(String, String)]) -> Result<()> {
        let mut meta = self.metadata();
        meta.extend(extra.iter().cloned());
        weights::save(store, path, &meta)
    }

    /// Rebuilds the model a checkpoint describes and loads its weights (strictly).
    /// A run folder stands for its latest weights (`RUN/model.safetensors`).
    pub fn load(path: &Path) -> Result<(RiaModel, ParamStore<f32>)> {
        Self::load_as(path)
    }

    /// The checkpoint file `--weights PATH` names: PATH itself, or a run folder's
    /// `model.safetensors`.
    pub fn checkpoint_file(path: &Path) -> Result<std::path::PathBuf> {
        if !path.is_dir() {
            return Ok(path.to_path_buf());
        }
        let model = path.join("model.safetensors");
        if model.is_file() {
            Ok(model)
        } else {
            Err(Error::new(format!(
                "{} is a folder without model.safetensors: give a checkpoint file, or a run folder",
                path.display()
            )))
        }
    }

    /// `load` on a checkpoint's bytes. The model is built within a budget of the file's
    /// own element count, so metadata that describes a larger model than the file holds
    /// is refused before anything is allocated for it.
    pub fn from_bytes(bytes: &[u8]) -> Result<(RiaModel, ParamStore<f32>)> {
        Self::from_bytes_as(bytes)
    }

    /// `load` in the precision `T`: f64 for the gradient and precision checks (a
    /// checkpoint's f32 values are exact in f64).
    pub fn load_as<T: Float>(path: &Path) -> Result<(RiaModel, ParamStore<T>)> {
        let path = Self::checkpoint_file(path)?;
        let bytes = std::fs::read(&path).map_err(|e| Error::new(format!("reading {}: {e}", path.display())))?;
        Self::from_bytes_as(&bytes).map_err(|e| e.context(path.display()))
    }

    /// `from_bytes` in the precision `T`.
    pub fn from_bytes_as<T: Float>(bytes: &[u8]) -> Result<(RiaModel, ParamStore<T>)> {
        let (meta, elements) = weights::header_summary(bytes)?;
        let json = meta.get(CONFIG_KEY).ok_or_else(|| {
            Error::new(if meta.contains_key("ria.progress") {
                "a run's training state, not a model: give the run's model.safetensors (or the run folder), or continue it with `ria train --resume RUN`".to_string()
            } else {
                format!(
                    "no {CONFIG_KEY} metadata: not a ria checkpoint (a torchvision backbone's weights start a run's encoder: `ria train --weights FILE`)"
                )
            })
        })?;
        let cfg: ModelConfig = serde_json::from_str(json)
            .map_err(|e| Error::new(format!("metadata {CONFIG_KEY} is not a model configuration: {e}")))?;
        cfg.check()?;
        let mut store = ParamStore::with_budget(elements);
        let model = RiaModel::new(&mut store, cfg, &mut Rng::new(0));
        if let Some(entry) = store.over_budget() {
            return Err(Error::new(format!(
                "metadata {CONFIG_KEY} describes a model larger than the file's {elements} values (it does not fit at {entry})"
            )));
        }
        weights::load_bytes(&mut store, bytes, &weights::LoadOptions::default())?;
        Ok((model, store))
    }
}
