//! The whole model: encoder and decoder under one configuration, saved with the weights.

use super::decoder::{Decoder, DecoderConfig};
use super::encoder::{Encoder, EncoderConfig};
use crate::error::{Error, Result};
use crate::params::ParamStore;
use crate::rng::Rng;
use crate::weights;
use ria_kernels::Float;
use std::collections::BTreeMap;
use std::path::Path;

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
        }
    }
    /// The id of a token, or an error naming it.
    pub fn token_id(&self, token: &str) -> Result<usize> {
        self.tokens
            .iter()
            .position(|t| t == token)
            .ok_or_else(|| Error::new(format!("the vocabulary has no token {token}")))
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

    /// Rebuilds the model a checkpoint describes and loads its weights (strictly).
    pub fn load(path: &Path) -> Result<(RiaModel, ParamStore<f32>)> {
        let meta = weights::read_metadata(path)?;
        let json = meta.get(CONFIG_KEY).ok_or_else(|| {
            Error::new(format!(
                "{}: no {CONFIG_KEY} metadata: not a ria checkpoint (a bare backbone loads with --backbone)",
                path.display()
            ))
        })?;
        let cfg: ModelConfig = serde_json::from_str(json).map_err(|e| {
            Error::new(format!("{}: metadata {CONFIG_KEY} is not a model configuration: {e}", path.display()))
        })?;
        let mut store = ParamStore::new();
        let model = RiaModel::new(&mut store, cfg, &mut Rng::new(0));
        weights::load(&mut store, path, &weights::LoadOptions::default())?;
        Ok((model, store))
    }
}
