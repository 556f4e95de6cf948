//! Checkpoints as safetensors files, with PyTorch's names and layouts, so a `ria`
//! checkpoint loads into the reference PyTorch model (`tools/reference_model.py`) and a
//! PyTorch state_dict saved with `safetensors.torch.save_file` loads into `ria`.
//!
//! - Saved: every store entry as F32, except `num_batches_tracked`, which PyTorch keeps
//!   as an I64 scalar. Metadata holds `format: pt` and whatever the caller adds (the
//!   model's configuration).
//! - Loaded: F32 as is; F16, BF16 and F64 converted; I64 only for `num_batches_tracked`;
//!   any other dtype is an error. Loading is strict: a missing key, an unexpected key or
//!   a shape mismatch is an error naming the key (and both shapes).
//! - A torchvision backbone's own state_dict (names without `encoder.`, with its `fc.*`
//!   or `classifier.*` head) loads as the encoder: its names get the `encoder.` prefix,
//!   the head is ignored, and the decoder keeps its values.

use crate::error::{Error, Result};
use crate::params::ParamStore;
use crate::tensor::Tensor;
use ria_kernels::Float;
use safetensors::tensor::{Dtype, SafeTensors, TensorView};
use std::collections::{BTreeMap, HashMap};
use std::path::Path;

// safetensors is little-endian, and the byte views (bytemuck) are native-endian.
#[cfg(not(target_endian = "little"))]
compile_error!("ria reads and writes safetensors through native byte views: little-endian targets only");

/// The largest JSON header accepted (the header of ResNet50's checkpoint is about 30 KB).
pub const MAX_HEADER_BYTES: u64 = 16 << 20;

/// Checks the 8-byte header length against the limit and the file's size before the
/// header is parsed.
fn check_header(bytes: &[u8]) -> Result<()> {
    let Some(len) = bytes.get(..8) else {
        return Err(Error::new(format!(
            "not a safetensors file: {} bytes, shorter than the 8-byte header length",
            bytes.len()
        )));
    };
    let n = u64::from_le_bytes(len.try_into().expect("8 bytes"));
    // A header length is a small number: 8 printable bytes are text (JSON, a CSV, …).
    if n > MAX_HEADER_BYTES && len.iter().all(|b| b.is_ascii_graphic() || b.is_ascii_whitespace()) {
        return Err(Error::new(format!(
            "not a safetensors file: it begins with text ({:?}); --weights takes a .safetensors checkpoint",
            String::from_utf8_lossy(len)
        )));
    }
    if n > MAX_HEADER_BYTES {
        return Err(Error::new(format!("the header claims {n} bytes, over the {MAX_HEADER_BYTES}-byte limit")));
    }
    if n > bytes.len() as u64 - 8 {
        return Err(Error::new(format!(
            "the header claims {n} bytes but the file has {} after the length: truncated",
            bytes.len() - 8
        )));
    }
    Ok(())
}

/// Keys of a torchvision classifier head, ignored when a backbone loads as an encoder.
const HEAD_PREFIXES: [&str; 2] = ["fc.", "classifier."];

#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub struct LoadOptions {
    /// Load only the entries under `encoder.`; the others keep their values.
    pub encoder_only: bool,
}

/// What a load did.
#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub struct LoadReport {
    pub loaded: usize,
    /// Head keys of a torchvision state_dict that were skipped.
    pub ignored: Vec<String>,
    /// True when the file was a bare backbone state_dict.
    pub backbone: bool,
    pub metadata: BTreeMap<String, String>,
}

/// The bytes of a safetensors file holding every store entry.
pub fn to_bytes<T: Float>(store: &ParamStore<T>, metadata: &BTreeMap<String, String>) -> Result<Vec<u8>> {
    let mut buffers: Vec<(String, Dtype, Vec<usize>, Vec<u8>)> = Vec::with_capacity(store.len());
    for e in store.entries() {
        let shape = e.value.shape.dims().to_vec();
        let (dtype, bytes) = if is_counter(&e.name) {
            (Dtype::I64, e.value.data.iter().flat_map(|v| (v.to_f64().round() as i64).to_le_bytes()).collect())
        } else {
            (Dtype::F32, e.value.data.iter().flat_map(|v| (v.to_f64() as f32).to_le_bytes()).collect())
        };
        buffers.push((e.name.clone(), dtype, shape, bytes));
    }
    let views: Vec<(String, TensorView<'_>)> = buffers
        .iter()
        .map(|(name, dtype, shape, bytes)| {
            TensorView::new(*dtype, shape.clone(), bytes)
                .map(|v| (name.clone(), v))
                .map_err(|e| Error::new(format!("{name}: {e}")))
        })
        .collect::<Result<_>>()?;
    let mut info: HashMap<String, String> = metadata.iter().map(|(k, v)| (k.clone(), v.clone())).collect();
    info.insert("format".into(), "pt".into());
    let bytes =
        safetensors::serialize(views, Some(info)).map_err(|e| Error::new(format!("serializing weights: {e}")))?;
    Ok(canonical_header(bytes))
}

/// safetensors writes the metadata in a HashMap's order, which changes from process to
/// process; the same weights then give different bytes. This writes the header again with
/// every key in sorted order (the same JSON, so the same length; should it ever differ,
/// the file is returned as it was).
fn canonical_header(mut bytes: Vec<u8>) -> Vec<u8> {
    let len = u64::from_le_bytes(bytes[..8].try_into().expect("8 bytes")) as usize;
    let Ok(header) = serde_json::from_slice::<serde_json::Value>(&bytes[8..8 + len]) else { return bytes };
    // serde_json's maps are BTreeMaps here: serializing sorts every object's keys.
    let Ok(sorted) = serde_json::to_vec(&header) else { return bytes };
    if sorted.len() > len {
        return bytes;
    }
    bytes[8..8 + sorted.len()].copy_from_slice(&sorted);
    bytes[8 + sorted.len()..8 + len].fill(b' ');
    bytes
}

/// Saves the store atomically.
pub fn save<T: Float>(store: &ParamStore<T>, path: &Path, metadata: &BTreeMap<String, String>) -> Result<()> {
    let bytes = to_bytes(store, metadata)?;
    crate::io::write_atomic(path, &bytes)
}

/// Reads a file and loads it into the store; errors name the file.
pub fn load<T: Float>(store: &mut ParamStore<T>, path: &Path, opts: &LoadOptions) -> Result<LoadReport> {
    let bytes = std::fs::read(path).map_err(|e| Error::new(format!("reading {}: {e}", path.display())))?;
    load_bytes(store, &bytes, opts).map_err(|e| e.context(path.display()))
}

/// Only the metadata of a safetensors file (the model configuration lives there).
pub fn read_metadata(path: &Path) -> Result<BTreeMap<String, String>> {
    let bytes = std::fs::read(path).map_err(|e| Error::new(format!("reading {}: {e}", path.display())))?;
    check_header(&bytes).map_err(|e| e.context(path.display()))?;
    let (_, meta) = SafeTensors::read_metadata(&bytes)
        .map_err(|e| Error::new(format!("{}: not a safetensors file ({e})", path.display())))?;
    Ok(meta.metadata().clone().unwrap_or_default().into_iter().collect())
}

/// A safetensors file's metadata and the number of values its tensors hold (from the
/// header alone; a header whose tensors do not fit the file is an error).
pub fn header_summary(bytes: &[u8]) -> Result<(BTreeMap<String, String>, usize)> {
    check_header(bytes)?;
    let file =
        SafeTensors::deserialize(bytes).map_err(|e| Error::new(format!("not a valid safetensors file ({e})")))?;
    let (_, meta) =
        SafeTensors::read_metadata(bytes).map_err(|e| Error::new(format!("not a valid safetensors file ({e})")))?;
    let elements = file.iter().map(|(_, t)| t.shape().iter().product::<usize>()).sum();
    Ok((meta.metadata().clone().unwrap_or_default().into_iter().collect(), elements))
}

/// Loads a safetensors file's bytes into the store; see the module docs for the rules.
pub fn load_bytes<T: Float>(store: &mut ParamStore<T>, bytes: &[u8], opts: &LoadOptions) -> Result<LoadReport> {
    check_header(bytes)?;
    let file =
        SafeTensors::deserialize(bytes).map_err(|e| Error::new(format!("not a valid safetensors file ({e})")))?;
    let (_, meta) =
        SafeTensors::read_metadata(bytes).map_err(|e| Error::new(format!("not a valid safetensors file ({e})")))?;
    let mut report = LoadReport {
        metadata: meta.metadata().clone().unwrap_or_default().into_iter().collect(),
        ..LoadReport::default()
    };
    // Sorted: the first key at fault is the same on every run.
    let mut names: Vec<String> = file.names().into_iter().map(str::to_string).collect();
    names.sort();
    report.backbone = !names.iter().any(|n| n.starts_with("encoder.") || n.starts_with("decoder."));
    let encoder_only = opts.encoder_only || report.backbone;
    let prefix = if report.backbone { "" } else { "encoder." };
    let file_family = encoder_family(names.iter().map(String::as_str), prefix);
    let model_names: Vec<String> = store.ids().map(|id| store.name(id).to_string()).collect();
    let model_family = encoder_family(model_names.iter().map(String::as_str), "encoder.");
    if let (Some(found), Some(want)) = (file_family, model_family) {
        if found != want {
            return Err(Error::new(format!(
                "this checkpoint's encoder is a {found}, the model's a {want}: give weights of a {want}, or train a {found} (--arch {})",
                if found == "MobileNetV2" { "mobilenet_v2" } else { "resnet50" }
            )));
        }
    }

    // File key → store name.
    let mut by_store_name: HashMap<String, String> = HashMap::new();
    for key in &names {
        if report.backbone && HEAD_PREFIXES.iter().any(|p| key.starts_with(p)) {
            report.ignored.push(key.clone());
            continue;
        }
        let store_name = if report.backbone { format!("encoder.{key}") } else { key.clone() };
        if store.id(&store_name).is_none() {
            if encoder_only && !store_name.starts_with("encoder.") {
                report.ignored.push(key.clone());
                continue;
            }
            return Err(Error::new(format!("unexpected key {key}: the model has no such entry")));
        }
        by_store_name.insert(store_name, key.clone());
    }

    // Check everything before changing anything: a failed load leaves the store as it was.
    let mut staged: Vec<(crate::params::ParamId, Vec<T>)> = Vec::new();
    for id in store.ids() {
        let name = store.name(id).to_string();
        if encoder_only && !name.starts_with("encoder.") {
            continue;
        }
        let Some(key) = by_store_name.get(&name) else {
            return Err(Error::new(format!("missing key {name} (shape {})", store.shape(id))));
        };
        let view = file.tensor(key).map_err(|e| Error::new(format!("{key}: {e}")))?;
        let want = store.shape(id).clone();
        if view.shape() != want.dims() {
            return Err(Error::new(format!("{key}: shape {:?} in the file, {} in the model", view.shape(), want)));
        }
        staged.push((id, decode(key, &view)?));
    }
    for (id, data) in staged {
        store.value_mut(id).data = data;
        report.loaded += 1;
    }
    report.ignored.sort();
    Ok(report)
}

/// The encoder a set of tensor names belongs to, from the names torchvision gives its
/// first layer: ResNet's `conv1` and MobileNetV2's `features.0` (`prefix` before them).
fn encoder_family<'a>(mut names: impl Iterator<Item = &'a str>, prefix: &str) -> Option<&'static str> {
    names.find_map(|n| {
        let rest = n.strip_prefix(prefix)?;
        if rest.starts_with("conv1.") || rest.starts_with("layer1.") {
            Some("ResNet50")
        } else if rest.starts_with("features.") {
            Some("MobileNetV2")
        } else {
            None
        }
    })
}

fn is_counter(name: &str) -> bool {
    name.ends_with("num_batches_tracked")
}

/// A tensor's little-endian bytes as T.
fn decode<T: Float>(key: &str, view: &TensorView<'_>) -> Result<Vec<T>> {
    let bytes = view.data();
    let values: Vec<T> = match view.dtype() {
        // The file's bytes need not be aligned for f32: pod_collect_to_vec copies them.
        Dtype::F32 => {
            bytemuck::pod_collect_to_vec::<u8, f32>(bytes).into_iter().map(|v| T::from_f64(v as f64)).collect()
        }
        Dtype::F64 => bytemuck::pod_collect_to_vec::<u8, f64>(bytes).into_iter().map(T::from_f64).collect(),
        Dtype::F16 => {
            bytes.chunks_exact(2).map(|b| T::from_f64(half::f16::from_le_bytes([b[0], b[1]]).to_f64())).collect()
        }
        Dtype::BF16 => {
            bytes.chunks_exact(2).map(|b| T::from_f64(half::bf16::from_le_bytes([b[0], b[1]]).to_f64())).collect()
        }
        Dtype::I64 if is_counter(key) => {
            bytes.chunks_exact(8).map(|b| T::from_f64(i64::from_le_bytes(b.try_into().unwrap()) as f64)).collect()
        }
        other => {
            return Err(Error::new(format!(
                "{key}: dtype {other:?} is not supported (F32, F16, BF16 or F64; I64 only for num_batches_tracked)"
            )))
        }
    };
    Ok(values)
}

/// A store entry's data as a Tensor named by the file, for tools that read single tensors.
pub fn read_tensors(path: &Path) -> Result<Vec<(String, Tensor<f32>)>> {
    let bytes = std::fs::read(path).map_err(|e| Error::new(format!("reading {}: {e}", path.display())))?;
    check_header(&bytes).map_err(|e| e.context(path.display()))?;
    let file = SafeTensors::deserialize(&bytes)
        .map_err(|e| Error::new(format!("{}: not a valid safetensors file ({e})", path.display())))?;
    let mut out = Vec::new();
    for (name, view) in file.tensors() {
        let data = decode::<f32>(&name, &view).or_else(|_| match view.dtype() {
            Dtype::I64 => {
                Ok(view.data().chunks_exact(8).map(|b| i64::from_le_bytes(b.try_into().unwrap()) as f32).collect())
            }
            other => Err(Error::new(format!("{name}: dtype {other:?} is not supported"))),
        })?;
        out.push((name, Tensor::from_vec(view.shape(), data)));
    }
    out.sort_by(|a, b| a.0.cmp(&b.0));
    Ok(out)
}

/// Writes named tensors (a trace, a fixture) as F32 safetensors, atomically.
pub fn save_tensors(path: &Path, tensors: &[(String, Tensor<f32>)], metadata: &BTreeMap<String, String>) -> Result<()> {
    let mut seen = std::collections::HashSet::new();
    if let Some((dup, _)) = tensors.iter().find(|(n, _)| !seen.insert(n.as_str())) {
        return Err(Error::new(format!("{}: the name {dup} appears twice", path.display())));
    }
    let buffers: Vec<(String, Vec<usize>, Vec<u8>)> = tensors
        .iter()
        .map(|(n, t)| (n.clone(), t.shape.dims().to_vec(), bytemuck::cast_slice(&t.data).to_vec()))
        .collect();
    let views: Vec<(String, TensorView<'_>)> = buffers
        .iter()
        .map(|(n, s, b)| {
            TensorView::new(Dtype::F32, s.clone(), b)
                .map(|v| (n.clone(), v))
                .map_err(|e| Error::new(format!("{n}: {e}")))
        })
        .collect::<Result<_>>()?;
    let info: HashMap<String, String> = metadata.iter().map(|(k, v)| (k.clone(), v.clone())).collect();
    let bytes = safetensors::serialize(views, Some(info)).map_err(|e| Error::new(format!("serializing: {e}")))?;
    crate::io::write_atomic(path, &canonical_header(bytes))
}
