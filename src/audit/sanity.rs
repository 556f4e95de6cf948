//! Sanity checks for the attention maps (Adebayo et al., *Sanity checks for saliency
//! maps*, NeurIPS 2018): an explanation that stays the same when the model it explains is
//! destroyed explains nothing about that model.
//!
//! - **Cascading model-parameter randomization.** The trained model's parameters are
//!   replaced by a fresh initialization's (the same initializers as training's, seeded),
//!   cumulatively from the top: first the decoder's output layer and its attention
//!   projection (eq. 1), then the rest of the decoder (LSTM, embedding, gate, initial
//!   state), then the encoder's modules from the last to the stem (batch norms with their
//!   running statistics reset as initialized).
//! - **Data randomization.** A model trained on permuted labels (`ria train
//!   --permute-labels`), given as a checkpoint.
//! - **The reference band.** Independently trained models of the same setup (other
//!   seeds), given as checkpoints: how similar two good explanations of the same frames
//!   are.
//!
//! Each model scores the trained model's own generated sentences, teacher-forced, and
//! every word's attention map is compared with the trained model's for that word:
//! Spearman's rank correlation of the maps, SSIM on the grid (eval/stats.rs) and whether
//! their largest cells agree; means over words, intervals over frames. An explanation
//! passes when every randomized model's similarity lies below the band: its Spearman's
//! interval ends below the lowest reference's interval.

use super::estimate::{put_estimate, Estimate};
use crate::describe::decode_config;
use crate::eval::evidence::{shortfall, MIN_FRAMES, MIN_ITEMS};
use crate::eval::stats::{spearman, ssim, weighted_ratio, Bootstrap};
use crate::models::decode::{score, Sentence};
use crate::models::{Attend, RiaModel};
use crate::params::ParamStore;
use crate::rng::Rng;
use crate::tape::Tape;
use crate::tensor::Tensor;
use serde::ser::{Serialize, SerializeMap, Serializer};

/// The seed of the fresh initialization the randomized models take their values from.
pub const RANDOMIZATION_SEED: u64 = 0x5A17_C4EC;

/// A model the trained one is compared with.
pub(crate) struct Compared {
    /// A name for JSON keys (no dots) and a description.
    pub key: String,
    pub what: String,
    pub model: RiaModel,
    pub store: ParamStore<f32>,
}

/// The module of the model an entry belongs to, as the cascade randomizes them:
/// `decoder_output_and_attention`, `decoder_lstm`, or the encoder's `features.N`,
/// `layerN` or `stem` (what comes before ResNet's first layer).
fn module_of(name: &str) -> String {
    if let Some(rest) = name.strip_prefix("decoder.") {
        return if rest.starts_with("out.") || rest.starts_with("proj.") {
            "decoder_output_and_attention"
        } else {
            "decoder_lstm"
        }
        .to_string();
    }
    let rest = name.strip_prefix("encoder.").unwrap_or(name);
    let parts: Vec<&str> = rest.split('.').collect();
    match parts.as_slice() {
        [first, index, ..] if index.chars().all(|c| c.is_ascii_digit()) && !first.starts_with("layer") => {
            format!("encoder_{first}_{index}")
        }
        [first, ..] if first.starts_with("layer") => format!("encoder_{first}"),
        _ => "encoder_stem".to_string(),
    }
}

/// The stages of the cascade, top first: each stage's key and the entries (parameters
/// and buffers) it randomizes. The encoder's modules go from the last in forward order
/// (the store's order) to the first.
pub(crate) fn cascade_stages(store: &ParamStore<f32>) -> Vec<(String, Vec<String>)> {
    let mut encoder: Vec<(String, Vec<String>)> = Vec::new();
    let mut decoder: Vec<(String, Vec<String>)> =
        vec![("decoder_output_and_attention".into(), Vec::new()), ("decoder_lstm".into(), Vec::new())];
    for e in store.entries() {
        let module = module_of(&e.name);
        let list = if module.starts_with("decoder") { &mut decoder } else { &mut encoder };
        match list.iter_mut().find(|(m, _)| *m == module) {
            Some((_, names)) => names.push(e.name.clone()),
            None => list.push((module, vec![e.name.clone()])),
        }
    }
    encoder.reverse();
    decoder.into_iter().chain(encoder).collect()
}

/// What a stage's key says, in words.
fn stage_words(key: &str) -> String {
    match key {
        "decoder_output_and_attention" => "the decoder's output layer and attention projection".into(),
        "decoder_lstm" => "the LSTM, word embedding, gate and initial state".into(),
        other => format!("the encoder's {}", other.trim_start_matches("encoder_").replace('_', ".")),
    }
}

/// The cascade's models: the trained weights with each stage and all above it replaced
/// by a fresh initialization's.
pub(crate) fn cascade(model: &RiaModel, trained: &ParamStore<f32>) -> Vec<Compared> {
    let mut fresh = ParamStore::new();
    RiaModel::new(&mut fresh, model.cfg.clone(), &mut Rng::new(RANDOMIZATION_SEED));
    let mut store = trained.clone();
    let mut out = Vec::new();
    for (key, names) in cascade_stages(trained) {
        for name in &names {
            let (Some(id), Some(from)) = (store.id(name), fresh.id(name)) else {
                unreachable!("a fresh model of the same configuration has every entry ({name})")
            };
            let value = fresh.value(from).clone();
            *store.value_mut(id) = value;
        }
        let what = format!("{} randomized, and all above", stage_words(&key));
        out.push(Compared { key, what, model: model.clone(), store: store.clone() });
    }
    out
}

/// Two attention maps of one word on an h × w grid, compared: Spearman's rank correlation
/// of their cells, SSIM, and whether their largest cells are the same (the first of
/// equal largest). Two constant maps rank alike only when they are equal.
fn compare_maps(a: &[f32], b: &[f32], grid: (usize, usize)) -> (f64, f64, bool) {
    let (x, y): (Vec<f64>, Vec<f64>) = a.iter().zip(b).map(|(&p, &q)| (p.abs() as f64, q.abs() as f64)).unzip();
    let rho = spearman(&x, &y);
    let rho = if rho.is_nan() { (x == y) as u8 as f64 } else { rho };
    let top = |v: &[f64]| (0..v.len()).fold(0, |m, i| if v[i] > v[m] { i } else { m });
    (rho, ssim(a, b, grid), top(&x) == top(&y))
}

/// Every word's similarity to the trained model's map, per frame: sums and counts.
#[derive(Clone, Copy, Debug, Default)]
struct FrameSimilarity {
    spearman: (f64, f64),
    ssim: (f64, f64),
    top_cell: (f64, f64),
}

/// The similarity tallies of each compared model, frame by frame.
pub(crate) struct SanityTally {
    pub limit: usize,
    pub compared: Vec<Compared>,
    /// How many of `compared` (at the end) are references.
    pub references: usize,
    frames: Vec<Vec<FrameSimilarity>>,
}

impl SanityTally {
    pub fn new(limit: usize, compared: Vec<Compared>, references: usize) -> Self {
        let n = compared.len();
        SanityTally { limit, compared, references, frames: vec![Vec::new(); n] }
    }

    pub fn frames(&self) -> usize {
        self.frames.first().map_or(0, Vec::len)
    }

    /// Compares each model's maps with the trained model's own on a batch of frames
    /// ([B, 3, H, W], normalized; `own` the trained model's sentences).
    pub fn run(&mut self, frames: &Tensor<f32>, own: &[Sentence], vocab: &crate::data::reasons::Vocabulary) {
        let take = self.limit.saturating_sub(self.frames()).min(own.len());
        if take == 0 {
            return;
        }
        let dims = frames.shape.dims().to_vec();
        let len: usize = dims[1..].iter().product();
        let batch = Tensor::from_vec([take, dims[1], dims[2], dims[3]], frames.data[..take * len].to_vec());
        let tokens: Vec<Vec<usize>> = own[..take].iter().map(|s| s.tokens.clone()).collect();
        for (c, tally) in self.compared.iter_mut().zip(&mut self.frames) {
            let grid = c.model.cfg.feature_size();
            let mut tape = Tape::inference(&mut c.store);
            let x = tape.input(batch.clone());
            let features = c.model.encoder.features(&mut tape, x, false);
            let scored = score(&c.model.decoder, &mut tape, features, &tokens, &decode_config(vocab, Attend::Model));
            for (mine, theirs) in own[..take].iter().zip(&scored) {
                let mut f = FrameSimilarity::default();
                for (a, b) in mine.attention.iter().zip(&theirs.attention) {
                    let (rho, ssim, top) = compare_maps(a, b, grid);
                    f.spearman = (f.spearman.0 + rho, f.spearman.1 + 1.0);
                    f.ssim = (f.ssim.0 + ssim, f.ssim.1 + 1.0);
                    f.top_cell = (f.top_cell.0 + top as u8 as f64, f.top_cell.1 + 1.0);
                }
                tally.push(f);
            }
        }
    }

    pub fn figures(&self, b: &Bootstrap) -> SanityFigures {
        let est = |frames: &[FrameSimilarity], f: &dyn Fn(&FrameSimilarity) -> (f64, f64)| {
            let (num, den): (Vec<f64>, Vec<f64>) = frames.iter().map(f).unzip();
            Estimate {
                value: weighted_ratio(&vec![1; num.len()], &num, &den),
                ci95: b.ratio_ci95(&num, &den),
                count: den.iter().sum::<f64>() as usize,
            }
        };
        let rows: Vec<SanityRow> = self
            .compared
            .iter()
            .zip(&self.frames)
            .map(|(c, frames)| SanityRow {
                key: c.key.clone(),
                what: c.what.clone(),
                spearman: est(frames, &|f| f.spearman),
                ssim: est(frames, &|f| f.ssim),
                top_cell: est(frames, &|f| f.top_cell),
            })
            .collect();
        let split = rows.len() - self.references;
        let band_low = rows[split..]
            .iter()
            .map(|r| r.spearman.ci95.map_or(r.spearman.value, |c| c[0]))
            .fold(f64::INFINITY, f64::min);
        let below = |r: &SanityRow| r.spearman.ci95.map_or(r.spearman.value, |c| c[1]) < band_low;
        let mut figures = SanityFigures {
            frames: self.frames(),
            band_low: (self.references > 0).then_some(band_low),
            passes: (self.references > 0).then(|| rows[..split].iter().all(below)),
            randomized: rows[..split].to_vec(),
            references: rows[split..].to_vec(),
        };
        // Judged on too little, the checks neither pass nor fail.
        if figures.shortfall().is_some() {
            figures.passes = None;
        }
        figures
    }
}

/// One compared model's similarity to the trained model's maps.
#[derive(Clone, Debug, PartialEq)]
pub struct SanityRow {
    pub key: String,
    pub what: String,
    pub spearman: Estimate,
    pub ssim: Estimate,
    pub top_cell: Estimate,
}

/// The sanity checks: the cascade's curve, the label-randomized model, the reference
/// band and whether every randomized model falls below it.
#[derive(Clone, Debug, PartialEq)]
pub struct SanityFigures {
    pub frames: usize,
    /// The cascade's stages in order, then the label-randomized model if given.
    pub randomized: Vec<SanityRow>,
    pub references: Vec<SanityRow>,
    /// The lowest reference's Spearman interval's lower end.
    pub band_low: Option<f64>,
    /// None without references (nothing to judge against).
    pub passes: Option<bool>,
}

impl Serialize for SanityRow {
    fn serialize<S: Serializer>(&self, s: S) -> std::result::Result<S::Ok, S::Error> {
        let mut m = s.serialize_map(None)?;
        m.serialize_entry("what", &self.what)?;
        put_estimate(&mut m, "spearman", &self.spearman)?;
        put_estimate(&mut m, "ssim", &self.ssim)?;
        put_estimate(&mut m, "top_cell", &self.top_cell)?;
        m.end()
    }
}

impl Serialize for SanityFigures {
    fn serialize<S: Serializer>(&self, s: S) -> std::result::Result<S::Ok, S::Error> {
        let mut m = s.serialize_map(None)?;
        m.serialize_entry("frames", &self.frames)?;
        m.serialize_entry("stages", &self.randomized.iter().map(|r| r.key.as_str()).collect::<Vec<_>>())?;
        for r in &self.randomized {
            m.serialize_entry(&r.key, r)?;
        }
        m.serialize_entry("references", &self.references)?;
        m.serialize_entry("band_low", &self.band_low)?;
        m.serialize_entry("passes", &self.passes)?;
        m.end()
    }
}

impl SanityFigures {
    /// Why the checks cannot be judged, if they cannot: too few frames for their
    /// intervals, or too few words compared (eval/evidence.rs).
    pub fn shortfall(&self) -> Option<String> {
        let words = self.randomized.first().map_or(0, |r| r.spearman.count);
        shortfall(self.frames, MIN_FRAMES, "frames").or_else(|| shortfall(words, MIN_ITEMS, "words compared"))
    }

    pub fn table(&self) -> String {
        let mut s = format!(
            "sanity checks on {} frames: each model's attention for the trained model's words against the trained model's\n{:<34} {:>22} {:>22} {:>22}\n",
            self.frames, "model", "Spearman", "SSIM", "top cell agrees"
        );
        for r in self.randomized.iter().chain(&self.references) {
            s += &format!("{:<34} {:>22} {:>22} {:>22}\n", r.key, r.spearman.text(), r.ssim.text(), r.top_cell.text());
        }
        s
    }

    pub fn verdict(&self) -> String {
        if let Some(short) = self.shortfall() {
            return format!("Sanity checks: too little evidence for a verdict ({short}). Cannot judge.");
        }
        let (Some(low), Some(passes)) = (self.band_low, self.passes) else {
            return "Sanity checks: the attention's similarity to the trained model's falls as the model is randomized from the top down (the table), but without an independently trained reference model (--sanity-reference) there is no band to judge it against.".to_string();
        };
        let highest = self
            .randomized
            .iter()
            .max_by(|a, b| a.spearman.value.total_cmp(&b.spearman.value))
            .map(|r| format!("{} (Spearman {:.2})", r.key, r.spearman.value))
            .unwrap_or_default();
        if passes {
            format!("Sanity checks pass: every randomized model's attention is less like the trained model's than an independently trained model's is (the band starts at Spearman {low:.2}; the most similar randomized model is {highest}): the maps depend on what the model learned.")
        } else {
            format!("Sanity checks fail: some randomized model's attention is as like the trained model's as an independently trained model's is (the band starts at Spearman {low:.2}; {highest}): part of the maps does not depend on what the model learned.")
        }
    }
}

#[cfg(test)]
mod tests;
