//! ria against PyTorch: the committed fixtures (tests/fixtures/, written by
//! tools/make_fixtures.py from torch and torchvision) hold PyTorch's outputs for models
//! whose weights both sides make with the same seeded generator.
//!
//! Bar: max |ria − PyTorch| ≤ 1e-4 · max |PyTorch| for every tensor compared.

use ria::models::seeded::apply_seeded_weights;
use ria::models::{Encoder, EncoderConfig, ModelConfig, RiaModel};
use ria::optim::{Adam, Optimizer, Sgd};
use ria::params::ParamStore;
use ria::rng::Rng;
use ria::tape::Tape;
use ria::tensor::Tensor;
use ria::weights::{read_metadata, read_tensors};
use std::collections::BTreeMap;
use std::path::PathBuf;

const TOLERANCE: f32 = 1e-4;

fn fixture(name: &str) -> (BTreeMap<String, Tensor<f32>>, BTreeMap<String, String>) {
    let path = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures").join(name);
    let tensors = read_tensors(&path).unwrap_or_else(|e| panic!("{e}"));
    (tensors.into_iter().collect(), read_metadata(&path).unwrap())
}

/// max |ours − reference| / max |reference|
fn relative_error(ours: &[f32], reference: &Tensor<f32>) -> f32 {
    assert_eq!(ours.len(), reference.numel(), "sizes differ");
    let scale = reference.data.iter().fold(0.0f32, |m, v| m.max(v.abs())).max(f32::MIN_POSITIVE);
    ours.iter().zip(&reference.data).fold(0.0f32, |m, (a, b)| m.max((a - b).abs())) / scale
}

fn check(name: &str, ours: &[f32], reference: &Tensor<f32>, report: &mut Vec<String>) {
    let err = relative_error(ours, reference);
    report.push(format!("{name}: {err:.2e}"));
    assert!(err <= TOLERANCE, "{name}: relative error {err:e} exceeds {TOLERANCE:e}\n{}", report.join("\n"));
}

fn encoder_forward_matches(fixture_name: &str) {
    let (tensors, meta) = fixture(fixture_name);
    let cfg: EncoderConfig = serde_json::from_str(&meta["ria.encoder"]).unwrap();
    let mut store = ParamStore::<f32>::new();
    let encoder = Encoder::new(&mut store, "encoder", cfg, &mut Rng::new(0));
    apply_seeded_weights(&mut store);
    let mut tape = Tape::inference(&mut store);
    tape.start_trace();
    let image = tape.input(tensors["input.image"].clone());
    encoder.feature_map(&mut tape, image, false);
    let trace: BTreeMap<String, Tensor<f32>> = tape.take_trace().into_iter().collect();
    let mut report = Vec::new();
    let mut compared = 0;
    for (name, reference) in tensors.iter().filter(|(n, _)| n.starts_with("encoder.")) {
        let ours = trace.get(name).unwrap_or_else(|| panic!("ria's trace has no {name}"));
        assert_eq!(ours.shape, reference.shape, "{name}: shape");
        check(name, &ours.data, reference, &mut report);
        compared += 1;
    }
    assert!(compared >= 6, "only {compared} layer outputs in the fixture");
    println!("{fixture_name}\n{}", report.join("\n"));
}

#[test]
fn full_resnet50_forward_matches_torchvision() {
    encoder_forward_matches("resnet50_forward.safetensors");
}

#[test]
fn full_mobilenet_v2_forward_matches_torchvision() {
    encoder_forward_matches("mobilenet_v2_forward.safetensors");
}

/// Output stride 16: torchvision's `replace_stride_with_dilation=[False, False, True]`.
#[test]
fn dilated_resnet50_forward_matches_torchvision() {
    encoder_forward_matches("resnet50_dilated_forward.safetensors");
}

/// Output stride 16: torchvision's MobileNetV2 with the same rule applied to its last
/// stride-2 stage (tools/make_fixtures.py, `dilate_mobilenet_v2`).
#[test]
fn dilated_mobilenet_v2_forward_matches_torchvision() {
    encoder_forward_matches("mobilenet_v2_dilated_forward.safetensors");
}

fn as_words(t: &Tensor<f32>) -> Vec<Vec<usize>> {
    let (steps, batch) = (t.shape.dim(0), t.shape.dim(1));
    (0..steps).map(|s| (0..batch).map(|b| t.data[s * batch + b] as usize).collect()).collect()
}

fn decoder_matches(fixture_name: &str) {
    let (tensors, meta) = fixture(fixture_name);
    let cfg: ModelConfig = serde_json::from_str(&meta["ria.model"]).unwrap();
    let training = meta["fixture.bn"] == "train";
    let ignore: i64 = meta["fixture.ignore_index"].parse().unwrap();
    let mut store = ParamStore::<f32>::new();
    let model = RiaModel::new(&mut store, cfg, &mut Rng::new(0));
    apply_seeded_weights(&mut store);
    let words = as_words(&tensors["input.words"]);
    let targets: Vec<Vec<i64>> =
        as_words(&tensors["input.targets"]).into_iter().map(|r| r.into_iter().map(|v| v as i64).collect()).collect();
    let mut report = Vec::new();

    let mut tape = Tape::new(&mut store);
    let images = tape.input(tensors["input.images"].clone());
    let regions = model.encoder.features(&mut tape, images, training);
    let steps = model.decoder.teacher_forcing(&mut tape, regions, &words);
    let loss = model.decoder.loss(&mut tape, &steps, &targets, ignore);
    let logits: Vec<f32> = steps.iter().flat_map(|s| tape.data(s.logits).to_vec()).collect();
    let attention: Vec<f32> = steps.iter().flat_map(|s| tape.data(s.alpha).to_vec()).collect();
    check("logits", &logits, &tensors["out.logits"], &mut report);
    check("attention", &attention, &tensors["out.attention"], &mut report);
    check("loss", tape.data(loss), &tensors["out.loss"], &mut report);
    tape.backward(loss);
    drop(tape);

    let mut grads = 0;
    for (key, reference) in tensors.iter().filter(|(k, _)| k.starts_with("grad.")) {
        let name = &key["grad.".len()..];
        let id = store.id(name).unwrap_or_else(|| panic!("ria has no parameter {name}"));
        check(key, &store.grad(id).unwrap().data, reference, &mut report);
        grads += 1;
    }
    assert!(grads >= 10, "only {grads} gradients in the fixture");
    for (key, reference) in tensors.iter().filter(|(k, _)| k.starts_with("buffer.")) {
        let name = &key["buffer.".len()..];
        check(key, &store.value(store.id(name).unwrap()).data, reference, &mut report);
    }

    // One step of each optimizer from the same parameters and PyTorch's own gradients, so
    // the step alone is compared (Adam's first step, lr·g/(|g| + eps), would magnify the
    // 1e-5 differences of gradients near zero).
    for (key, reference) in tensors.iter().filter(|(k, _)| k.starts_with("grad.")) {
        let id = store.id(&key["grad.".len()..]).unwrap();
        store.entry_mut(id).grad.as_mut().unwrap().data.copy_from_slice(&reference.data);
    }
    let mut sgd_store = store.clone();
    Sgd::with_momentum(0.01, 0.9, 5e-4).step(&mut sgd_store);
    let mut adam_store = store.clone();
    Adam::plain(1e-3, 0.0).step(&mut adam_store);
    for (prefix, stepped) in [("sgd.", &sgd_store), ("adam.", &adam_store)] {
        for (key, reference) in tensors.iter().filter(|(k, _)| k.starts_with(prefix)) {
            let name = &key[prefix.len()..];
            check(key, &stepped.value(stepped.id(name).unwrap()).data, reference, &mut report);
        }
    }
    println!("{fixture_name}\n{}", report.join("\n"));
}

#[test]
fn resnet_decoder_with_gate_and_training_batchnorm_matches_pytorch() {
    decoder_matches("decoder_resnet_gate_train.safetensors");
}

#[test]
fn mobilenet_decoder_without_gate_and_eval_batchnorm_matches_pytorch() {
    decoder_matches("decoder_mobilenet_eval.safetensors");
}
