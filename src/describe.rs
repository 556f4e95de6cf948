//! The one path from image to explanation, as a library call:
//!
//!   images [N, 3, H, W] → encoder → features X [N, S, f] → decoder (greedy or beam) →
//!   sentence (tokens, log p, one attention map per word) → reasons (each piece between
//!   delimiters read back as a phrase) → actions (the fixed rule)
//!
//! Evaluation, explanation, tracing, the audit and the benchmarks all call
//! [`RiaModel::describe`] (or [`RiaModel::describe_features`] when the features are
//! already computed). Naming, once: *features* are the encoder's [N, S, f] rows, one
//! per cell of its map; *regions* are the decoder's projection of them, [N, S, d].

use crate::data::reasons::{ReasonSet, Vocabulary};
use crate::error::{Error, Result};
use crate::models::decode::{decode_batch, DecodeConfig, Sentence};
use crate::models::{Attend, RiaModel};
use crate::tape::{Tape, Var};
use ria_kernels::Float;

/// How to decode.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct DescribeOptions {
    /// 1: greedy decoding; k > 1: beam search of width k.
    pub beam: usize,
    /// The model's own attention, or an intervention in its place (the audit's).
    pub attend: Attend,
    /// At most this many words; `None`: the longest label and 4 words more.
    pub max_words: Option<usize>,
    /// Write all `max_words` words, past any `<EOS>` (the benchmarks' fixed-length
    /// sentences, to time the same work as PyTorch).
    pub ignore_eos: bool,
}

impl Default for DescribeOptions {
    fn default() -> Self {
        DescribeOptions { beam: 1, attend: Attend::Model, max_words: None, ignore_eos: false }
    }
}

/// One image explained: what the decoder wrote and what it means.
#[derive(Clone, Debug, PartialEq)]
pub struct Explanation {
    /// Tokens (ending in `<EOS>` unless cut short), their log-probabilities and the
    /// attention map each was written with.
    pub sentence: Sentence,
    /// The sentence as a person reads it ("obstacles on the left lane ; …").
    pub text: String,
    /// The reasons read back, one flag per reason of the vocabulary's set.
    pub reasons: Vec<bool>,
    /// The actions they imply.
    pub actions: Vec<bool>,
    /// Pieces between delimiters that are no reason's exact phrase (counted as no reason).
    pub malformed: Vec<String>,
    /// Reasons written more than once (counted once).
    pub repeated: Vec<String>,
}

impl Explanation {
    pub fn new(vocab: &Vocabulary, sentence: Sentence) -> Self {
        let parsed = vocab.decode(&sentence.tokens);
        Explanation {
            text: vocab.sentence(&sentence.tokens),
            actions: vocab.set.actions(&parsed.reasons),
            reasons: parsed.reasons,
            malformed: parsed.malformed,
            repeated: parsed.repeated,
            sentence,
        }
    }
}

/// The decoding settings of a vocabulary: its `<SOS>` and `<EOS>`, and room for the
/// longest label (every reason) and 4 words more.
pub fn decode_config(vocab: &Vocabulary, attend: Attend) -> DecodeConfig {
    DecodeConfig { sos: vocab.sos(), eos: vocab.eos(), max_len: vocab.sentence_len() + 4, attend }
}

impl RiaModel {
    /// The vocabulary the checkpoint's tokens spell: the six-reason or the 21-reason one.
    pub fn vocabulary(&self) -> Result<Vocabulary> {
        [ReasonSet::Six, ReasonSet::TwentyOne]
            .into_iter()
            .map(Vocabulary::new)
            .find(|v| v.tokens == self.cfg.tokens)
            .ok_or_else(|| Error::new("the checkpoint's vocabulary is neither the six-reason nor the 21-reason one"))
    }

    /// images [N, 3, H, W] (normalized) → one explanation each. Runs the encoder in eval
    /// mode; meant for inference tapes.
    ///
    /// ```
    /// use ria::data::image::to_tensor;
    /// use ria::data::synthetic::Scene;
    /// use ria::describe::DescribeOptions;
    /// use ria::models::RiaModel;
    /// use ria::tape::Tape;
    /// use ria::tensor::Tensor;
    ///
    /// # fn main() -> ria::error::Result<()> {
    /// let (model, mut store) = RiaModel::load("weights/demo.safetensors".as_ref())?;
    /// let vocab = model.vocabulary()?;
    /// // A generated dash-cam frame; a photograph is `ria::data::image::load_tensor`.
    /// let frame = Scene::sample(&mut ria::rng::Rng::new(7), 224, 128).picture().to_rgb8();
    /// let (h, w) = (model.cfg.image_h, model.cfg.image_w);
    /// let image = Tensor::from_vec([1, 3, h, w], to_tensor(&frame, h, w).data);
    /// let mut tape = Tape::inference(&mut store);
    /// let x = tape.input(image);
    /// let e = &model.describe(&mut tape, x, &vocab, &DescribeOptions::default())[0];
    /// println!("{}", e.text); // "obstacles on the left lane ; …"
    /// // One attention map over the encoder's cells per word written.
    /// assert_eq!(e.sentence.attention.len(), e.sentence.tokens.len());
    /// assert_eq!(e.actions.len(), vocab.set.action_names().len());
    /// # Ok(())
    /// # }
    /// ```
    pub fn describe<T: Float>(
        &self,
        tape: &mut Tape<'_, T>,
        images: Var,
        vocab: &Vocabulary,
        opts: &DescribeOptions,
    ) -> Vec<Explanation> {
        let features = self.encoder.features(tape, images, false);
        self.describe_features(tape, features, vocab, opts)
    }

    /// [`RiaModel::describe`] from the encoder's features [N, S, f].
    pub fn describe_features<T: Float>(
        &self,
        tape: &mut Tape<'_, T>,
        features: Var,
        vocab: &Vocabulary,
        opts: &DescribeOptions,
    ) -> Vec<Explanation> {
        let mut cfg = decode_config(vocab, opts.attend);
        if let Some(n) = opts.max_words {
            cfg.max_len = n;
        }
        if opts.ignore_eos {
            cfg.eos = usize::MAX; // no token has this id, so no sentence ends early
        }
        decode_batch(&self.decoder, tape, features, &cfg, opts.beam)
            .into_iter()
            .map(|s| Explanation::new(vocab, s))
            .collect()
    }
}
