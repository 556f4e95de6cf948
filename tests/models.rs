//! The encoders have torchvision's architecture: parameter counts, names and shapes.

use ria::models::{MobileNetV2, MobileNetV2Config, ResNet, ResNetConfig};
use ria::params::ParamStore;
use ria::rng::Rng;

#[test]
fn resnet50_has_torchvisions_parameter_count() {
    let mut store = ParamStore::<f32>::new();
    ResNet::new(&mut store, "encoder", ResNetConfig::RESNET50, &mut Rng::new(0));
    // torchvision.models.resnet50(): 25,557,032 parameters, of which fc holds 2048·1000 + 1000.
    assert_eq!(store.parameter_count(), 25_557_032 - 2_049_000);
    assert_eq!(store.parameter_count(), 23_508_032);
}

#[test]
fn mobilenet_v2_has_torchvisions_parameter_count() {
    let mut store = ParamStore::<f32>::new();
    MobileNetV2::new(&mut store, "encoder", MobileNetV2Config::STANDARD, &mut Rng::new(0));
    // torchvision.models.mobilenet_v2(): 3,504,872 parameters, of which classifier.1 holds 1280·1000 + 1000.
    assert_eq!(store.parameter_count(), 3_504_872 - 1_281_000);
}

/// Inference fuses each batchnorm with its activation into one in-place pass; with
/// tags on (as `ria trace` and `ria summary` run) the ops stay separate. Both must give
/// the same bits, and a recording tape in eval mode too.
#[test]
fn fused_inference_gives_the_bits_of_the_separate_ops() {
    use ria::models::seeded::apply_seeded_weights;
    use ria::models::EncoderConfig;
    use ria::nn::init::uniform;
    use ria::tape::Tape;
    for cfg in [
        EncoderConfig::ResNet(ResNetConfig { layers: [1, 2, 1, 1], width: 8, output_stride: 32 }),
        EncoderConfig::MobileNetV2(MobileNetV2Config { width: 0.35, max_repeats: Some(2), output_stride: 32 }),
    ] {
        let mut store = ParamStore::<f32>::new();
        let encoder = ria::models::Encoder::new(&mut store, "encoder", cfg, &mut Rng::new(0));
        apply_seeded_weights(&mut store);
        // Running statistics away from 0 and 1, so the fold is not the identity.
        for e in store.entries_mut() {
            if e.name.ends_with("running_mean") || e.name.ends_with("running_var") {
                let n = e.value.numel();
                let shift = if e.name.ends_with("running_var") { 0.5 } else { -0.3 };
                e.value.data = uniform::<f32>([n], 0.0, 1.0, &mut Rng::new(n as u64))
                    .data
                    .iter()
                    .map(|v| v + shift)
                    .map(f32::abs)
                    .collect();
            }
        }
        let images = uniform::<f32>([2, 3, 64, 96], -2.0, 2.0, &mut Rng::new(7));
        let run = |store: &mut ParamStore<f32>, mode: u8| {
            let mut tape = if mode == 2 { Tape::new(store) } else { Tape::inference(store) };
            if mode == 1 {
                tape.start_tagging();
            }
            assert_eq!(tape.can_fuse(), mode == 0);
            let x = tape.input(images.clone());
            let y = encoder.feature_map(&mut tape, x, false);
            tape.value(y).data.clone()
        };
        let fused = run(&mut store, 0);
        assert!(fused.iter().any(|&v| v != 0.0) && fused.iter().all(|v| v.is_finite()));
        assert_eq!(fused, run(&mut store, 1), "{cfg:?}: fused vs separate ops");
        assert_eq!(fused, run(&mut store, 2), "{cfg:?}: fused vs a recording tape");
    }
}
