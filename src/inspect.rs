//! `ria inspect`: what a checkpoint holds, read before it is trusted.
//!
//! For any safetensors file (a `ria` checkpoint, a run's `state.safetensors`, a
//! torchvision export): its metadata, and for every tensor its name, dtype, shape, number
//! of values and value statistics (min, max, mean, standard deviation, share of zeros,
//! count of NaN and ±∞), computed in f64 over the stored values. For a `ria` checkpoint
//! also the model its `ria.model` metadata describes, which of its entries are trained
//! parameters and which buffers, the parameter counts by module, and whether the file
//! holds exactly that model's entries with the right shapes. For a run folder
//! (config.json, model.safetensors, state.safetensors) also where the run stands and its
//! history, epoch by epoch.
//!
//! Nothing here changes a file; every figure is computed from the bytes read.

use crate::error::{Error, Result};
use crate::models::{ModelConfig, RiaModel};
use crate::params::{EntryKind, ParamStore};
use crate::rng::Rng;
use crate::train::state::{read_progress, Progress};
use safetensors::tensor::{Dtype, SafeTensors, TensorView};
use serde::Serialize;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

/// Value statistics of one tensor, over its stored values converted to f64.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct ValueStats {
    pub min: f64,
    pub max: f64,
    pub mean: f64,
    /// Population standard deviation (divided by n).
    pub std: f64,
    /// Share of values exactly zero.
    pub zeros: f64,
    /// NaN and ±∞ values (left out of the other figures).
    pub non_finite: usize,
}

#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct TensorInfo {
    pub name: String,
    pub dtype: String,
    pub shape: Vec<usize>,
    pub values: usize,
    /// "parameter" or "buffer" in the model the metadata describes; absent otherwise.
    pub kind: Option<&'static str>,
    pub stats: ValueStats,
}

/// How the file's entries match the model its metadata describes.
#[derive(Clone, Debug, Default, PartialEq, Serialize)]
pub struct ModelMatch {
    pub missing: Vec<String>,
    pub unexpected: Vec<String>,
    /// "name: file [..] against model [..]".
    pub wrong_shape: Vec<String>,
}

impl ModelMatch {
    pub fn exact(&self) -> bool {
        self.missing.is_empty() && self.unexpected.is_empty() && self.wrong_shape.is_empty()
    }
}

#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct ModelSummary {
    pub config: ModelConfig,
    pub parameters: usize,
    pub buffer_values: usize,
    /// Parameter values by the first two parts of their names (`encoder.features`, …).
    pub by_module: Vec<(String, usize)>,
    pub matches: ModelMatch,
}

#[derive(Clone, Debug, Serialize)]
pub struct FileInspection {
    pub path: PathBuf,
    pub bytes: usize,
    pub metadata: BTreeMap<String, String>,
    pub tensors: Vec<TensorInfo>,
    pub values: usize,
    pub model: Option<ModelSummary>,
}

#[derive(Clone, Debug, Serialize)]
pub struct RunInspection {
    pub dir: PathBuf,
    /// config.json as written by `ria train`.
    pub config: Option<serde_json::Value>,
    /// From state.safetensors: where the run stands and its history.
    pub progress: Option<Progress>,
    pub model: Option<FileInspection>,
}

/// Inspects one safetensors file.
pub fn inspect_file(path: &Path) -> Result<FileInspection> {
    let bytes = std::fs::read(path).map_err(|e| Error::new(format!("reading {}: {e}", path.display())))?;
    inspect_bytes(&bytes)
        .map(|mut f| {
            f.path = path.to_path_buf();
            f
        })
        .map_err(|e| e.context(path.display()))
}

/// `inspect_file` on a file's bytes.
pub fn inspect_bytes(bytes: &[u8]) -> Result<FileInspection> {
    let (metadata, values) = crate::weights::header_summary(bytes)?;
    let file =
        SafeTensors::deserialize(bytes).map_err(|e| Error::new(format!("not a valid safetensors file ({e})")))?;
    let mut tensors: Vec<TensorInfo> =
        file.tensors().into_iter().map(|(name, view)| tensor_info(name, &view)).collect::<Result<_>>()?;
    tensors.sort_by(|a, b| natural_order(&a.name, &b.name));
    let model = match metadata.get(crate::models::ria::CONFIG_KEY) {
        Some(json) => Some(model_summary(json, values, &mut tensors)?),
        None => None,
    };
    Ok(FileInspection { path: PathBuf::new(), bytes: bytes.len(), metadata, tensors, values, model })
}

/// Dotted names with their numbered parts compared as numbers, as PyTorch lists them:
/// `features.2` before `features.10`.
pub fn natural_order(a: &str, b: &str) -> std::cmp::Ordering {
    let key = |s: &str| -> Vec<(u64, String)> {
        s.split('.').map(|p| p.parse::<u64>().map_or((u64::MAX, p.to_string()), |n| (n, String::new()))).collect()
    };
    key(a).cmp(&key(b))
}

fn tensor_info(name: String, view: &TensorView<'_>) -> Result<TensorInfo> {
    let data = view.data();
    let values: Vec<f64> = match view.dtype() {
        Dtype::F32 => data.chunks_exact(4).map(|b| f32::from_le_bytes(b.try_into().unwrap()) as f64).collect(),
        Dtype::F64 => data.chunks_exact(8).map(|b| f64::from_le_bytes(b.try_into().unwrap())).collect(),
        Dtype::F16 => data.chunks_exact(2).map(|b| half::f16::from_le_bytes([b[0], b[1]]).to_f64()).collect(),
        Dtype::BF16 => data.chunks_exact(2).map(|b| half::bf16::from_le_bytes([b[0], b[1]]).to_f64()).collect(),
        Dtype::I64 => data.chunks_exact(8).map(|b| i64::from_le_bytes(b.try_into().unwrap()) as f64).collect(),
        Dtype::I32 => data.chunks_exact(4).map(|b| i32::from_le_bytes(b.try_into().unwrap()) as f64).collect(),
        Dtype::U8 => data.iter().map(|&b| b as f64).collect(),
        other => return Err(Error::new(format!("{name}: dtype {other:?} is not supported"))),
    };
    Ok(TensorInfo {
        name,
        dtype: format!("{:?}", view.dtype()),
        shape: view.shape().to_vec(),
        values: values.len(),
        kind: None,
        stats: value_stats(&values),
    })
}

/// Min, max, mean, population std and share of zeros over the finite values; two
/// passes (mean, then squared deviations) so the std does not cancel.
pub fn value_stats(values: &[f64]) -> ValueStats {
    let finite: Vec<f64> = values.iter().copied().filter(|v| v.is_finite()).collect();
    let non_finite = values.len() - finite.len();
    if finite.is_empty() {
        return ValueStats { min: f64::NAN, max: f64::NAN, mean: f64::NAN, std: f64::NAN, zeros: 0.0, non_finite };
    }
    let n = finite.len() as f64;
    let mean = finite.iter().sum::<f64>() / n;
    let var = finite.iter().map(|v| (v - mean) * (v - mean)).sum::<f64>() / n;
    ValueStats {
        min: finite.iter().copied().fold(f64::INFINITY, f64::min),
        max: finite.iter().copied().fold(f64::NEG_INFINITY, f64::max),
        mean,
        std: var.sqrt(),
        zeros: finite.iter().filter(|&&v| v == 0.0).count() as f64 / values.len() as f64,
        non_finite,
    }
}

/// Builds the model the metadata's `json` describes (within the file's own `elements`,
/// as `RiaModel` does) and matches its entries with the file's; marks each tensor's kind.
fn model_summary(json: &str, elements: usize, tensors: &mut [TensorInfo]) -> Result<ModelSummary> {
    let config: ModelConfig = serde_json::from_str(json)
        .map_err(|e| Error::new(format!("metadata ria.model is not a model configuration: {e}")))?;
    config.check()?;
    let mut store = ParamStore::<f32>::with_budget(elements);
    RiaModel::new(&mut store, config.clone(), &mut Rng::new(0));
    if let Some(entry) = store.over_budget() {
        return Err(Error::new(format!(
            "metadata ria.model describes a model larger than the file's {elements} values (it does not fit at {entry})"
        )));
    }
    let mut matches = ModelMatch::default();
    let mut by_module: BTreeMap<String, usize> = BTreeMap::new();
    let (mut parameters, mut buffer_values) = (0, 0);
    for e in store.entries() {
        let count = e.value.data.len();
        match e.kind {
            EntryKind::Parameter => {
                parameters += count;
                let module: Vec<&str> = e.name.split('.').take(2).collect();
                *by_module.entry(module.join(".")).or_default() += count;
            }
            EntryKind::Buffer => buffer_values += count,
        }
        match tensors.iter_mut().find(|t| t.name == e.name) {
            None => matches.missing.push(e.name.clone()),
            Some(t) => {
                t.kind = Some(if e.kind == EntryKind::Parameter { "parameter" } else { "buffer" });
                if t.shape != e.value.shape.dims() {
                    matches.wrong_shape.push(format!(
                        "{}: file {:?} against model {:?}",
                        e.name,
                        t.shape,
                        e.value.shape.dims()
                    ));
                }
            }
        }
    }
    matches.unexpected = tensors.iter().filter(|t| store.id(&t.name).is_none()).map(|t| t.name.clone()).collect();
    Ok(ModelSummary { config, parameters, buffer_values, by_module: by_module.into_iter().collect(), matches })
}

/// Inspects a run folder: its configuration, its state and its model.
pub fn inspect_run(dir: &Path) -> Result<RunInspection> {
    let read_json = |p: PathBuf| -> Result<serde_json::Value> {
        let text = std::fs::read_to_string(&p).map_err(|e| Error::new(format!("reading {}: {e}", p.display())))?;
        serde_json::from_str(&text).map_err(|e| Error::new(format!("{}: not JSON ({e})", p.display())))
    };
    let present = |name: &str| Some(dir.join(name)).filter(|p| p.is_file());
    let config = present("config.json").map(read_json).transpose()?;
    let progress = present("state.safetensors").map(|p| read_progress(&p)).transpose()?;
    let model = present("model.safetensors").map(|p| inspect_file(&p)).transpose()?;
    if config.is_none() && progress.is_none() && model.is_none() {
        return Err(Error::new(format!(
            "{}: not a run folder (no config.json, state.safetensors or model.safetensors)",
            dir.display()
        )));
    }
    Ok(RunInspection { dir: dir.to_path_buf(), config, progress, model })
}
