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

/// Inference fuses each convolution with its batch norm, activation and residual sum
/// into one op (`Fused::ConvBatchNormEval`); with tags on (as `ria trace` and `ria
/// summary` run) the ops stay separate. Both must give the same bits, and a recording
/// tape in eval mode too, at batch 1 (one sample's products in bands) and 2.
#[test]
fn fused_inference_gives_the_bits_of_the_separate_ops() {
    use ria::models::seeded::apply_seeded_weights;
    use ria::nn::init::uniform;
    use ria::tape::Tape;
    for cfg in super::common::small_encoder_configs() {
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
        for batch in [1, 2] {
            let images = uniform::<f32>([batch, 3, 64, 96], -2.0, 2.0, &mut Rng::new(7));
            let run = |store: &mut ParamStore<f32>, mode: u8| {
                let mut tape = if mode == 2 { Tape::new(store) } else { Tape::inference(store) };
                if mode == 1 {
                    tape.start_tagging();
                }
                assert_eq!(tape.fuses(ria::tape::Fused::ConvBatchNormEval), mode == 0);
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
}

/// Output stride 16 keeps the weights' names and shapes (torchvision's weights load into
/// it unchanged) and doubles the feature map's resolution, as `feature_size` says.
#[test]
fn output_stride_16_doubles_the_map_and_keeps_the_weights() {
    use ria::models::EncoderConfig;
    use ria::tape::Tape;
    use ria::tensor::Tensor;
    for arch in ["resnet50", "mobilenet_v2"] {
        let mut shapes = Vec::new();
        for stride in [32, 16] {
            let cfg = EncoderConfig::from_arch_with_stride(
                arch,
                Some(if arch == "resnet50" { 4.0 } else { 0.25 }),
                Some(1),
                stride,
            )
            .unwrap();
            let mut store = ParamStore::<f32>::new();
            let encoder = ria::models::Encoder::new(&mut store, "encoder", cfg, &mut Rng::new(0));
            let names: Vec<(String, Vec<usize>)> =
                store.entries().iter().map(|e| (e.name.clone(), e.value.shape.dims().to_vec())).collect();
            shapes.push(names);
            for (h, w) in [(64, 96), (128, 224), (90, 161)] {
                let mut tape = Tape::inference(&mut store);
                let x = tape.input(Tensor::zeros([1, 3, h, w]));
                let y = encoder.feature_map(&mut tape, x, false);
                let dims = tape.shape(y).dims().to_vec();
                assert_eq!((dims[2], dims[3]), cfg.feature_size(h, w), "{arch} stride {stride} at {h}×{w}");
            }
        }
        assert_eq!(shapes[0], shapes[1], "{arch}: the dilated encoder has other parameters");
    }
    assert_eq!(
        EncoderConfig::from_arch_with_stride("resnet50", None, None, 16).unwrap().feature_size(128, 224),
        (8, 14)
    );
    assert!(EncoderConfig::from_arch_with_stride("resnet50", None, None, 8).is_err());
}

/// `--init-state zeros` builds no init_h / init_c and starts the LSTM from zeros, so the
/// first word's attention is uniform.
#[test]
fn a_zero_initial_state_has_no_init_layers_and_attends_uniformly_first() {
    use ria::models::{Decoder, DecoderConfig, InitState};
    use ria::tape::Tape;
    let cfg = DecoderConfig { feature_dim: 8, hidden: 6, embed: 4, vocab: 7, gate: true, init_state: InitState::Zeros };
    let mut store = ParamStore::<f32>::new();
    let dec = Decoder::new(&mut store, "decoder", cfg, &mut Rng::new(1));
    assert!(store.entries().iter().all(|e| !e.name.contains("init_")), "init layers were built");
    let mut tape = Tape::inference(&mut store);
    let x = tape.input(ria::nn::init::uniform::<f32>([2, 5, 8], -1.0, 1.0, &mut Rng::new(2)));
    let steps = dec.teacher_forcing(&mut tape, x, &[vec![1, 1], vec![4, 5]]);
    assert!(tape.data(steps[0].alpha).iter().all(|&a| (a - 0.2).abs() < 1e-6), "step 0 attends from h_0 = 0");
    assert!(tape.data(steps[1].alpha).iter().any(|&a| (a - 0.2).abs() > 1e-4));
}

/// In training mode each batch norm and the ReLU or ReLU6 after it are one op
/// (`Tape::batchnorm2d_act`); with tags on (as `ria summary` runs) they stay separate.
/// Both give the same bits: the features, and every parameter's gradient after backward.
#[test]
fn fused_training_batchnorm_gives_the_bits_of_the_separate_ops() {
    use ria::models::Encoder;
    use ria::nn::init::uniform;
    use ria::tape::Tape;
    for cfg in super::common::small_encoder_configs() {
        let mut store = ParamStore::<f32>::new();
        let encoder = Encoder::new(&mut store, "encoder", cfg, &mut Rng::new(0));
        let images = uniform::<f32>([2, 3, 64, 96], -2.0, 2.0, &mut Rng::new(7));
        let run = |store: &mut ParamStore<f32>, tagged: bool| {
            store.zero_grads();
            let mut tape = Tape::new(store);
            if tagged {
                tape.start_tagging();
            }
            let x = tape.input(images.clone());
            let y = encoder.features(&mut tape, x, true);
            let fused = tape.nodes().iter().filter(|n| n.op.name().contains("+relu")).count();
            let mut bits: Vec<u32> = tape.value(y).data.iter().map(|v| v.to_bits()).collect();
            let loss = super::common::weighted_mean(&mut tape, y);
            tape.backward(loss);
            drop(tape);
            bits.extend(
                store.entries().iter().filter_map(|e| e.grad.as_ref()).flat_map(|g| g.data.iter().map(|v| v.to_bits())),
            );
            (bits, fused)
        };
        let (fused, fused_ops) = run(&mut store, false);
        let (separate, separate_ops) = run(&mut store, true);
        assert!(fused_ops > 0 && separate_ops == 0, "{cfg:?}: {fused_ops} fused ops untagged, {separate_ops} tagged");
        assert!(fused == separate, "{cfg:?}: the fused training batch norm's bits differ");
    }
}

/// One forward of `encoder` on a tape in `mode` (training-mode layers on the recording
/// modes): each op's name and how often it ran. TrainSynced runs on two simulated ranks.
fn ops_in_mode(cfg: ria::models::EncoderConfig, mode: ria::tape::Mode) -> Vec<(&'static str, usize)> {
    use ria::models::Encoder;
    use ria::tape::{Mode, Tape};
    let run = |sync: Option<std::sync::Arc<dyn ria::dist::Collective>>| {
        let mut store = ParamStore::<f32>::new();
        let encoder = Encoder::new(&mut store, "encoder", cfg, &mut Rng::new(0));
        let images = ria::nn::init::uniform::<f32>([2, 3, 64, 96], -2.0, 2.0, &mut Rng::new(7));
        // The frozen tape runs training-mode layers, as gradcheck's differences do.
        let training = matches!(mode, Mode::Train | Mode::TrainSynced | Mode::TrainTraced | Mode::Frozen);
        let mut tape = match mode {
            Mode::Frozen => Tape::frozen(&mut store, ria::ops::frozen::Branches::record()),
            _ if training => Tape::new(&mut store),
            _ => Tape::inference(&mut store),
        };
        match mode {
            Mode::TrainTraced => tape.start_tagging(),
            Mode::Traced => tape.start_trace(),
            _ => {}
        }
        if let Some(d) = sync {
            tape.sync_batchnorm(ria::dist::batchnorm::SyncBatchNorm::new(d));
        }
        assert_eq!(tape.mode(), mode);
        tape.count_ops();
        let x = tape.input(images);
        encoder.features(&mut tape, x, training);
        tape.ops_run()
    };
    match mode {
        Mode::TrainSynced => ria::dist::threads::run(2, |d| Ok(run(Some(d)))).remove(0).unwrap(),
        _ => run(None),
    }
}

/// For each tape mode, the ops a ResNet and a MobileNetV2 forward run, by name and
/// count: the fused ops each mode serves (src/tape/mode.rs's `Fused::modes`), as they show.
#[test]
fn each_mode_runs_the_fused_ops_it_serves() {
    use ria::tape::Mode;
    let mut listing = String::new();
    for cfg in super::common::small_encoder_configs() {
        for mode in Mode::ALL {
            let ops: Vec<String> = ops_in_mode(cfg, mode).iter().map(|(name, n)| format!("{name} ×{n}")).collect();
            let arch = match cfg {
                ria::models::EncoderConfig::ResNet(_) => "resnet",
                ria::models::EncoderConfig::MobileNetV2(_) => "mobilenet_v2",
            };
            listing += &format!("{arch} {mode:?}: {}\n", ops.join(", "));
        }
    }
    assert_eq!(listing, EXPECTED_OPS, "the ops each mode runs changed:\n{listing}");
}

/// For each tape mode, the ops the decoder runs: teacher forcing where layers train
/// (one op, `Fused::DecoderAsOneOp`), greedy decoding of two rows on the inference
/// modes (transposed weights, `Fused::TransposedWeights`).
#[test]
fn each_mode_runs_the_decoders_fused_ops() {
    use ria::models::decode::{greedy, DecodeConfig};
    use ria::models::{Attend, RiaModel};
    use ria::tape::{Mode, Tape};
    let cfg = super::common::six_reason_config(super::common::small_encoder_configs()[1], 8, 4, true, (64, 96));
    let mut listing = String::new();
    for mode in Mode::ALL {
        let mut store = ParamStore::<f32>::new();
        let model = RiaModel::new(&mut store, cfg.clone(), &mut Rng::new(3));
        let images = ria::nn::init::uniform::<f32>([2, 3, 64, 96], -2.0, 2.0, &mut Rng::new(7));
        let training = matches!(mode, Mode::Train | Mode::TrainSynced | Mode::TrainTraced | Mode::Frozen);
        let ops = |tape: &mut Tape<'_, f32>| {
            let x = tape.input(images.clone());
            let features = model.encoder.features(tape, x, training);
            tape.count_ops();
            if training {
                model.decoder.teacher_forcing(tape, features, &[vec![1, 1], vec![4, 5]]);
            } else {
                let decode = DecodeConfig { sos: 1, eos: 2, max_len: 2, attend: Attend::Model };
                greedy(&model.decoder, tape, features, &decode);
            }
            tape.ops_run().iter().map(|(name, n)| format!("{name} ×{n}")).collect::<Vec<_>>().join(", ")
        };
        let line = match mode {
            // Synchronized batch norm needs ranks: its decoder is Train's.
            Mode::TrainSynced => continue,
            Mode::Frozen => ops(&mut Tape::frozen(&mut store, ria::ops::frozen::Branches::record())),
            Mode::Train => ops(&mut Tape::new(&mut store)),
            Mode::TrainTraced => {
                let mut tape = Tape::new(&mut store);
                tape.start_tagging();
                ops(&mut tape)
            }
            Mode::Inference => ops(&mut Tape::inference(&mut store)),
            Mode::Traced => {
                let mut tape = Tape::inference(&mut store);
                tape.start_trace();
                ops(&mut tape)
            }
        };
        listing += &format!("{mode:?}: {line}\n");
    }
    assert_eq!(listing, EXPECTED_DECODER_OPS, "the ops the decoder runs changed:\n{listing}");
}

const EXPECTED_DECODER_OPS: &str = concat!(
    "Train: decoder_teacher_forcing ×1, linear ×3, mean ×1\n",
    "TrainTraced: decoder_teacher_forcing ×1, linear ×3, mean ×1\n",
    "Inference: decoder_step ×2, linear ×3, mean ×1, transpose ×4\n",
    "Traced: decoder_step ×2, linear ×3, mean ×1, transpose ×4\n",
    "Frozen: decoder_teacher_forcing ×1, linear ×3, mean ×1\n",
);

const EXPECTED_OPS: &str = concat!(
    "resnet Train: add_relu ×5, batchnorm2d(train) ×9, batchnorm2d(train)+relu ×11, conv2d ×20, maxpool2d ×1, reshape ×1, transpose ×1\n",
    "resnet TrainSynced: add_relu ×5, batchnorm2d(train, synchronized) ×20, conv2d ×20, maxpool2d ×1, relu ×11, reshape ×1, transpose ×1\n",
    "resnet TrainTraced: add_relu ×5, batchnorm2d(train) ×20, conv2d ×20, maxpool2d ×1, relu ×11, reshape ×1, transpose ×1\n",
    "resnet Inference: conv2d+batchnorm2d(eval) ×4, conv2d+batchnorm2d(eval)+add+relu ×5, conv2d+batchnorm2d(eval)+relu ×11, maxpool2d ×1, reshape ×1, transpose ×1\n",
    "resnet Traced: add_relu ×5, batchnorm2d(eval) ×20, conv2d ×20, maxpool2d ×1, relu ×11, reshape ×1, transpose ×1\n",
    "resnet Frozen: add ×5, batchnorm2d(train) ×20, conv2d ×20, maxpool2d ×1, relu ×16, reshape ×1, transpose ×1\n",
    "mobilenet_v2 Train: add ×5, batchnorm2d(train) ×12, batchnorm2d(train)+relu6 ×25, conv2d ×37, reshape ×1, transpose ×1\n",
    "mobilenet_v2 TrainSynced: add ×5, batchnorm2d(train, synchronized) ×37, conv2d ×37, relu6 ×25, reshape ×1, transpose ×1\n",
    "mobilenet_v2 TrainTraced: add ×5, batchnorm2d(train) ×37, conv2d ×37, relu6 ×25, reshape ×1, transpose ×1\n",
    "mobilenet_v2 Inference: conv2d+batchnorm2d(eval) ×7, conv2d+batchnorm2d(eval)+add ×5, conv2d+batchnorm2d(eval)+relu6 ×3, expansion+depthwise: conv2d+batchnorm2d(eval)+act, twice ×11, reshape ×1, transpose ×1\n",
    "mobilenet_v2 Traced: add ×5, batchnorm2d(eval) ×37, conv2d ×37, relu6 ×25, reshape ×1, transpose ×1\n",
    "mobilenet_v2 Frozen: add ×5, batchnorm2d(train) ×37, conv2d ×37, relu6 ×25, reshape ×1, transpose ×1\n",
);
