//! `ria audit`: is an explanation faithful? Three families of figures, each defined with
//! its source in docs/explain.md:
//!
//! 1. Grounding (needs reason masks): pointing game and attention mass inside the mask,
//!    pooled per reason and per word (eval/grounding.rs), over the correctly generated
//!    reasons and with the ground-truth sentence teacher-forced.
//! 2. Decoding interventions (no masks needed): the sentence decoded again with the
//!    attention uniform, permuted across regions, or with a zero context
//!    (`models::Attend`): reasons F1 and each reason's log-probability, against the
//!    model's own attention.
//! 3. Pixel interventions (pixels.rs): a generated reason's most attended cells (the
//!    fewest holding half its pooled attention) replaced by the frame's mean colour,
//!    against as many random cells: the share of reasons that disappear; and deletion
//!    curves (cells removed in attention order vs random order).
//!
//! One batch of frames at a time: load, encode once, decode, then every intervention on
//! the same encoded regions; the pixel interventions encode their modified frames.

mod bars;
mod counterfactual;
mod estimate;
mod imputation;
mod methods;
mod operators;
mod pixels;
mod report;
mod road;
mod robustness;
mod runs;
mod sanity;
#[cfg(test)]
mod tests;
mod verdict;

pub use bars::{WARNED_CAP, WARNED_OPEN};
pub use counterfactual::figures::{CounterfactualFigures, ReasonCounterfactual};
pub use counterfactual::ShownCounterfactual;
pub use estimate::Estimate;
pub use methods::{MethodFigures, MethodScores};
pub use pixels::{DeletionFigures, PixelFigures};
pub use report::{AuditReport, DecodingFigures, ReasonAudit};
pub use road::RoadFigures;
pub use robustness::{RobustnessFigures, ShiftFigures};
pub use sanity::{SanityFigures, SanityRow};
pub use verdict::{capped, words as test_words, Decider, Validity, VALIDITY};

use crate::data::bddoia::Sample;
use crate::data::loader::load_images;
use crate::data::masks::{mask_bit, ReasonMasks};
use crate::data::reasons::Vocabulary;
use crate::data::synthetic::Scene;
use crate::describe::{decode_config, DescribeOptions, Explanation};
use crate::error::Result;
use crate::eval::grounding::{mean_map, GroundingTally};
use crate::eval::report::add_generated_grounding;
use crate::eval::stats::Bootstrap;
use crate::models::decode::{score, Sentence};
use crate::models::{Attend, RiaModel};
use crate::params::ParamStore;
use crate::tape::{Tape, Var};
use counterfactual::CounterfactualTally;
use methods::MethodTally;
use pixels::PixelTally;
use report::{DecodingTally, ImageAudit};
use robustness::RobustnessTally;
use std::collections::HashMap;

/// How the audit runs.
#[derive(Clone, Debug, PartialEq)]
pub struct AuditConfig {
    /// Frames encoded together.
    pub batch: usize,
    /// Seeds the permutation of `Attend::Permuted` and every random choice of cells.
    pub seed: u64,
    /// Points of each deletion curve after the first (the cells removed at point i are
    /// round(i·S / steps)); at most S.
    pub deletion_steps: usize,
    /// The masked cells are the fewest, most attended first, holding this share of a
    /// reason's pooled attention (0.5: half, the documented test).
    pub mask_share: f64,
    /// The intervals' resamples over frames.
    pub bootstrap: Bootstrap,
    /// The explanation methods are compared on this many of the first frames (0: not
    /// compared).
    pub methods_frames: usize,
    /// Points of each integrated-gradients path.
    pub ig_steps: usize,
    /// The sanity checks run on this many of the first frames (0: not run).
    pub sanity_frames: usize,
    /// The robustness section's shifts (robustness.rs; empty: not run). They film the
    /// audited scenes again, so they need the data set's scenes.
    pub shifts: Vec<crate::data::synthetic::Shift>,
    /// ROAD on the attention of this many of the first frames (road.rs; 0: not run).
    pub road_frames: usize,
    /// Audit uniform maps in place of each reason's pooled attention: an explanation that
    /// says nothing, for showing which tests can tell it from the attention (the decisions
    /// and the word maps stay the model's).
    pub uniform_maps: bool,
}

impl Default for AuditConfig {
    fn default() -> Self {
        AuditConfig {
            batch: 16,
            seed: 2022,
            deletion_steps: 16,
            mask_share: 0.5,
            bootstrap: Bootstrap::default(),
            methods_frames: 100,
            ig_steps: 32,
            sanity_frames: 100,
            shifts: Vec::new(),
            road_frames: 100,
            uniform_maps: false,
        }
    }
}

/// What the audit reads besides the frames.
#[derive(Default)]
pub struct AuditInputs<'a> {
    /// The scenes of a synthetic data set by file name (`data::synthetic::load_scenes`):
    /// with them the audit renders each frame's counterfactuals.
    pub scenes: Option<&'a HashMap<String, Scene>>,
    /// The data set's folder, named where its scenes are missing.
    pub data: Option<&'a std::path::Path>,
    /// The audited model's training-frame statistics (`crate::familiarity`): each frame
    /// unlike them is warned, and the report counts them.
    pub familiarity: Option<&'a crate::familiarity::Familiarity>,
    /// Independently trained models of the same setup (their names and weights): the
    /// sanity checks' reference band.
    pub references: Vec<(String, RiaModel, ParamStore<f32>)>,
    /// A model trained on permuted labels: the data randomization check.
    pub label_randomized: Option<(String, RiaModel, ParamStore<f32>)>,
    /// Told of each batch of frames audited.
    pub progress: Option<&'a dyn crate::progress::Progress>,
}

/// The checkpoints the sanity checks compare with, loaded, each with its path.
pub fn load_models(paths: &[std::path::PathBuf]) -> Result<Vec<(String, RiaModel, ParamStore<f32>)>> {
    paths
        .iter()
        .map(|p| {
            let (m, s) = RiaModel::load(p)?;
            Ok((p.display().to_string(), m, s))
        })
        .collect()
}

/// The sanity checks' models: the cascade, then the label-randomized model, then the
/// references; each must write the same words over the same grid from the same frames.
fn sanity_comparisons(
    model: &RiaModel,
    store: &ParamStore<f32>,
    inputs: &mut AuditInputs<'_>,
) -> Result<(Vec<sanity::Compared>, usize)> {
    let mut compared = sanity::cascade(model, store);
    let check = |name: &str, other: &RiaModel| -> Result<()> {
        let (a, b) = (&model.cfg, &other.cfg);
        if (a.image_h, a.image_w) != (b.image_h, b.image_w)
            || a.feature_size() != b.feature_size()
            || a.tokens != b.tokens
        {
            return Err(crate::error::Error::new(format!(
                "{name}: its input {}×{}, grid {:?} and vocabulary must be the audited model's ({}×{}, grid {:?}) for its maps to be compared",
                b.image_h,
                b.image_w,
                b.feature_size(),
                a.image_h,
                a.image_w,
                a.feature_size()
            )));
        }
        Ok(())
    };
    if let Some((name, m, s)) = inputs.label_randomized.take() {
        check(&name, &m)?;
        compared.push(sanity::Compared {
            key: "label_randomized".into(),
            what: format!("trained on permuted labels ({name})"),
            model: m,
            store: s,
        });
    }
    let references = std::mem::take(&mut inputs.references);
    let count = references.len();
    for (k, (name, m, s)) in references.into_iter().enumerate() {
        check(&name, &m)?;
        compared.push(sanity::Compared {
            key: format!("reference_{}", k + 1),
            what: format!("trained independently ({name})"),
            model: m,
            store: s,
        });
    }
    Ok((compared, count))
}

/// How many frames' counterfactuals the report shows.
pub const SHOWN_COUNTERFACTUALS: usize = 6;

/// The three decoding interventions, in report order.
pub const DECODING: [(&str, Attend); 3] =
    [("uniform", Attend::Uniform), ("permuted", Attend::Permuted(0)), ("zero_context", Attend::ZeroContext)];

/// One generated reason of one frame, as the pixel interventions and the report see it.
#[derive(Clone, Debug)]
pub struct GeneratedReason {
    pub reason: usize,
    pub span: std::ops::Range<usize>,
    /// The mean of its words' attention maps: [S].
    pub pooled: Vec<f32>,
    /// Σ log p of its words in the generated sentence.
    pub log_prob: f64,
}

/// Every tally of the audit, filled batch by batch.
struct Tallies {
    names: Vec<String>,
    grid: (usize, usize),
    generated: GroundingTally,
    teacher_forced: GroundingTally,
    any_mask: bool,
    base: DecodingTally,
    decoding: Vec<DecodingTally>,
    pixel: PixelTally,
    counterfactual: Option<CounterfactualTally>,
    operators: operators::OperatorTally,
    robustness: Option<RobustnessTally>,
    road: Option<road::RoadTally>,
    methods: Option<MethodTally>,
    sanity: Option<sanity::SanityTally>,
    images: Vec<ImageAudit>,
}

impl Tallies {
    /// Empty tallies for `frames` frames: each section's, where `cfg` and `inputs` ask
    /// for it.
    fn new(
        model: &RiaModel,
        vocab: &Vocabulary,
        cfg: &AuditConfig,
        inputs: &AuditInputs<'_>,
        sanity: Option<sanity::SanityTally>,
        frames: usize,
    ) -> Self {
        let names: Vec<String> = vocab.set.phrases().iter().map(|s| s.to_string()).collect();
        let grid = model.cfg.feature_size();
        Tallies {
            generated: GroundingTally::new(names.len()),
            teacher_forced: GroundingTally::new(names.len()),
            any_mask: false,
            base: DecodingTally::new(names.len()),
            decoding: DECODING.iter().map(|_| DecodingTally::new(names.len())).collect(),
            pixel: PixelTally::new(names.len(), grid.0 * grid.1, cfg.deletion_steps, cfg.mask_share),
            counterfactual: inputs.scenes.map(|_| CounterfactualTally::new(SHOWN_COUNTERFACTUALS)),
            operators: Default::default(),
            robustness: (!cfg.shifts.is_empty()).then(|| RobustnessTally::new(&cfg.shifts)),
            road: (cfg.road_frames > 0).then(road::RoadTally::default),
            methods: (cfg.methods_frames > 0)
                .then(|| MethodTally::new(cfg.methods_frames, cfg.ig_steps, cfg.deletion_steps, cfg.seed)),
            sanity,
            images: Vec::with_capacity(frames),
            names,
            grid,
        }
    }
}

/// Audits a model on labelled frames.
pub fn audit(
    model: &RiaModel,
    store: &mut ParamStore<f32>,
    samples: &[Sample],
    vocab: &Vocabulary,
    cfg: &AuditConfig,
    mut inputs: AuditInputs<'_>,
) -> Result<AuditReport> {
    if !cfg.shifts.is_empty() && inputs.scenes.is_none() {
        return Err(crate::error::Error::new(
            "--shifts films the audited scenes again under each shift, and this data set has no scenes.jsonl (only generated data sets keep their scenes): drop --shifts",
        ));
    }
    let sanity = if cfg.sanity_frames > 0 {
        let (compared, references) = sanity_comparisons(model, store, &mut inputs)?;
        Some(sanity::SanityTally::new(cfg.sanity_frames, compared, references))
    } else {
        None
    };
    let mut t = Tallies::new(model, vocab, cfg, &inputs, sanity, samples.len());
    let mut done = 0;
    for (chunk_index, chunk) in samples.chunks(cfg.batch.max(1)).enumerate() {
        audit_batch(model, store, vocab, cfg, &inputs, chunk, chunk_index * cfg.batch.max(1), &mut t)?;
        done += chunk.len();
        if let Some(p) = inputs.progress {
            p.advance("frames", done, samples.len());
        }
    }
    let grounding = t.any_mask.then(|| {
        let (mut generated, mut forced) = (t.generated.summary(&t.names), t.teacher_forced.summary(&t.names));
        generated.attach_intervals(&cfg.bootstrap);
        forced.attach_intervals(&cfg.bootstrap);
        (generated, forced)
    });
    let counterfactual = t.counterfactual.as_ref().map(|c| {
        let mut figures = c.figures(&t.names, &cfg.bootstrap);
        figures.operator_agreement = t.operators.figures(&cfg.bootstrap);
        (figures, c.shown())
    });
    let counterfactual_not_available = inputs.scenes.is_none().then(|| {
        let folder = inputs.data.map_or("the data set".to_string(), |d| d.display().to_string());
        format!("{folder} has no scenes.jsonl (only generated scenes can be re-rendered without their causes)")
    });
    let cf_frames = t.counterfactual.as_ref().map(|c| &c.frames[..]);
    let methods = t.methods.as_ref().filter(|m| m.frames() > 0).map(|m| m.figures(&cfg.bootstrap, cf_frames));
    let sanity = t.sanity.as_ref().filter(|s| s.frames() > 0).map(|s| s.figures(&cfg.bootstrap));
    let robustness = t.robustness.as_ref().map(|r| r.figures(&t.names, &cfg.bootstrap));
    let road = t.road.as_ref().filter(|r| r.frames() > 0).map(|r| r.figures(&cfg.bootstrap));
    let parts = report::Parts {
        road,
        robustness,
        grounding,
        decoding: &t.decoding,
        pixel: &t.pixel,
        bootstrap: &cfg.bootstrap,
        counterfactual,
        counterfactual_not_available,
        methods,
        sanity,
    };
    let mut report = AuditReport::assemble(&t.names, samples.len(), &t.base, parts, t.images);
    report.warned_frames = Some(report.per_image.iter().filter(|i| i.warning.is_some()).count());
    if let Some(n) = report.warned_frames.filter(|&n| n > 0) {
        report.verdict.lines.push(format!(
            "{n} of the {} frames are warned: unlike the frames the model was trained on, or with an explanation that small changes of the image change (each frame's warning is in per_image); their explanations say little, whatever the figures above.",
            report.images
        ));
    }
    Ok(report)
}

/// One batch of frames (the first is frame `first` of the audited set): decoded, judged
/// on its masks, decoded under each intervention, then its pixels changed, then its
/// counterfactuals rendered.
#[allow(clippy::too_many_arguments)]
fn audit_batch(
    model: &RiaModel,
    store: &mut ParamStore<f32>,
    vocab: &Vocabulary,
    cfg: &AuditConfig,
    inputs: &AuditInputs<'_>,
    chunk: &[Sample],
    first: usize,
    t: &mut Tallies,
) -> Result<()> {
    let refs: Vec<&Sample> = chunk.iter().collect();
    let frames = load_images(&refs, model.cfg.image_h, model.cfg.image_w)?;
    let masks: Vec<Option<ReasonMasks>> = crate::data::loader::load_masks(&refs)?;
    let mut tape = Tape::inference(store);
    let x = tape.input(frames.clone());
    let features = model.encoder.features(&mut tape, x, false);
    let own = model.describe_features(&mut tape, features, vocab, &DescribeOptions::default());
    let labels: Vec<Vec<usize>> = chunk.iter().map(|s| label_tokens(vocab, &s.reasons)).collect();
    let truth = score(&model.decoder, &mut tape, features, &labels, &decode_config(vocab, Attend::Model));
    for (k, sample) in chunk.iter().enumerate() {
        t.base.add(&own[k], &sample.reasons, None, vocab);
        let Some(m) = &masks[k] else { continue };
        t.any_mask = true;
        add_generated_grounding(&mut t.generated, first + k, m, vocab, &own[k].sentence, &sample.reasons, t.grid);
        add_teacher_forced_grounding(&mut t.teacher_forced, first + k, m, vocab, &truth[k], t.grid);
    }
    for ((_, attend), tally) in DECODING.iter().zip(&mut t.decoding) {
        let attend = match attend {
            Attend::Permuted(_) => Attend::Permuted(cfg.seed),
            other => *other,
        };
        decoding_intervention(model, &mut tape, features, vocab, attend, &own, chunk, tally);
    }
    drop(tape);
    let mut reasons: Vec<Vec<GeneratedReason>> = own.iter().map(|e| generated_reasons(vocab, &e.sentence)).collect();
    if cfg.uniform_maps {
        for g in reasons.iter_mut().flatten() {
            let s = g.pooled.len();
            g.pooled = vec![1.0 / s as f32; s];
        }
    }
    if let (Some(tally), Some(scenes)) = (t.counterfactual.as_mut(), inputs.scenes) {
        let frame_scenes = counterfactual::scenes_of(chunk, scenes)?;
        tally.run(model, store, vocab, chunk, &frame_scenes, &own, &reasons, cfg.batch)?;
        let drops: Vec<&[Vec<f64>]> =
            tally.frames[tally.frames.len() - chunk.len()..].iter().map(|f| &f.object_drop[..]).collect();
        let sentences: Vec<Sentence> = own.iter().map(|e| e.sentence.clone()).collect();
        let seeds: Vec<u64> = chunk.iter().map(|s| crate::stability::seed_of(&s.image)).collect();
        let op = &mut t.operators;
        op.run(model, store, vocab, &frames, &sentences, &reasons, &frame_scenes, &drops, &seeds, cfg.batch)?;
        if let Some(r) = t.robustness.as_mut() {
            r.run(model, store, vocab, chunk, &frame_scenes, &own, &reasons, inputs.familiarity, cfg.batch)?;
        }
    }
    let seeds: Vec<u64> = chunk.iter().map(|s| crate::stability::seed_of(&s.image)).collect();
    let warnings = crate::stability::warnings(model, store, vocab, inputs.familiarity, &frames, &own, &seeds);
    let sentences: Vec<Sentence> = own.into_iter().map(|e| e.sentence).collect();
    if let Some(r) = t.road.as_mut() {
        let take = cfg.road_frames.saturating_sub(first).min(chunk.len());
        let targets = road_targets(&sentences[..take], &reasons[..take], first, cfg.seed);
        r.run(model, store, vocab, &frames, &targets, first, cfg.batch)?;
    }
    if let Some(s) = t.sanity.as_mut() {
        s.run(&frames, &sentences, vocab);
    }
    if let Some(m) = t.methods.as_mut() {
        let truth = chunk.iter().map(|s| &s.reasons[..]).collect();
        let batch = methods::Batch { frames: &frames, sentences: &sentences, reasons: &reasons, masks: &masks, truth };
        m.run(model, store, vocab, &batch, cfg.batch)?;
    }

    let per_image = t.pixel.run(model, store, vocab, &frames, &sentences, &reasons, first, cfg)?;
    for (k, (sample, warning)) in chunk.iter().zip(warnings).enumerate() {
        let mut image =
            ImageAudit::new(sample, vocab, &sentences[k], &reasons[k], &per_image[k], masks[k].as_ref(), t.grid);
        image.warning = warning;
        t.images.push(image);
    }
    Ok(())
}

/// ROAD's targets: every generated reason of the frames with its pooled attention, its
/// noise stream named by the frame's place in the audit (`first` + k) and the reason's.
pub(crate) fn road_targets<'a>(
    sentences: &'a [Sentence],
    reasons: &'a [Vec<GeneratedReason>],
    first: usize,
    seed: u64,
) -> Vec<road::Target<'a>> {
    let mut targets = Vec::new();
    for (k, (s, rs)) in sentences.iter().zip(reasons).enumerate() {
        for (j, g) in rs.iter().enumerate() {
            let stream = road_stream(seed, first + k, j);
            targets.push(road::Target { frame: k, tokens: &s.tokens, span: g.span.clone(), map: &g.pooled, stream });
        }
    }
    targets
}

/// The imputation noise's stream of generated reason `j` of frame `frame` of the audit.
pub(crate) fn road_stream(seed: u64, frame: usize, j: usize) -> u64 {
    seed ^ (frame as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15) ^ (j as u64 + 1).wrapping_mul(0xD6E8_FEB8_6659_FD93)
}

/// A label as the sentence teacher forcing scores: without `<SOS>`, up to its `<EOS>`.
fn label_tokens(vocab: &Vocabulary, reasons: &[bool]) -> Vec<usize> {
    let label = vocab.encode(reasons);
    let end = label.iter().position(|&t| t == vocab.eos()).map_or(label.len(), |p| p + 1);
    label[1..end].to_vec()
}

/// Every reason of the ground-truth sentence whose mask exists, judged with the attention
/// the decoder writes its words with when the sentence is teacher-forced.
fn add_teacher_forced_grounding(
    tally: &mut GroundingTally,
    frame: usize,
    masks: &ReasonMasks,
    vocab: &Vocabulary,
    scored: &Sentence,
    grid: (usize, usize),
) {
    for (r, span) in vocab.reason_spans(&scored.tokens) {
        let Some(bit) = mask_bit(vocab.set, r).filter(|&b| masks.has(b)) else { continue };
        let maps: Vec<&[f32]> = scored.attention[span].iter().map(Vec::as_slice).collect();
        tally.add(frame, r, &maps, &masks.cell_shares(bit, grid.0, grid.1));
    }
}

/// The reasons a sentence states, each with its pooled attention and log-probability.
pub fn generated_reasons(vocab: &Vocabulary, sentence: &Sentence) -> Vec<GeneratedReason> {
    vocab
        .reason_spans(&sentence.tokens)
        .into_iter()
        .map(|(reason, span)| {
            let maps: Vec<&[f32]> = sentence.attention[span.clone()].iter().map(Vec::as_slice).collect();
            GeneratedReason {
                reason,
                pooled: mean_map(&maps),
                log_prob: sentence.log_probs[span.clone()].iter().sum(),
                span,
            }
        })
        .collect()
}

/// One decoding intervention on one batch: decoded again (for F1) and the generated
/// sentences scored again (for each reason's log-probability), attending as `attend` says.
#[allow(clippy::too_many_arguments)]
fn decoding_intervention(
    model: &RiaModel,
    tape: &mut Tape<'_, f32>,
    features: Var,
    vocab: &Vocabulary,
    attend: Attend,
    own: &[Explanation],
    chunk: &[Sample],
    tally: &mut DecodingTally,
) {
    let redecoded = model.describe_features(tape, features, vocab, &DescribeOptions { attend, ..Default::default() });
    let tokens: Vec<Vec<usize>> = own.iter().map(|e| e.sentence.tokens.clone()).collect();
    let rescored = score(&model.decoder, tape, features, &tokens, &decode_config(vocab, attend));
    for (k, sample) in chunk.iter().enumerate() {
        tally.add(&redecoded[k], &sample.reasons, Some((&own[k].sentence, &rescored[k])), vocab);
    }
}

/// A small model for the audit's unit tests: ResNet50's layout at width 8 with one block
/// per stage, or MobileNetV2 at width 0.25 and depth 1; 64 × 96 frames, the six reasons.
/// Every value is moved off its initializer's, as training would.
#[cfg(test)]
pub(crate) fn small_model(arch: &str) -> (RiaModel, ParamStore<f32>) {
    let encoder = match arch {
        "resnet" => crate::models::EncoderConfig::ResNet(crate::models::ResNetConfig {
            layers: [1, 1, 1, 1],
            width: 8,
            output_stride: 32,
        }),
        _ => crate::models::EncoderConfig::from_arch("mobilenet_v2", Some(0.25), Some(1)).unwrap(),
    };
    let cfg = crate::models::ModelConfig {
        encoder,
        hidden: 8,
        embed: 4,
        gate: true,
        init_state: Default::default(),
        tokens: crate::data::reasons::Vocabulary::new(crate::data::reasons::ReasonSet::Six).tokens,
        image_h: 64,
        image_w: 96,
    };
    let mut store = ParamStore::new();
    let model = RiaModel::new(&mut store, cfg, &mut crate::rng::Rng::new(1));
    // "Trained": every value moved away from any initializer's.
    let mut rng = crate::rng::Rng::new(2);
    for e in store.entries_mut() {
        e.value.data.iter_mut().for_each(|v| *v += rng.uniform(0.1, 0.2) as f32);
    }
    (model, store)
}
