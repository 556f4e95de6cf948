//! The audit end to end on the shipped demo model and four generated test frames, and
//! the checks on the sanity checks' models.

use super::*;
use crate::data::bddoia::{load_split, LoadOptions};
use crate::data::reasons::ReasonSet;
use crate::data::synthetic::{generate_into, load_scenes, GenerateConfig};
use crate::tensor::Tensor;
use std::path::{Path, PathBuf};
use std::sync::OnceLock;

/// 30 generated scenes of the demo's size (128 × 224), made once for this test binary.
pub(super) fn data() -> &'static Path {
    static DATA: OnceLock<PathBuf> = OnceLock::new();
    DATA.get_or_init(|| {
        let dir = std::env::temp_dir().join(format!("ria-audit-test-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        let cfg = GenerateConfig {
            count: 30,
            seed: 5,
            width: 224,
            height: 128,
            overwrite: false,
            counterfactuals: false,
            twins: false,
            preset: Default::default(),
            vary_camera: false,
            shift: None,
        };
        generate_into(&dir, &cfg).expect("generate");
        dir
    })
}

pub(super) fn shipped(name: &str) -> (String, RiaModel, ParamStore<f32>) {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("weights").join(name);
    let (m, s) = RiaModel::load(&path).expect("the shipped weights");
    (name.to_string(), m, s)
}

/// The first two generated test frames, normalized [2, 3, 128, 224].
pub(super) fn two_frames() -> Tensor<f32> {
    let opts = LoadOptions { set: ReasonSet::Six, missing_images: Default::default(), require_reason: true };
    let samples = load_split(data(), "test", &opts).unwrap().samples;
    let refs: Vec<&Sample> = samples[..2].iter().collect();
    load_images(&refs, 128, 224).unwrap()
}

/// Frame `b` of `two_frames`, as a batch of one.
pub(super) fn frame_of(frames: &Tensor<f32>, b: usize) -> Tensor<f32> {
    let len = 3 * 128 * 224;
    Tensor::from_vec([1, 3, 128, 224], frames.data[b * len..(b + 1) * len].to_vec())
}

/// The deletion and insertion curves' points on the demo's 4 × 7 grid at three steps:
/// n = 0, 9, 19, 28 cells.
pub(super) const FRACTIONS: [f64; 4] = [0.0, 9.0 / 28.0, 19.0 / 28.0, 1.0];

/// The area under a curve sampled at `FRACTIONS`, by trapezoids.
pub(super) fn trapezoids(p: &[f64]) -> f64 {
    let x = FRACTIONS;
    (1..4).map(|k| (x[k] - x[k - 1]) * (p[k] + p[k - 1]) / 2.0).sum()
}

/// Each frame's sentence for `labels`, teacher-forced: as a decoder writes it (no
/// `<SOS>`, ending in `<EOS>`), with its scores and attention on that frame.
pub(super) fn labels_scored(
    model: &RiaModel,
    store: &mut ParamStore<f32>,
    frames: &Tensor<f32>,
    labels: &[[bool; 6]],
) -> Vec<Sentence> {
    let vocab = Vocabulary::new(ReasonSet::Six);
    let tokens: Vec<Vec<usize>> = labels.iter().map(|l| label_tokens(&vocab, l)).collect();
    let mut tape = Tape::inference(store);
    let x = tape.input(frames.clone());
    let features = model.encoder.features(&mut tape, x, false);
    score(&model.decoder, &mut tape, features, &tokens, &decode_config(&vocab, Attend::Model))
}

/// The demo model's audit of the first four test frames, `batch` at a time; the sanity
/// checks on the first three, the post-hoc methods on the first two.
fn demo_audit(batch: usize) -> (Vec<Sample>, AuditReport) {
    let opts = LoadOptions { set: ReasonSet::Six, missing_images: Default::default(), require_reason: true };
    let mut samples = load_split(data(), "test", &opts).unwrap().samples;
    samples.truncate(4);
    let scenes = load_scenes(data()).unwrap().expect("scenes.jsonl");
    let (_, model, mut store) = shipped("demo.safetensors");
    let vocab = Vocabulary::new(ReasonSet::Six);
    let cfg = AuditConfig {
        batch,
        deletion_steps: 3,
        bootstrap: Bootstrap { resamples: 100, seed: 2022 },
        methods_frames: 2,
        ig_steps: 2,
        sanity_frames: 3,
        ..AuditConfig::default()
    };
    let inputs = AuditInputs {
        scenes: Some(&scenes),
        references: vec![shipped("demo-reference.safetensors")],
        label_randomized: Some(shipped("demo-permuted.safetensors")),
        data: None,
        familiarity: None,
        progress: None,
    };
    let report = audit(&model, &mut store, &samples, &vocab, &cfg, inputs).unwrap();
    (samples, report)
}

/// Two JSON values equal up to float rounding (relative 1e-6).
fn close(a: &serde_json::Value, b: &serde_json::Value, at: &str) {
    use serde_json::Value;
    match (a, b) {
        (Value::Number(x), Value::Number(y)) if x.is_f64() || y.is_f64() => {
            let (x, y) = (x.as_f64().unwrap(), y.as_f64().unwrap());
            assert!((x - y).abs() <= 1e-6 * x.abs().max(y.abs()).max(1.0), "{at}: {x} against {y}");
        }
        (Value::Array(x), Value::Array(y)) => {
            assert_eq!(x.len(), y.len(), "{at}");
            x.iter().zip(y).enumerate().for_each(|(i, (x, y))| close(x, y, &format!("{at}[{i}]")));
        }
        (Value::Object(x), Value::Object(y)) => {
            assert_eq!(x.keys().collect::<Vec<_>>(), y.keys().collect::<Vec<_>>(), "{at}");
            x.iter().for_each(|(k, v)| close(v, &y[k], &format!("{at}.{k}")));
        }
        _ => assert_eq!(a, b, "{at}"),
    }
}

/// Every section is there, over the frames it is for, and the figures do not depend on
/// how the frames are batched: each frame keeps its own index (its random cells, its
/// place in the intervals) whichever batch it is in.
#[test]
fn the_audit_covers_its_frames_in_every_section_whatever_the_batch() {
    let (samples, whole) = demo_audit(4);
    assert_eq!((whole.images, whole.per_image.len()), (4, 4));
    let names: Vec<&str> = whole.per_image.iter().map(|i| i.file_name.as_str()).collect();
    assert_eq!(names, samples.iter().map(|s| s.file_name.as_str()).collect::<Vec<_>>());
    // The demo model writes every reason of these frames (its test F1 is 0.997).
    let labelled: usize = samples.iter().map(|s| s.reasons.iter().filter(|&&r| r).count()).sum();
    assert_eq!(whole.reasons_f1, 1.0);
    assert_eq!(whole.generated_reasons, labelled);
    let g = whole.grounding.as_ref().expect("the frames have masks");
    assert_eq!((g.generated.overall.count, g.teacher_forced.overall.count), (labelled, labelled));
    // Each judgement is filed under its own frame (the intervals resample frames).
    for grounding in [&g.generated, &g.teacher_forced] {
        let frames: std::collections::BTreeSet<usize> = grounding.instances.iter().map(|i| i.frame).collect();
        assert_eq!(frames, (0..4).collect(), "every test frame has a reason");
    }
    // Three points of the deletion curves on the 4 × 7 grid: 9, 19 and 28 cells.
    assert_eq!(whole.deletion.fractions, FRACTIONS);
    // Each intervention decodes again under its own attention: none leaves F1 at 1.
    let iv = &whole.interventions;
    for (name, d) in [("uniform", &iv.uniform), ("permuted", &iv.permuted), ("zero context", &iv.zero_context)] {
        assert!(d.reasons_f1 < 1.0 && d.f1_drop > 0.0 && d.log_prob_drop > 0.0, "{name}: {d:?}");
        assert_eq!(d.count, labelled, "{name}: the model's own reasons, rescored");
    }
    assert_eq!(iv.masked_pixels.count, labelled);
    let cf = whole.counterfactual.as_ref().expect("scenes given");
    assert_eq!((cf.frames, cf.flip_rate.count), (4, labelled));
    // Measured on these frames: every reason goes with its cause, nothing else moves, the
    // reason's log-probability falls, and its attention leaves the emptied region.
    assert_eq!((cf.flip_rate.value, cf.collateral_flip_rate.value, cf.invariance_flip_rate.value), (1.0, 0.0, 0.0));
    assert!(cf.invariance_flip_rate.count > 0 && cf.moved_far_flip_rate.count > 0);
    assert!(cf.log_prob_drop.value > 1.0, "{:?}", cf.log_prob_drop);
    assert!(cf.attention_in_region_before.value > 2.0 * cf.attention_in_region_after.value);
    assert!(cf.attention_spearman.value > 0.6 && cf.attention_spearman.count > 0, "{:?}", cf.attention_spearman);
    let shown: std::collections::BTreeSet<&str> =
        whole.shown_counterfactuals.iter().map(|c| c.file_name.as_str()).collect();
    assert_eq!(shown.len(), 4, "the first {SHOWN_COUNTERFACTUALS} frames' counterfactuals are kept for the report");
    assert!(whole
        .shown_counterfactuals
        .iter()
        .all(|c| c.explanation.reasons[c.reason] != c.original.reasons[c.reason]));
    assert_eq!(whole.methods.as_ref().expect("methods on 2 frames").frames, 2);
    let sanity = whole.sanity.as_ref().expect("sanity checks on 3 frames");
    assert_eq!(sanity.frames, 3);
    let keys: Vec<&str> = sanity.randomized.iter().map(|r| r.key.as_str()).collect();
    assert_eq!((keys[0], *keys.last().unwrap()), ("decoder_output_and_attention", "label_randomized"));
    assert_eq!(sanity.references.len(), 1);
    assert!(sanity.band_low.is_some(), "a reference: a band to judge against");
    assert_eq!(sanity.passes, None, "on 3 frames the checks cannot be judged");
    assert!(sanity.verdict().contains("3 frames, and a verdict needs at least 19"), "{}", sanity.verdict());
    // Three frames then one: the same report.
    let (_, other) = demo_audit(3);
    close(&serde_json::to_value(&whole).unwrap(), &serde_json::to_value(&other).unwrap(), "batch 3");
}

/// A small model as `small_model` makes it, with another input size, output stride or
/// reason set.
fn variant(h: usize, w: usize, stride: usize, set: ReasonSet) -> (RiaModel, ParamStore<f32>) {
    let (model, _) = small_model("mobilenet_v2");
    let mut cfg = model.cfg.clone();
    cfg.encoder =
        crate::models::EncoderConfig::from_arch_with_stride("mobilenet_v2", Some(0.25), Some(1), stride).unwrap();
    (cfg.image_h, cfg.image_w) = (h, w);
    cfg.tokens = Vocabulary::new(set).tokens;
    let mut store = ParamStore::new();
    let model = RiaModel::new(&mut store, cfg, &mut crate::rng::Rng::new(5));
    (model, store)
}

/// A compared model must see the same input, on the same grid, with the same words;
/// each of the three differences alone is refused, naming the model.
#[test]
fn a_sanity_model_of_another_input_grid_or_vocabulary_is_refused() {
    let (model, store) = small_model("mobilenet_v2");
    let same = variant(64, 96, 32, ReasonSet::Six);
    let mut inputs = AuditInputs {
        references: vec![("r1".into(), same.0.clone(), same.1.clone()), ("r2".into(), same.0.clone(), same.1.clone())],
        label_randomized: Some(("p".into(), same.0, same.1)),
        ..Default::default()
    };
    let (compared, references) = sanity_comparisons(&model, &store, &mut inputs).unwrap();
    let stages = sanity::cascade_stages(&store).len();
    let keys: Vec<&str> = compared.iter().map(|c| c.key.as_str()).collect();
    assert_eq!(references, 2);
    assert_eq!(keys[stages..], ["label_randomized", "reference_1", "reference_2"]);
    assert_eq!(compared[stages + 2].what, "trained independently (r2)");
    // 60 × 90 has the 2 × 3 grid of 64 × 96; stride 16 on 64 × 96 gives 4 × 6.
    for (what, (h, w, stride, set)) in [
        ("input", (60, 90, 32, ReasonSet::Six)),
        ("grid", (64, 96, 16, ReasonSet::Six)),
        ("vocabulary", (64, 96, 32, ReasonSet::TwentyOne)),
    ] {
        let (m, s) = variant(h, w, stride, set);
        for as_reference in [true, false] {
            let mut inputs = AuditInputs::default();
            if as_reference {
                inputs.references.push(("other.safetensors".into(), m.clone(), s.clone()));
            } else {
                inputs.label_randomized = Some(("other.safetensors".into(), m.clone(), s.clone()));
            }
            let e = sanity_comparisons(&model, &store, &mut inputs).err().unwrap_or_else(|| panic!("{what}: accepted"));
            assert!(e.to_string().starts_with("other.safetensors: its input"), "{what}: {e}");
        }
    }
}

#[test]
fn a_label_is_scored_from_its_first_word_to_its_end() {
    let vocab = Vocabulary::new(ReasonSet::Six);
    let reasons = [true, false, false, false, false, true];
    let full = vocab.encode(&reasons);
    let end = full.iter().position(|&t| t == vocab.eos()).unwrap();
    let tokens = label_tokens(&vocab, &reasons);
    assert_eq!(tokens, full[1..=end]);
    assert_eq!(label_tokens(&vocab, &[false; 6]), [vocab.eos()]);
}

/// No frames: no method comparison or sanity checks to report, however many were asked.
#[test]
fn an_audit_of_no_frames_reports_no_method_or_sanity_figures() {
    let (_, model, mut store) = shipped("demo.safetensors");
    let vocab = Vocabulary::new(ReasonSet::Six);
    let cfg = AuditConfig {
        methods_frames: 5,
        sanity_frames: 5,
        bootstrap: Bootstrap { resamples: 0, seed: 1 },
        ..AuditConfig::default()
    };
    let report = audit(&model, &mut store, &[], &vocab, &cfg, AuditInputs::default()).unwrap();
    assert_eq!((report.images, report.methods.is_none(), report.sanity.is_none()), (0, true, true));
    assert!(report.grounding.is_none() && report.counterfactual.is_none());
}

/// The counterfactual tally of the first `frames` test frames by the shipped `weights`,
/// keeping the first `shown` frames' counterfactuals.
fn counterfactual_tally(weights: &str, frames: usize, shown: usize) -> (Vec<Sample>, CounterfactualTally) {
    let opts = LoadOptions { set: ReasonSet::Six, missing_images: Default::default(), require_reason: true };
    let mut samples = load_split(data(), "test", &opts).unwrap().samples;
    samples.truncate(frames);
    let scenes = load_scenes(data()).unwrap().expect("scenes.jsonl");
    let (_, model, mut store) = shipped(weights);
    let vocab = Vocabulary::new(ReasonSet::Six);
    let refs: Vec<&Sample> = samples.iter().collect();
    let images = load_images(&refs, model.cfg.image_h, model.cfg.image_w).unwrap();
    let own = {
        let mut tape = Tape::inference(&mut store);
        let x = tape.input(images);
        let features = model.encoder.features(&mut tape, x, false);
        model.describe_features(&mut tape, features, &vocab, &DescribeOptions::default())
    };
    let reasons: Vec<Vec<GeneratedReason>> = own.iter().map(|e| generated_reasons(&vocab, &e.sentence)).collect();
    let mut tally = CounterfactualTally::new(shown);
    let frame_scenes = counterfactual::scenes_of(&samples, &scenes).unwrap();
    tally.run(&model, &mut store, &vocab, &samples, &frame_scenes, &own, &reasons, 2).unwrap();
    (samples, tally)
}

/// The report keeps the counterfactuals of the first `shown_frames` frames only.
#[test]
fn only_the_first_frames_counterfactuals_are_kept_for_the_report() {
    let (samples, tally) = counterfactual_tally("demo.safetensors", 2, 1);
    let kept: Vec<bool> = tally.frames.iter().map(|f| f.original.is_some()).collect();
    assert_eq!(kept, [true, false]);
    assert!(tally.frames[0].causal.iter().all(|o| o.shown.is_some()));
    assert!(tally.frames[1].causal.iter().all(|o| o.shown.is_none()) && !tally.frames[1].causal.is_empty());
    let shown = tally.shown();
    assert!(!shown.is_empty() && shown.iter().all(|c| c.file_name == samples[0].file_name));
}

/// A reason flips when it was generated on the frame and is not on the counterfactual;
/// one still there has not flipped. The label-randomized model's reasons do not follow
/// their causes: on these frames every one outlives its cause's removal, where every
/// one of the demo model's goes with it.
#[test]
fn a_reason_that_outlives_its_cause_has_not_flipped() {
    for (weights, frames, kept_all) in [("demo.safetensors", 2, false), ("demo-permuted.safetensors", 6, true)] {
        let (_, tally) = counterfactual_tally(weights, frames, frames);
        let mut generated = 0;
        for o in tally.frames.iter().flat_map(|f| f.causal.iter().chain(&f.moved_far)) {
            let after = &o.shown.as_ref().expect("every frame kept").1;
            assert_eq!(o.flipped, o.generated && !after.reasons[o.reason], "{weights}: {o:?}");
            if o.generated {
                generated += 1;
                assert_eq!(o.flipped, !kept_all, "{weights}: {o:?}");
            }
        }
        assert!(generated > 0, "{weights}: no generated reason has a cause to remove");
    }
}
