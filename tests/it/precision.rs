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

/// The decoder alone: both precisions read the same features (f64, and the same values
/// rounded to f32), so what differs is the decoder's own arithmetic; set against PyTorch's
/// f32 decoder fed the same rounded features, on 24 inputs of the same model.
///
/// Measured, the ratio ria / PyTorch of a step's f32 error swings both ways (from 0.2 to
/// 13 for the logits): the recurrence amplifies each step's rounding by a factor that
/// depends on its direction, and the two libraries round differently (PyTorch with
/// another order of the LSTM's sums moves its own error by up to 1.8×). One step's
/// ratio is therefore luck; what a less accurate decoder would move is the typical
/// ratio. Measured over the 168 compared steps: geometric mean 0.93, median 1.00, 13 %
/// of the steps above 2 (and 10 % below 1/3). The test holds the geometric mean and the
/// median at or below 1.25 and the share above 2 at or below a fifth: a decoder twice
/// as inexact as PyTorch's fails all three.
#[test]
fn decoder_alone_f32_is_as_accurate_as_pytorch_f32_over_many_inputs() {
    let fixture: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/tests/fixtures/precision_ill_conditioned.json"))
            .unwrap(),
    )
    .unwrap();
    let (model, mut store32) = ill_conditioned();
    let bytes = ria::weights::to_bytes(&store32, &model.metadata()).unwrap();
    let (_, mut store64) = RiaModel::from_bytes_as::<f64>(&bytes).unwrap();
    let opts = DescribeOptions { max_words: Some(12), ..DescribeOptions::default() };
    let mut ratios = Vec::new();
    for run in fixture["decoder_runs"].as_array().unwrap() {
        let k = run["input"].as_u64().unwrap();
        let pixels = seeded_tensor::<f32>(&format!("precision.input.{k}"), &[1, 3, 180, 320], 1.0);
        let features = ria::precision::features_f64(&model, &mut store64, &pixels);
        let report = ria::precision::compare_decoder(&model, &mut store32, &mut store64, &features, &opts).unwrap();
        let words: Vec<usize> = run["words"].as_array().unwrap().iter().map(|v| v.as_u64().unwrap() as usize).collect();
        // Steps both decoded with the same words (ria stops at <EOS>; PyTorch wrote 12).
        for t in 0..report.sentence_f64.len().min(words.len()) {
            if report.sentence_f64[..=t] != words[..=t] || report.diverged_at.is_some_and(|d| t > d) {
                break;
            }
            for what in ["attention", "logits"] {
                let ours = report.row(&format!("decoder.step{t}.{what}")).unwrap().relative;
                let theirs = run[what][t].as_f64().unwrap();
                if ours > FLOOR || theirs > FLOOR {
                    ratios.push(ours.max(FLOOR) / theirs.max(FLOOR));
                }
            }
        }
    }
    assert!(ratios.len() >= 100, "only {} steps compared", ratios.len());
    ratios.sort_by(f64::total_cmp);
    let geometric = (ratios.iter().map(|r| r.ln()).sum::<f64>() / ratios.len() as f64).exp();
    let median = ratios[ratios.len() / 2];
    let above = ratios.iter().filter(|&&r| r > 2.0).count() as f64 / ratios.len() as f64;
    assert!(
        geometric <= 1.25 && median <= 1.25 && above <= 0.2,
        "{} steps: geometric mean ratio {geometric:.2}, median {median:.2}, share above 2 {above:.2}",
        ratios.len()
    );
}

/// The fast convolutions' error through a whole ResNet50 at 180×320, batch 1, on an
/// inference tape (filter transforms kept by the store): layer1's and layer2's stride-1
/// 3×3 convolutions run as F(4×4, 3×3) there, layer3's and layer4's as F(2×2, 3×3), the
/// strided ones and the stem through im2col in bands (kernels/src/conv). The fidelity
/// tests' frames (64×96) are too small for Winograd, so this holds every layer of the
/// f32 run to their bar (1e-4 of the largest value) against the same model in f64.
#[test]
fn resnet50_f32_with_winograd_stays_within_the_fidelity_bar_of_f64() {
    use ria_kernels::conv::{winograd, winograd::Tile, Conv2dParams};
    for (c, h, w, tile) in
        [(64, 45, 80, Tile::F4), (128, 23, 40, Tile::F4), (256, 12, 20, Tile::F2), (512, 6, 10, Tile::F2)]
    {
        let p = Conv2dParams::square(1, c, h, w, c, 3, 1, 1);
        assert_eq!(winograd::tile_for_reused_filters(&p), Some(tile), "{c} channels at {h}×{w}");
    }
    let cfg = ModelConfig {
        encoder: EncoderConfig::ResNet(ResNetConfig::RESNET50),
        hidden: 16,
        embed: 8,
        gate: true,
        init_state: Default::default(),
        tokens: ria::data::reasons::Vocabulary::new(ria::data::reasons::ReasonSet::Six).tokens,
        image_h: 180,
        image_w: 320,
    };
    let mut store32 = ParamStore::<f32>::new();
    let model = RiaModel::new(&mut store32, cfg, &mut ria::rng::Rng::new(0));
    apply_seeded_weights(&mut store32);
    let bytes = ria::weights::to_bytes(&store32, &model.metadata()).unwrap();
    let (_, mut store64) = RiaModel::from_bytes_as::<f64>(&bytes).unwrap();
    let pixels = seeded_tensor::<f32>("precision.input.9", &[1, 3, 180, 320], 1.0);
    let opts = DescribeOptions { max_words: Some(2), ..DescribeOptions::default() };
    let report = ria::precision::compare(&model, &mut store32, &mut store64, &pixels, &opts).unwrap();
    // The inference tape kept layer1's and layer2's 3×3 transforms for F(4×4) (36 values
    // per filter), layer3's and layer4's for F(2×2) (16): 15.8 M values.
    let kept = 3 * 64 * 64 * 36 + 3 * 128 * 128 * 36 + 5 * 256 * 256 * 16 + 2 * 512 * 512 * 16;
    assert_eq!(store32.derived_len(), kept, "filter transforms kept");
    let encoder: Vec<_> = report.rows.iter().filter(|r| r.name.starts_with("encoder.")).collect();
    assert!(encoder.len() > 50, "only {} encoder values traced", encoder.len());
    let worst = encoder.iter().max_by(|a, b| a.relative.total_cmp(&b.relative)).unwrap();
    println!("largest relative difference: {} at {}", worst.relative, worst.name);
    for name in ["encoder.layer1.0.conv2", "encoder.layer2.1.conv2", "encoder.features"] {
        println!("{name}: {:.2e}", report.row(name).map_or(f64::NAN, |r| r.relative));
    }
    assert!(worst.relative <= 1e-4, "{}: {:e} against f64", worst.name, worst.relative);
}
