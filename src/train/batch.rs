//! One batch's inputs, from wherever they come: a frozen encoder's cached features, or
//! the frames' images (and, with attention supervision, their reasons' masks).

use super::batch_reason_targets;
use super::cache::FeatureCache;
use super::config::TrainConfig;
use crate::data::bddoia::Sample;
use crate::data::loader::load_images;
use crate::data::reasons::Vocabulary;
use crate::error::Result;
use crate::models::RiaModel;
use crate::tape::{Tape, Var};
use crate::tensor::Tensor;

/// A batch's encoder input and its attention targets ([T, B, S], or None unsupervised).
pub struct Batch {
    input: Input,
    pub targets: Option<Tensor<f32>>,
}

enum Input {
    /// The encoder's features, [B, S, f], from the cache.
    Features(Tensor<f32>),
    /// The frames, [B, 3, H, W].
    Images(Tensor<f32>),
}

impl Batch {
    /// The frames `idx` (`samples`, in the same order) of the set `cache` holds, if the
    /// encoder is frozen and its features were cached; otherwise their images, and
    /// their masks' targets when the settings supervise attention.
    pub fn load(
        cache: Option<&FeatureCache>,
        idx: &[usize],
        samples: &[&Sample],
        model: &RiaModel,
        vocab: &Vocabulary,
        cfg: &TrainConfig,
    ) -> Result<Batch> {
        if let Some(c) = cache {
            let (features, targets) = c.features(idx)?;
            return Ok(Batch { input: Input::Features(features), targets });
        }
        let images = load_images(samples, cfg.image_h, cfg.image_w)?;
        let supervised = cfg.attention_supervision > 0.0;
        let targets = supervised.then(|| batch_reason_targets(samples, model, vocab)).transpose()?;
        Ok(Batch { input: Input::Images(images), targets })
    }

    /// The batch's features on `tape`: the cached ones as an input, or the encoder's
    /// forward of the images (`train_encoder`: in training mode).
    pub fn features(
        self,
        tape: &mut Tape<'_, f32>,
        model: &RiaModel,
        train_encoder: bool,
    ) -> (Var, Option<Tensor<f32>>) {
        let features = match self.input {
            Input::Features(f) => tape.input(f),
            Input::Images(images) => {
                let x = tape.input(images);
                model.encoder.features(tape, x, train_encoder)
            }
        };
        (features, self.targets)
    }
}
