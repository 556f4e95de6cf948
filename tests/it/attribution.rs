//! The post-hoc explanation methods (src/attribution.rs) on a small model: what they
//! differentiate is the sentence's log-probability, integrated gradients are complete,
//! and every map is a distribution over the grid.

use ria::attribution::{gradcam, input_x_gradient, integrated_gradients, words_log_prob, Target};
use ria::data::reasons::{ReasonSet, Vocabulary};
use ria::models::decode::score;
use ria::models::{EncoderConfig, RiaModel};
use ria::tape::Tape;
use ria::tensor::Tensor;

/// A small untrained model (its outputs barely depend on the frame) and the shipped
/// demo model, which reads its frames.
fn model(trained: bool) -> (RiaModel, ria::params::ParamStore<f32>, Vocabulary) {
    let vocab = Vocabulary::new(ReasonSet::Six);
    if trained {
        let (model, store) =
            RiaModel::load(&std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("weights/demo.safetensors")).unwrap();
        return (model, store, vocab);
    }
    let encoder = EncoderConfig::from_arch("mobilenet_v2", Some(0.25), Some(1)).unwrap();
    let cfg = super::common::six_reason_config(encoder, 12, 8, true, (64, 96));
    let mut store = ria::params::ParamStore::<f32>::new();
    let model = RiaModel::new(&mut store, cfg, &mut ria::rng::Rng::new(5));
    (model, store, vocab)
}

/// Two synthetic scenes at the model's input size, normalized.
fn frames(model: &RiaModel) -> Tensor<f32> {
    let (h, w) = (model.cfg.image_h, model.cfg.image_w);
    let mut data = Vec::new();
    for i in 0..2 {
        let scene = ria::data::synthetic::scene_for(31, i, w, h);
        data.extend(ria::data::image::to_tensor(&ria::data::synthetic::frame_rgb(&scene).unwrap(), h, w).data);
    }
    Tensor::from_vec([2, 3, h, w], data)
}

fn targets(vocab: &Vocabulary) -> Vec<Target> {
    // "obstacles on the left lane ; no lane on the right": the first reason's words, then
    // the second's, then the whole sentence.
    let label = vocab.encode(&[true, false, false, false, true, false]);
    let end = label.iter().position(|&t| t == vocab.eos()).unwrap();
    let tokens = label[1..=end].to_vec();
    let spans = vocab.reason_spans(&tokens);
    vec![
        Target { frame: 0, tokens: tokens.clone(), words: spans[0].1.clone().collect() },
        Target { frame: 1, tokens: tokens.clone(), words: spans[1].1.clone().collect() },
        Target { frame: 1, tokens: tokens.clone(), words: (0..tokens.len()).collect() },
    ]
}

#[test]
fn the_objective_is_the_chosen_words_log_probability() {
    let (model, mut store, vocab) = model(false);
    let x = frames(&model);
    let targets = targets(&vocab);
    let f = 3 * 64 * 96;
    let rows = Tensor::from_vec([3, 3, 64, 96], [&x.data[..f], &x.data[f..], &x.data[f..]].concat());
    let mut tape = Tape::inference(&mut store);
    let v = tape.input(rows);
    let features = model.encoder.features(&mut tape, v, false);
    let sentences: Vec<Vec<usize>> = targets.iter().map(|t| t.tokens.clone()).collect();
    let scored = score(
        &model.decoder,
        &mut tape,
        features,
        &sentences,
        &ria::describe::decode_config(&vocab, ria::models::Attend::Model),
    );
    let expected: f64 =
        scored.iter().zip(&targets).map(|(s, t)| t.words.iter().map(|&k| s.log_probs[k]).sum::<f64>()).sum();
    let y = words_log_prob(&model.decoder, &mut tape, features, &targets, vocab.sos(), vocab.null());
    let got = tape.data(y)[0] as f64;
    // f32 logits: the two sums agree to f32 rounding of a few tens of terms.
    assert!((got - expected).abs() < 1e-4 * expected.abs().max(1.0), "{got} against {expected}");
}

#[test]
fn integrated_gradients_are_complete_and_every_map_is_a_distribution() {
    let (model, mut store, vocab) = model(true);
    let x = frames(&model);
    let targets = targets(&vocab);
    let cells = model.cfg.feature_size().0 * model.cfg.feature_size().1;
    // Completeness, Σ attributions = y(x) − y(x′), holds as the midpoint rule converges:
    // the path crosses ReLU6 kinks, where the gradient jumps, and the shipped model's
    // attention is sharp, so 32 points leave errors of 2.6 %, 311 % and 1170 % on these
    // targets (measured); 128 points 4.3 %, 31 % and 203 %; 512 points 0.6 %, 1.0 % and
    // 1.8 % (within Sundararajan et al.'s 5 %). The fine run is the costly one: only the
    // whole sentence.
    let coarse = integrated_gradients(&model, &mut store, &x, &targets, 32);
    let fine = integrated_gradients(&model, &mut store, &x, &targets[2..], 512);
    let (c, f) = (&coarse[2], &fine[0]);
    assert_eq!(c.output_change, f.output_change, "the same y(x) − y(x′) at any number of points");
    assert!(f.completeness_error() < 0.05, "Σ attributions {} against Δy {}", f.attribution_sum, f.output_change);
    assert!(f.completeness_error() < c.completeness_error(), "more points, closer to complete");
    let ig = coarse;
    let grad_cam = gradcam(&model, &mut store, &x, &targets);
    let x_grad = input_x_gradient(&model, &mut store, &x, &targets);
    for maps in [grad_cam, x_grad, ig.into_iter().map(|g| g.map).collect()] {
        for m in maps {
            assert_eq!(m.len(), cells);
            assert!(m.iter().all(|&v| v >= 0.0) && (m.iter().sum::<f32>() - 1.0).abs() < 1e-4, "{m:?}");
        }
    }
    // The parameters were frozen only while the methods ran.
    assert!(store.entries().iter().filter(|e| e.kind == ria::params::EntryKind::Parameter).all(|e| e.requires_grad));
}
