//! Single precision on ill-conditioned inputs: a ResNet whose batchnorms' running
//! variances are a quarter of the seeded ones, so features grow to ~10³ and the attention
//! is sharp, decoded in f32 against the same model in f64 (src/precision.rs). PyTorch's
//! own f32-against-f64 differences on the same model and input are the fixture
//! (tools/make_fixtures.py `precision`): ria's f32 decoder must stay within twice them.

use ria::describe::DescribeOptions;
use ria::models::seeded::{apply_seeded_weights, seeded_tensor};
use ria::models::{EncoderConfig, ModelConfig, ResNetConfig, RiaModel};
use ria::params::ParamStore;

/// The model of the fixture: seeded weights, running variances × VARIANCE_SCALE (a power
/// of two, so both sides scale exactly).
const VARIANCE_SCALE: f32 = 0.25;

fn ill_conditioned() -> (RiaModel, ParamStore<f32>) {
    let cfg = ModelConfig {
        encoder: EncoderConfig::ResNet(ResNetConfig { layers: [1, 1, 1, 1], width: 8, output_stride: 32 }),
        hidden: 32,
        embed: 16,
        gate: true,
        init_state: Default::default(),
        tokens: ria::data::reasons::Vocabulary::new(ria::data::reasons::ReasonSet::Six).tokens,
        image_h: 180,
        image_w: 320,
    };
    let mut store = ParamStore::<f32>::new();
    let model = RiaModel::new(&mut store, cfg, &mut ria::rng::Rng::new(0));
    apply_seeded_weights(&mut store);
    for e in store.entries_mut() {
        if e.name.ends_with("running_var") {
            e.value.data.iter_mut().for_each(|v| *v *= VARIANCE_SCALE);
        }
    }
    (model, store)
}

/// A relative difference below half an f32 ulp is rounding of an exact value, and two of
/// them are not compared as a ratio.
const FLOOR: f64 = 1.0 / (1u64 << 24) as f64;

#[test]
fn decoder_f32_stays_within_twice_pytorch_f32_on_ill_conditioned_features() {
    let fixture: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/tests/fixtures/precision_ill_conditioned.json"))
            .unwrap(),
    )
    .unwrap();
    let list = |k: &str| -> Vec<f64> { fixture[k].as_array().unwrap().iter().map(|v| v.as_f64().unwrap()).collect() };
    let (model, mut store32) = ill_conditioned();
    let bytes = ria::weights::to_bytes(&store32, &model.metadata()).unwrap();
    let (_, mut store64) = RiaModel::from_bytes_as::<f64>(&bytes).unwrap();
    let pixels = seeded_tensor::<f32>("precision.input.9", &[1, 3, 180, 320], 1.0);
    let opts = DescribeOptions { max_words: Some(12), ..DescribeOptions::default() };
    let report = ria::precision::compare(&model, &mut store32, &mut store64, &pixels, &opts).unwrap();

    // The same model as PyTorch's: the same features, the same twelve words.
    let features = report.row("encoder.features").unwrap();
    let torch_max = fixture["features_max"].as_f64().unwrap();
    assert!((features.scale - torch_max).abs() < 1e-9 * torch_max, "features {} against {torch_max}", features.scale);
    assert!(torch_max > 500.0, "the features are not large: the case is not ill-conditioned");
    let words: Vec<usize> = fixture["words"].as_array().unwrap().iter().map(|v| v.as_u64().unwrap() as usize).collect();
    assert_eq!(report.sentence_f64, words);
    assert_eq!(report.diverged_at, None);

    let (attention, logits) = (list("attention_relative"), list("logits_relative"));
    let mut sharp = 0;
    for t in 0..words.len() {
        for (what, theirs) in [("attention", attention[t]), ("logits", logits[t])] {
            let ours = report.row(&format!("decoder.step{t}.{what}")).unwrap().relative;
            assert!(
                ours <= 2.0 * theirs.max(FLOOR),
                "step {t} {what}: ria's f32 is {ours:.2e} from f64, PyTorch's f32 {theirs:.2e}"
            );
        }
        sharp += (report.row(&format!("decoder.step{t}.attention")).unwrap().scale > 0.99) as usize;
    }
    assert!(sharp >= 6, "only {sharp} of the steps attend sharply: the case tests nothing");
    assert!(logits.iter().any(|&e| e > 1e-4), "PyTorch's f32 loses little here: the case is too easy");
}
