//! Checkpoints: round trips, PyTorch's conventions, strict loading with errors that name
//! the key, dtype conversion, and torchvision backbones loading as encoders.

use ria::models::seeded::apply_seeded_weights;
use ria::models::{EncoderConfig, MobileNetV2Config, ModelConfig, ResNetConfig, RiaModel};
use ria::params::ParamStore;
use ria::rng::Rng;
use ria::weights::{self, LoadOptions};
use safetensors::tensor::{Dtype, SafeTensors, TensorView};
use std::collections::HashMap;
use std::path::PathBuf;

fn config(gate: bool, hidden: usize) -> ModelConfig {
    ModelConfig {
        encoder: EncoderConfig::ResNet(ResNetConfig { layers: [1, 1, 1, 1], width: 4, output_stride: 32 }),
        hidden,
        embed: 4,
        gate,
        init_state: Default::default(),
        tokens: ["<NULL>", "<SOS>", "<EOS>", "a", "b"].map(String::from).to_vec(),
        image_h: 64,
        image_w: 64,
    }
}

fn seeded_model(cfg: ModelConfig) -> (RiaModel, ParamStore<f32>) {
    let mut store = ParamStore::new();
    let model = RiaModel::new(&mut store, cfg, &mut Rng::new(1));
    apply_seeded_weights(&mut store);
    (model, store)
}

fn temp(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("ria-weights-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    dir.join(name)
}

/// A safetensors file from (name, dtype, shape, bytes).
fn file_with(entries: &[(String, Dtype, Vec<usize>, Vec<u8>)]) -> Vec<u8> {
    let views: Vec<(String, TensorView<'_>)> =
        entries.iter().map(|(n, d, s, b)| (n.clone(), TensorView::new(*d, s.clone(), b).unwrap())).collect();
    safetensors::serialize(views, None::<HashMap<String, String>>).unwrap()
}

/// The store's entries as f32 (i64 for the counters) file entries, names mapped.
fn entries_of(
    store: &ParamStore<f32>,
    rename: impl Fn(&str) -> Option<String>,
) -> Vec<(String, Dtype, Vec<usize>, Vec<u8>)> {
    store
        .entries()
        .iter()
        .filter_map(|e| {
            let name = rename(&e.name)?;
            let (d, b) = if e.name.ends_with("num_batches_tracked") {
                (Dtype::I64, e.value.data.iter().flat_map(|v| (*v as i64).to_le_bytes()).collect())
            } else {
                (Dtype::F32, e.value.data.iter().flat_map(|v| v.to_le_bytes()).collect())
            };
            Some((name, d, e.value.shape.dims().to_vec(), b))
        })
        .collect()
}

#[test]
fn a_checkpoint_round_trips_bit_for_bit_with_its_configuration() {
    let (model, store) = seeded_model(config(true, 6));
    let path = temp("roundtrip.safetensors");
    model.save(&store, &path).unwrap();
    let (loaded_model, loaded) = RiaModel::load(&path).unwrap();
    assert_eq!(loaded_model.cfg, model.cfg);
    for (a, b) in store.entries().iter().zip(loaded.entries()) {
        assert_eq!(a.name, b.name);
        assert_eq!(a.value.data, b.value.data, "{}", a.name);
    }
    // PyTorch's conventions in the file: F32, and num_batches_tracked as an I64 scalar.
    let bytes = std::fs::read(&path).unwrap();
    let file = SafeTensors::deserialize(&bytes).unwrap();
    assert_eq!(file.tensor("encoder.bn1.num_batches_tracked").unwrap().dtype(), Dtype::I64);
    assert_eq!(file.tensor("encoder.bn1.num_batches_tracked").unwrap().shape(), &[] as &[usize]);
    assert_eq!(file.tensor("decoder.lstm.weight_ih").unwrap().dtype(), Dtype::F32);
    assert_eq!(file.tensor("decoder.lstm.weight_ih").unwrap().shape(), &[4 * 6, 6 + 4]);
}

#[test]
fn strict_loading_names_the_missing_key() {
    let (model, store) = seeded_model(config(false, 6));
    let path = temp("no_gate.safetensors");
    model.save(&store, &path).unwrap();
    let (_, mut with_gate) = seeded_model(config(true, 6));
    let before = with_gate.clone();
    let err = weights::load(&mut with_gate, &path, &LoadOptions::default()).unwrap_err().to_string();
    assert!(err.contains("missing key decoder.gate.weight") && err.contains("[6, 6]"), "{err}");
    assert!(err.contains("no_gate.safetensors"), "the error names the file: {err}");
    for (a, b) in before.entries().iter().zip(with_gate.entries()) {
        assert_eq!(a.value.data, b.value.data, "a failed load changed {}", a.name);
    }
}

#[test]
fn strict_loading_names_the_unexpected_key() {
    let (model, store) = seeded_model(config(true, 6));
    let path = temp("gate.safetensors");
    model.save(&store, &path).unwrap();
    let (_, mut no_gate) = seeded_model(config(false, 6));
    let err = weights::load(&mut no_gate, &path, &LoadOptions::default()).unwrap_err().to_string();
    assert!(err.contains("unexpected key decoder.gate."), "{err}");
}

#[test]
fn strict_loading_names_the_key_and_both_shapes_on_a_mismatch() {
    let (model, store) = seeded_model(config(false, 6));
    let path = temp("hidden6.safetensors");
    model.save(&store, &path).unwrap();
    let (_, mut other) = seeded_model(config(false, 8));
    let err = weights::load(&mut other, &path, &LoadOptions::default()).unwrap_err().to_string();
    assert!(err.contains("decoder.proj.weight: shape [6, 128] in the file, [8, 128] in the model"), "{err}");
}

#[test]
fn f16_bf16_and_f64_are_converted_and_other_dtypes_refused() {
    let (_, store) = seeded_model(config(false, 6));
    for dtype in [Dtype::F64, Dtype::F16, Dtype::BF16] {
        let entries: Vec<_> = entries_of(&store, |n| Some(n.to_string()))
            .into_iter()
            .map(|(n, d, s, b)| {
                if d != Dtype::F32 {
                    return (n, d, s, b);
                }
                let vals = b.chunks_exact(4).map(|c| f32::from_le_bytes(c.try_into().unwrap()));
                let bytes: Vec<u8> = match dtype {
                    Dtype::F64 => vals.flat_map(|v| (v as f64).to_le_bytes()).collect(),
                    Dtype::F16 => vals.flat_map(|v| half::f16::from_f32(v).to_le_bytes()).collect(),
                    _ => vals.flat_map(|v| half::bf16::from_f32(v).to_le_bytes()).collect(),
                };
                (n, dtype, s, bytes)
            })
            .collect();
        let mut target = ParamStore::new();
        RiaModel::new(&mut target, config(false, 6), &mut Rng::new(9));
        weights::load_bytes(&mut target, &file_with(&entries), &LoadOptions::default()).unwrap();
        // F64 is exact; F16 keeps 11 significant bits, BF16 8.
        let tol: f32 = match dtype {
            Dtype::F64 => 0.0,
            Dtype::F16 => 1e-3,
            _ => 8e-3,
        };
        for (a, b) in store.entries().iter().zip(target.entries()) {
            for (x, y) in a.value.data.iter().zip(&b.value.data).map(|(x, y): (&f32, &f32)| (*x, *y)) {
                assert!((x - y).abs() <= tol * x.abs().max(1e-2), "{dtype:?} {}: {x} vs {y}", a.name);
            }
        }
    }
    let mut entries = entries_of(&store, |n| Some(n.to_string()));
    let i = entries.iter().position(|e| e.0 == "decoder.out.bias").unwrap();
    let n = entries[i].2.iter().product::<usize>();
    entries[i] = ("decoder.out.bias".into(), Dtype::I32, entries[i].2.clone(), vec![0u8; 4 * n]);
    let mut target = store.clone();
    let err = weights::load_bytes(&mut target, &file_with(&entries), &LoadOptions::default()).unwrap_err().to_string();
    assert!(err.contains("decoder.out.bias: dtype I32 is not supported"), "{err}");
}

#[test]
fn a_torchvision_state_dict_loads_as_the_encoder() {
    // tools/make_fixtures.py: torchvision.models.mobilenet_v2(width_mult=0.25, num_classes=10,
    // one block per stage), seeded, saved with safetensors.torch.save_file.
    let path =
        PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/mobilenet_v2_tiny_torchvision.safetensors");
    let cfg = ModelConfig {
        encoder: EncoderConfig::MobileNetV2(MobileNetV2Config { width: 0.25, max_repeats: Some(1), output_stride: 32 }),
        ..config(true, 6)
    };
    let mut store = ParamStore::<f32>::new();
    RiaModel::new(&mut store, cfg, &mut Rng::new(3));
    let decoder_before: Vec<Vec<f32>> =
        store.entries().iter().filter(|e| e.name.starts_with("decoder.")).map(|e| e.value.data.clone()).collect();
    let report = weights::load(&mut store, &path, &LoadOptions::default()).unwrap();
    assert!(report.backbone);
    assert_eq!(report.ignored, vec!["classifier.1.bias".to_string(), "classifier.1.weight".to_string()]);
    // The loaded values are the seeded ones torchvision held.
    let mut expected = store.clone();
    apply_seeded_weights(&mut expected);
    for (a, b) in store.entries().iter().zip(expected.entries()).filter(|(a, _)| a.name.starts_with("encoder.")) {
        assert_eq!(a.value.data, b.value.data, "{}", a.name);
    }
    let decoder_after: Vec<Vec<f32>> =
        store.entries().iter().filter(|e| e.name.starts_with("decoder.")).map(|e| e.value.data.clone()).collect();
    assert_eq!(decoder_before, decoder_after, "loading a backbone changed the decoder");
    assert_eq!(report.loaded, store.entries().iter().filter(|e| e.name.starts_with("encoder.")).count());
}

#[test]
fn an_encoder_only_file_needs_the_encoder_only_option() {
    let (_, store) = seeded_model(config(false, 6));
    let bytes = file_with(&entries_of(&store, |n| n.starts_with("encoder.").then(|| n.to_string())));
    let mut target = store.clone();
    let err = weights::load_bytes(&mut target, &bytes, &LoadOptions::default()).unwrap_err().to_string();
    assert!(err.contains("missing key decoder."), "{err}");
    let report = weights::load_bytes(&mut target, &bytes, &LoadOptions { encoder_only: true }).unwrap();
    assert_eq!(report.loaded, store.entries().iter().filter(|e| e.name.starts_with("encoder.")).count());
}

#[test]
fn garbage_is_an_error_not_a_panic() {
    let (_, mut store) = seeded_model(config(false, 6));
    // Empty, too short, a header length past the end, and a valid file with nothing in it.
    for bytes in [&b""[..], b"12345678", b"\xff\xff\xff\xff\xff\xff\xff\xff{}", b"\x02\x00\x00\x00\x00\x00\x00\x00{}"] {
        assert!(weights::load_bytes(&mut store, bytes, &LoadOptions::default()).is_err(), "{bytes:?} loaded");
    }
    let err = weights::load(&mut store, std::path::Path::new("/no/such/file.safetensors"), &LoadOptions::default())
        .unwrap_err();
    assert!(err.to_string().contains("/no/such/file.safetensors"), "{err}");
}

// ---- ria inspect -------------------------------------------------------------------

#[test]
fn inspect_lists_every_entry_with_its_kind_and_statistics() {
    use ria::inspect::inspect_bytes;
    let (model, store) = seeded_model(config(true, 8));
    let bytes = weights::to_bytes(&store, &model.metadata()).unwrap();
    let f = inspect_bytes(&bytes).unwrap();
    let m = f.model.as_ref().expect("a ria checkpoint describes its model");
    assert!(m.matches.exact(), "{:?}", m.matches);
    assert_eq!(f.tensors.len(), store.len());
    assert_eq!(f.values, store.entries().iter().map(|e| e.value.data.len()).sum::<usize>());
    let trained: usize = store
        .entries()
        .iter()
        .filter(|e| e.kind == ria::params::EntryKind::Parameter)
        .map(|e| e.value.data.len())
        .sum();
    assert_eq!(m.parameters, trained);
    assert_eq!(m.by_module.iter().map(|(_, n)| n).sum::<usize>(), trained);
    // Every tensor's figures are those of the store's values.
    for e in store.entries() {
        let t = f.tensors.iter().find(|t| t.name == e.name).unwrap();
        assert_eq!(t.shape, e.value.shape.dims());
        let v: Vec<f64> = e.value.data.iter().map(|&x| x as f64).collect();
        let mean = v.iter().sum::<f64>() / v.len() as f64;
        let min = v.iter().copied().fold(f64::INFINITY, f64::min);
        assert!((t.stats.mean - mean).abs() <= 1e-12 * mean.abs().max(1.0), "{}", e.name);
        assert_eq!(t.stats.min, min, "{}", e.name);
        let kind = if e.kind == ria::params::EntryKind::Parameter { "parameter" } else { "buffer" };
        assert_eq!(t.kind, Some(kind), "{}", e.name);
    }
    // PyTorch's order: layer1.2 before layer1.10.
    let names: Vec<&str> = f.tensors.iter().map(|t| t.name.as_str()).collect();
    let mut sorted = names.clone();
    sorted.sort_by(|a, b| ria::inspect::natural_order(a, b));
    assert_eq!(names, sorted);
    assert_eq!(ria::inspect::natural_order("a.2.w", "a.10.w"), std::cmp::Ordering::Less);
}

#[test]
fn inspect_flags_non_finite_values_and_entries_the_model_does_not_have() {
    use ria::inspect::{inspect_bytes, value_stats};
    let s = value_stats(&[1.0, f64::NAN, 3.0, 0.0, f64::INFINITY]);
    assert_eq!((s.min, s.max, s.non_finite), (0.0, 3.0, 2));
    assert!((s.mean - 4.0 / 3.0).abs() < 1e-15 && (s.zeros - 0.2).abs() < 1e-15);
    assert!(
        (s.std - (((1.0f64 - 4.0 / 3.0).powi(2) + (3.0f64 - 4.0 / 3.0).powi(2) + (16.0 / 9.0)) / 3.0).sqrt()).abs()
            < 1e-15
    );

    // Metadata of one model over the tensors of another: the shapes that differ are named.
    let (small, _) = seeded_model(config(true, 8));
    let (_, mut big) = seeded_model(config(true, 12));
    big.value_mut(big.id("decoder.out.bias").unwrap()).data[0] = f32::NAN;
    let bytes = weights::to_bytes(&big, &small.metadata()).unwrap();
    let f = inspect_bytes(&bytes).unwrap();
    let m = f.model.unwrap();
    assert!(!m.matches.exact());
    assert!(m.matches.wrong_shape.iter().any(|l| l.starts_with("decoder.init_h.weight")), "{:?}", m.matches);
    let bias = f.tensors.iter().find(|t| t.name == "decoder.out.bias").unwrap();
    assert_eq!(bias.stats.non_finite, 1);

    // A gateless model's metadata over a gated model's tensors: the gate is unexpected.
    let (no_gate, _) = seeded_model(config(false, 8));
    let (_, gated) = seeded_model(config(true, 8));
    let m = inspect_bytes(&weights::to_bytes(&gated, &no_gate.metadata()).unwrap()).unwrap().model.unwrap();
    assert!(m.matches.unexpected.iter().any(|n| n.starts_with("decoder.gate.")), "{:?}", m.matches);
    assert!(m.matches.missing.is_empty());
    // Not a safetensors file: an error, not a panic.
    assert!(inspect_bytes(b"hello").is_err());
}
