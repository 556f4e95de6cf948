//! Frames the audit changes, encoded and decoded again: a batch at a time, each frame
//! decoded greedily (when asked) and a given sentence scored on it, teacher-forced.

use crate::data::reasons::Vocabulary;
use crate::describe::{decode_config, DescribeOptions, Explanation};
use crate::error::Result;
use crate::models::decode::{score, Sentence};
use crate::models::{Attend, RiaModel};
use crate::params::ParamStore;
use crate::tape::Tape;
use crate::tensor::Tensor;

/// One changed frame's decoding: the sentence it now gets (when asked) and the given
/// sentence's scores and attention on it.
pub(crate) struct Run {
    pub decoded: Option<Explanation>,
    pub rescored: Sentence,
}

impl Run {
    /// Σ log p of the scored sentence's words in `span`.
    pub fn log_prob(&self, span: &std::ops::Range<usize>) -> f64 {
        self.rescored.log_probs[span.clone()].iter().sum()
    }
}

/// Runs `variants` through the model `batch` at a time: `frames` makes a chunk's
/// normalized frames [n, 3, H, W], `sentence` the tokens to score on each (without
/// `<SOS>`). Returns one run per variant, in order.
#[allow(clippy::too_many_arguments)]
pub(crate) fn run_variants<V>(
    model: &RiaModel,
    store: &mut ParamStore<f32>,
    vocab: &Vocabulary,
    variants: &[V],
    batch: usize,
    redecode: bool,
    frames: impl Fn(&[V]) -> Result<Tensor<f32>>,
    sentence: impl Fn(&V) -> Vec<usize>,
) -> Result<Vec<Run>> {
    let mut runs = Vec::with_capacity(variants.len());
    for chunk in variants.chunks(batch.max(1)) {
        let images = frames(chunk)?;
        let mut tape = Tape::inference(store);
        let x = tape.input(images);
        let features = model.encoder.features(&mut tape, x, false);
        let decoded =
            redecode.then(|| model.describe_features(&mut tape, features, vocab, &DescribeOptions::default()));
        let tokens: Vec<Vec<usize>> = chunk.iter().map(&sentence).collect();
        let rescored = score(&model.decoder, &mut tape, features, &tokens, &decode_config(vocab, Attend::Model));
        let mut decoded = decoded.map(Vec::into_iter);
        for r in rescored {
            runs.push(Run { decoded: decoded.as_mut().and_then(Iterator::next), rescored: r });
        }
    }
    Ok(runs)
}
