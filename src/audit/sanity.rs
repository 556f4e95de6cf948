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

use super::counterfactual::{put_estimate, shown, Estimate};
use crate::describe::decode_config;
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
        let passes = (self.references > 0).then(|| rows[..split].iter().all(below));
        SanityFigures {
            frames: self.frames(),
            band_low: (self.references > 0).then_some(band_low),
            passes,
            randomized: rows[..split].to_vec(),
            references: rows[split..].to_vec(),
        }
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
    pub fn table(&self) -> String {
        let mut s = format!(
            "sanity checks on {} frames: each model's attention for the trained model's words against the trained model's\n{:<34} {:>22} {:>22} {:>22}\n",
            self.frames, "model", "Spearman", "SSIM", "top cell agrees"
        );
        for r in self.randomized.iter().chain(&self.references) {
            s += &format!(
                "{:<34} {:>22} {:>22} {:>22}\n",
                r.key,
                shown(&r.spearman),
                shown(&r.ssim),
                shown(&r.top_cell)
            );
        }
        s
    }

    pub fn verdict(&self) -> String {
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
mod tests {
    use super::super::small_model as small;
    use super::*;

    /// Every entry is randomized at exactly one stage; stage k's model differs from the
    /// trained one in the entries of stages 1…k and nowhere else.
    #[test]
    fn the_cascade_randomizes_each_stage_and_everything_above_it() {
        for arch in ["resnet", "mobilenet_v2"] {
            let (model, store) = small(arch);
            let stages = cascade_stages(&store);
            let mut all: Vec<&String> = stages.iter().flat_map(|(_, n)| n).collect();
            all.sort();
            let mut names: Vec<&String> = store.entries().iter().map(|e| &e.name).collect();
            names.sort();
            assert_eq!(all, names, "{arch}: every entry once");
            assert_eq!(stages[0].0, "decoder_output_and_attention");
            assert_eq!(stages.last().unwrap().0, if arch == "resnet" { "encoder_stem" } else { "encoder_features_0" });
            let models = cascade(&model, &store);
            for (k, compared) in models.iter().enumerate() {
                for (j, (_, names)) in stages.iter().enumerate() {
                    for name in names.iter().filter(|n| !n.ends_with("num_batches_tracked")) {
                        let id = store.id(name).unwrap();
                        let changed = compared.store.value(id).data != store.value(id).data;
                        assert_eq!(changed, j <= k, "{arch}: {name} at stage {k} ({})", compared.key);
                    }
                }
            }
        }
    }

    /// The six-reason vocabulary's sentence for `reasons`, as a decoder writes it (no
    /// `<SOS>`, ending in `<EOS>`).
    fn written(vocab: &crate::data::reasons::Vocabulary, reasons: &[bool]) -> Vec<usize> {
        let tokens = vocab.encode(reasons);
        let end = tokens.iter().position(|&t| t == vocab.eos()).unwrap();
        tokens[1..=end].to_vec()
    }

    #[test]
    fn the_stages_are_the_decoder_top_down_then_the_encoders_modules_last_first() {
        let (_, store) = small("resnet");
        let stages = cascade_stages(&store);
        let keys: Vec<&str> = stages.iter().map(|(k, _)| k.as_str()).collect();
        assert_eq!(
            keys,
            [
                "decoder_output_and_attention",
                "decoder_lstm",
                "encoder_layer4",
                "encoder_layer3",
                "encoder_layer2",
                "encoder_layer1",
                "encoder_stem"
            ]
        );
        let decoder: Vec<&str> =
            store.entries().iter().map(|e| e.name.as_str()).filter(|n| n.starts_with("decoder.")).collect();
        let top: Vec<&str> = decoder
            .iter()
            .copied()
            .filter(|n| n.starts_with("decoder.out.") || n.starts_with("decoder.proj."))
            .collect();
        assert!(
            top.iter().any(|n| n.starts_with("decoder.out.")) && top.iter().any(|n| n.starts_with("decoder.proj."))
        );
        assert_eq!(stages[0].1, top);
        assert_eq!(stages[1].1.len(), decoder.len() - top.len());
        assert!(stages[1].1.iter().all(|n| n.starts_with("decoder.") && !top.contains(&n.as_str())));
        assert!(stages[2].1.iter().all(|n| n.starts_with("encoder.layer4.")));
        assert!(stages[6].1.iter().all(|n| !n.starts_with("encoder.layer")) && !stages[6].1.is_empty());
        let (_, store) = small("mobilenet_v2");
        let keys: Vec<String> = cascade_stages(&store).into_iter().map(|(k, _)| k).collect();
        // Depth 1: one block per stage, features.0 (the stem) to features.8 (the last 1×1).
        let features: Vec<String> = (0..9).rev().map(|i| format!("encoder_features_{i}")).collect();
        assert_eq!(keys[2..], features[..]);
    }

    #[test]
    fn each_cascade_model_says_what_it_randomized() {
        let (model, store) = small("resnet");
        let models = cascade(&model, &store);
        assert_eq!(models.len(), 7);
        let what: Vec<&str> = models.iter().map(|c| c.what.as_str()).collect();
        assert_eq!(what[0], "the decoder's output layer and attention projection randomized, and all above");
        assert_eq!(what[1], "the LSTM, word embedding, gate and initial state randomized, and all above");
        assert_eq!(what[2], "the encoder's layer4 randomized, and all above");
        assert_eq!(what[6], "the encoder's stem randomized, and all above");
        let (model, store) = small("mobilenet_v2");
        assert_eq!(cascade(&model, &store)[2].what, "the encoder's features.8 randomized, and all above");
    }

    #[test]
    fn two_maps_compare_by_rank_structure_and_largest_cell() {
        let g = (2, 2);
        let rising = [0.1f32, 0.2, 0.3, 0.4];
        let falling = [0.4f32, 0.3, 0.2, 0.1];
        let uniform = [0.25f32; 4];
        let (rho, ssim, top) = compare_maps(&rising, &rising, g);
        assert_eq!((rho, top), (1.0, true));
        assert!((ssim - 1.0).abs() < 1e-12, "{ssim}");
        // Reversed ranks: ρ = −1; the largest cells are 3 and 0.
        let (rho, _, top) = compare_maps(&rising, &falling, g);
        assert!((rho + 1.0).abs() < 1e-12, "{rho}");
        assert!(!top);
        // Uniform against uniform ranks alike; against a varying map, not at all. A
        // uniform map's largest cell is its first, as the falling map's is.
        assert_eq!(compare_maps(&uniform, &uniform, g).0, 1.0);
        let (rho, _, top) = compare_maps(&uniform, &falling, g);
        assert_eq!((rho, top), (0.0, true));
        assert!(!compare_maps(&uniform, &rising, g).2);
    }

    /// The trained model compared with itself: every word's map is its own, so each
    /// similarity is 1 on every frame, and the tally stops at its frame limit.
    #[test]
    fn the_trained_model_against_itself_is_identical_on_every_word_up_to_the_limit() {
        let (model, mut store) = small("mobilenet_v2");
        let vocab = crate::data::reasons::Vocabulary::new(crate::data::reasons::ReasonSet::Six);
        let mut rng = Rng::new(3);
        let frames = Tensor::from_vec([2, 3, 64, 96], (0..2 * 3 * 64 * 96).map(|_| rng.normal() as f32).collect());
        let tokens = vec![
            written(&vocab, &[true, false, false, false, false, true]),
            written(&vocab, &[false, false, true, false, false, false]),
        ];
        let own = {
            let mut tape = Tape::inference(&mut store);
            let x = tape.input(frames.clone());
            let features = model.encoder.features(&mut tape, x, false);
            score(&model.decoder, &mut tape, features, &tokens, &decode_config(&vocab, Attend::Model))
        };
        let words: usize = tokens.iter().map(Vec::len).sum();
        let itself = Compared { key: "itself".into(), what: "the trained model".into(), model, store };
        let mut tally = SanityTally::new(3, vec![itself], 0);
        tally.run(&frames, &own, &vocab);
        assert_eq!(tally.frames(), 2);
        tally.run(&frames, &own, &vocab);
        assert_eq!(tally.frames(), 3, "the third frame and no more");
        tally.run(&frames, &own, &vocab);
        assert_eq!(tally.frames(), 3);
        let f = &tally.frames[0];
        assert_eq!(f[0].spearman, (tokens[0].len() as f64, tokens[0].len() as f64));
        assert_eq!(f[1].top_cell, (tokens[1].len() as f64, tokens[1].len() as f64));
        assert_eq!(f[2].spearman.1, tokens[0].len() as f64);
        assert!((f[1].ssim.0 - f[1].ssim.1).abs() < 1e-9);
        let figures = tally.figures(&Bootstrap::default());
        assert_eq!(figures.randomized[0].spearman.value, 1.0);
        assert_eq!(figures.randomized[0].top_cell.count, words + tokens[0].len());
        assert_eq!((figures.band_low, figures.passes), (None, None));
    }

    /// A tally of made-up similarities: the rows split into randomized and references,
    /// the band is the lowest reference's interval, and a randomized model passes only
    /// strictly below it.
    #[test]
    fn a_randomized_model_passes_only_below_the_reference_band() {
        let (model, store) = small("mobilenet_v2");
        let tally = |spearman: &[f64], references: usize| {
            let compared = (0..spearman.len())
                .map(|i| Compared {
                    key: format!("m{i}"),
                    what: format!("model {i}"),
                    model: model.clone(),
                    store: store.clone(),
                })
                .collect();
            let mut t = SanityTally::new(20, compared, references);
            // 20 frames of two words each, every frame at the model's similarity.
            for (frames, &r) in t.frames.iter_mut().zip(spearman) {
                let f = FrameSimilarity { spearman: (2.0 * r, 2.0), ssim: (r, 2.0), top_cell: (1.0, 2.0) };
                frames.extend(std::iter::repeat_n(f, 20));
            }
            t.figures(&Bootstrap { resamples: 200, seed: 7 })
        };
        let f = tally(&[0.1, 0.2, 0.9, 0.8], 2);
        assert_eq!(f.frames, 20);
        let keys = |rows: &[SanityRow]| rows.iter().map(|r| r.key.clone()).collect::<Vec<_>>();
        assert_eq!(keys(&f.randomized), ["m0", "m1"]);
        assert_eq!(keys(&f.references), ["m2", "m3"]);
        assert!((f.randomized[1].spearman.value - 0.2).abs() < 1e-12);
        assert!((f.randomized[1].ssim.value - 0.1).abs() < 1e-12);
        assert_eq!(f.randomized[1].top_cell.value, 0.5);
        assert_eq!(f.randomized[1].spearman.count, 40);
        let low = f.references[1].spearman.ci95.unwrap()[0];
        assert!((low - 0.8).abs() < 1e-12, "{low}");
        assert_eq!((f.band_low, f.passes), (Some(low), Some(true)));
        assert!(f.verdict().starts_with("Sanity checks pass"), "{}", f.verdict());
        assert!(f
            .verdict()
            .contains("the band starts at Spearman 0.80; the most similar randomized model is m1 (Spearman 0.20)"));
        let table = f.table();
        assert!(table.starts_with("sanity checks on 20 frames"));
        assert_eq!(table.lines().count(), 2 + 4);
        assert!(table.lines().nth(3).unwrap().starts_with("m1 "), "{table}");
        // At the band's lower end exactly: not below it.
        let f = tally(&[0.1, 0.8, 0.9, 0.8], 2);
        assert_eq!(f.passes, Some(false));
        assert!(f.verdict().starts_with("Sanity checks fail"), "{}", f.verdict());
        assert!(f.verdict().contains("(the band starts at Spearman 0.80; m1 (Spearman 0.80))"), "{}", f.verdict());
        // One reference: the band is its interval alone.
        let f = tally(&[0.1, 0.2, 0.9], 1);
        assert_eq!((keys(&f.randomized).len(), f.passes), (2, Some(true)));
        // No reference: nothing to judge against.
        let f = tally(&[0.1, 0.2], 0);
        assert_eq!((f.randomized.len(), f.band_low, f.passes), (2, None, None));
        assert!(f.verdict().contains("without an independently trained reference model"));
    }
}
