//! `ria.Model`: a checkpoint in memory, from a file (`ria.load`) or from a PyTorch
//! state_dict's arrays (`ria.from_state_dict`), and its explanations (`Model.explain`).

use crate::{existing, value_error};
use numpy::{IntoPyArray, PyArrayDyn, PyReadonlyArray3};
use pyo3::exceptions::PyValueError;
use pyo3::prelude::*;
use pyo3::types::{PyDict, PyList};
use ria::attribution::{word_maps, Method};
use ria::data::image::{load_rgb, to_tensor};
use ria::data::reasons::Vocabulary;
use ria::describe::{DescribeOptions, Explanation};
use ria::familiarity::Familiarity;
use ria::models::RiaModel;
use ria::params::ParamStore;
use ria::tape::Tape;
use ria::tensor::Tensor;
use std::path::PathBuf;

/// A ria checkpoint: its configuration, its parameters with PyTorch's names, and the
/// statistics of its training frames that warn on unfamiliar images.
#[pyclass(module = "ria", name = "Model")]
pub struct Model {
    /// The checkpoint's path; None for a model made from a state_dict.
    pub path: Option<PathBuf>,
    pub model: RiaModel,
    pub store: ParamStore<f32>,
    pub vocab: Vocabulary,
    pub familiarity: Option<Familiarity>,
}

/// The checkpoint at `path` (a `.safetensors` file ria wrote, or a run folder).
#[pyfunction]
pub fn load(path: PathBuf) -> PyResult<Model> {
    existing(&path)?;
    let (model, store) = RiaModel::load(&path).map_err(value_error)?;
    let vocab = model.vocabulary().map_err(value_error)?;
    let file = RiaModel::checkpoint_file(&path).map_err(value_error)?;
    let familiarity = Familiarity::of_checkpoint(&file).map_err(value_error)?;
    Ok(Model { path: Some(path), model, store, vocab, familiarity })
}

/// An image argument: a path, or an H×W×3 uint8 array (RGB), as the model's input
/// tensor [1, 3, H, W] (resized and normalized as the loader does), with the seed of its
/// stability check: `ria explain`'s for a file (its name's), the pixels' FNV-1a hash for
/// an array.
fn image_tensor(model: &RiaModel, image: &Bound<'_, PyAny>) -> PyResult<(Tensor<f32>, u64)> {
    let (rgb, seed) = if let Ok(array) = image.extract::<PyReadonlyArray3<'_, u8>>() {
        let view = array.as_array();
        let (h, w, c) = view.dim();
        if c != 3 {
            return Err(PyValueError::new_err(format!("image: an H×W×3 uint8 array, not H×W×{c}")));
        }
        let bytes: Vec<u8> = view.iter().copied().collect();
        let seed = ria::rng::fnv1a64(&bytes);
        let rgb = image::RgbImage::from_raw(w as u32, h as u32, bytes)
            .ok_or_else(|| PyValueError::new_err("image: the array's size does not match H×W×3"))?;
        (rgb, seed)
    } else {
        let path: PathBuf =
            image.extract().map_err(|_| PyValueError::new_err("image: a path or an H×W×3 uint8 numpy array"))?;
        existing(&path)?;
        (load_rgb(&path).map_err(value_error)?, ria::stability::seed_of(&path))
    };
    let (h, w) = (model.cfg.image_h, model.cfg.image_w);
    Ok((Tensor::from_vec([1, 3, h, w], to_tensor(&rgb, h, w).data), seed))
}

/// Per-word maps as a list of float32 [gh, gw] arrays.
fn map_list<'py>(py: Python<'py>, grid: (usize, usize), maps: &[Vec<f32>]) -> PyResult<Bound<'py, PyList>> {
    let list = PyList::empty(py);
    for m in maps {
        let map = numpy::ndarray::Array2::from_shape_vec(grid, m.clone())
            .map_err(|err| PyValueError::new_err(format!("map: {err}")))?;
        list.append(map.into_pyarray(py))?;
    }
    Ok(list)
}

/// A numpy array of `shape` holding `data`.
fn array<T: numpy::Element>(py: Python<'_>, shape: Vec<usize>, data: Vec<T>) -> PyResult<Bound<'_, PyAny>> {
    Ok(numpy::ndarray::ArrayD::from_shape_vec(shape, data)
        .map_err(|e| PyValueError::new_err(e.to_string()))?
        .into_pyarray(py)
        .into_any())
}

/// Each word's post-hoc map before pooling: Grad-CAM's over the encoder's cells (f64),
/// or input × gradient's and integrated gradients' over the frame's pixels (f32).
enum Maps {
    Cells(Vec<Vec<f64>>),
    Pixels(Vec<Vec<f32>>),
}

/// `method`'s map of each word of `tokens` (one target a word), and for integrated
/// gradients each word's y(x) − y(x′).
fn post_hoc_maps(
    model: &RiaModel,
    store: &mut ParamStore<f32>,
    frame: &Tensor<f32>,
    tokens: &[usize],
    method: &str,
    ig_steps: usize,
) -> (Maps, Vec<f64>) {
    use ria::attribution::{gradcam_cams, input_x_gradient_attributions, integrated_gradients_attribution, Target};
    let targets: Vec<Target> =
        (0..tokens.len()).map(|t| Target { frame: 0, tokens: tokens.to_vec(), words: vec![t] }).collect();
    match method {
        "gradcam" => (Maps::Cells(gradcam_cams(model, store, frame, &targets)), Vec::new()),
        "input_x_gradient" => (Maps::Pixels(input_x_gradient_attributions(model, store, frame, &targets)), Vec::new()),
        _ => {
            let (maps, changes) =
                targets.iter().map(|t| integrated_gradients_attribution(model, store, frame, t, ig_steps)).unzip();
            (Maps::Pixels(maps), changes)
        }
    }
}

/// One explanation as the dict `Model.explain` returns.
fn explanation_dict<'py>(
    py: Python<'py>,
    vocab: &Vocabulary,
    grid: (usize, usize),
    e: &Explanation,
    warning: Option<String>,
) -> PyResult<Bound<'py, PyDict>> {
    let d = PyDict::new(py);
    d.set_item("sentence", &e.text)?;
    let words: Vec<&str> = e.sentence.tokens.iter().map(|&t| vocab.tokens[t].as_str()).collect();
    d.set_item("words", words)?;
    d.set_item("log_probs", e.sentence.log_probs.clone())?;
    d.set_item("attention", map_list(py, grid, &e.sentence.attention)?)?;
    let on = |names: Vec<&'static str>, flags: &[bool]| -> Vec<&'static str> {
        names.into_iter().zip(flags).filter(|(_, &f)| f).map(|(n, _)| n).collect()
    };
    d.set_item("reasons", on(vocab.set.phrases(), &e.reasons))?;
    d.set_item("actions", on(vocab.set.action_names(), &e.actions))?;
    d.set_item("warning", warning)?;
    // Each stated reason's words and the mean of their attention maps: the map the
    // audit grounds on the reason's mask (ria::audit::generated_reasons).
    let phrases = vocab.set.phrases();
    let reason_maps = PyList::empty(py);
    for g in ria::audit::generated_reasons(vocab, &e.sentence) {
        let r = PyDict::new(py);
        r.set_item("reason", phrases[g.reason])?;
        r.set_item("words", (g.span.start, g.span.end))?;
        r.set_item("map", map_list(py, grid, std::slice::from_ref(&g.pooled))?.get_item(0)?)?;
        reason_maps.append(r)?;
    }
    d.set_item("reason_maps", reason_maps)?;
    Ok(d)
}

#[pymethods]
impl Model {
    /// The model's configuration (the checkpoint's `ria.model` metadata) as a dict.
    #[getter]
    fn config<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyAny>> {
        let text = serde_json::to_string(&self.model.cfg).map_err(|e| PyValueError::new_err(e.to_string()))?;
        py.import("json")?.call_method1("loads", (text,))
    }

    /// Whether the checkpoint holds the statistics of its training frames, so that
    /// `explain` can warn on an image unlike them.
    #[getter]
    fn familiarity(&self) -> bool {
        self.familiarity.is_some()
    }

    /// Every parameter and buffer, PyTorch's name → a float32 array in PyTorch's layout
    /// (a copy: changing it does not change the model).
    fn named_parameters<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        let d = PyDict::new(py);
        for entry in self.store.entries() {
            let array =
                numpy::ndarray::ArrayD::from_shape_vec(entry.value.shape.dims().to_vec(), entry.value.data.clone())
                    .map_err(|e| PyValueError::new_err(format!("{}: {e}", entry.name)))?;
            let array: Bound<'py, PyArrayDyn<f32>> = array.into_pyarray(py);
            d.set_item(&entry.name, array)?;
        }
        Ok(d)
    }

    /// The reasons for one image (a path, or an H×W×3 uint8 RGB array): the sentence,
    /// its words, each word's log-probability and attention map [gh, gw] (float32), the
    /// reasons and actions it implies, and the warning `ria explain` prints (None when it
    /// prints none). `beam` > 1 decodes with beam search. `method` names the per-word maps
    /// under `maps`: "attention" (the model's own), or a post-hoc one of the sentence
    /// written, "gradcam", "input_x_gradient" or "integrated_gradients" (`ig_steps`
    /// Riemann midpoints from the frame's mean colour), as `ria explain --method` draws
    /// them. `reason_maps` holds each stated reason's words and the mean of their
    /// attention maps, the map the audit grounds. The computation runs without the GIL.
    #[pyo3(signature = (image, beam = 1, method = "attention", ig_steps = 32))]
    fn explain<'py>(
        &mut self,
        py: Python<'py>,
        image: &Bound<'py, PyAny>,
        beam: usize,
        method: &str,
        ig_steps: usize,
    ) -> PyResult<Bound<'py, PyDict>> {
        if beam == 0 {
            return Err(PyValueError::new_err("beam: at least 1"));
        }
        if ig_steps == 0 {
            return Err(PyValueError::new_err("ig_steps: at least 1"));
        }
        let method = Method::ALL.into_iter().find(|m| m.key() == method).ok_or_else(|| {
            let keys: Vec<&str> = Method::ALL.iter().map(|m| m.key()).collect();
            PyValueError::new_err(format!("method {method:?}: one of {}", keys.join(", ")))
        })?;
        let (frame, seed) = image_tensor(&self.model, image)?;
        let (model, store, vocab, familiarity) = (&self.model, &mut self.store, &self.vocab, &self.familiarity);
        let (explanation, warning, maps) = py.allow_threads(|| {
            let opts = DescribeOptions { beam, ..DescribeOptions::default() };
            let explanation = {
                let mut tape = Tape::inference(store);
                let x = tape.input(frame.clone());
                model.describe(&mut tape, x, vocab, &opts).remove(0)
            };
            // The warning `ria explain` prints: unlike the training frames, or an
            // explanation that does not hold under resampling (crate::stability).
            let own = std::slice::from_ref(&explanation);
            let warning =
                ria::stability::warnings(model, store, vocab, familiarity.as_ref(), &frame, own, &[seed]).remove(0);
            let maps = word_maps(model, store, &frame, &explanation.sentence, method, ig_steps);
            (explanation, warning, maps)
        });
        let grid = self.model.cfg.feature_size();
        let d = explanation_dict(py, vocab, grid, &explanation, warning)?;
        d.set_item("method", method.key())?;
        d.set_item("maps", map_list(py, grid, &maps)?)?;
        Ok(d)
    }

    /// The post-hoc attributions of each word of the sentence the model writes for
    /// `image` (greedy), before pooling and normalization: "gradcam" gives ReLU(Σ_k w_k
    /// X_k) over the encoder's cells, float64 [gh, gw]; "input_x_gradient" and
    /// "integrated_gradients" give float32 [3, H, W] at the normalized frame. The dict
    /// also holds the frame as the model reads it (`input`, [1, 3, H, W]), the tokens
    /// (ids and words, `<SOS>` not among them) whose log-probabilities are explained,
    /// and for integrated gradients its `baseline` (the frame's mean colour per
    /// channel) and each word's `output_change` y(x) − y(x′). What Captum computes for
    /// the same model, target and input (docs/python.md).
    #[pyo3(signature = (image, method, ig_steps = 32))]
    fn attributions<'py>(
        &mut self,
        py: Python<'py>,
        image: &Bound<'py, PyAny>,
        method: &str,
        ig_steps: usize,
    ) -> PyResult<Bound<'py, PyDict>> {
        if ig_steps == 0 {
            return Err(PyValueError::new_err("ig_steps: at least 1"));
        }
        let method = match method {
            "gradcam" | "input_x_gradient" | "integrated_gradients" => method.to_string(),
            other => {
                return Err(PyValueError::new_err(format!(
                    "method {other:?}: one of gradcam, input_x_gradient, integrated_gradients"
                )))
            }
        };
        let (frame, _) = image_tensor(&self.model, image)?;
        let (model, store, vocab) = (&self.model, &mut self.store, &self.vocab);
        let (h, w) = (model.cfg.image_h, model.cfg.image_w);
        let (sentence, maps, changes) = py.allow_threads(|| {
            let sentence = {
                let mut tape = Tape::inference(store);
                let x = tape.input(frame.clone());
                model.describe(&mut tape, x, vocab, &DescribeOptions::default()).remove(0).sentence
            };
            let (maps, changes) = post_hoc_maps(model, store, &frame, &sentence.tokens, &method, ig_steps);
            (sentence, maps, changes)
        });
        let grid = self.model.cfg.feature_size();
        let list = PyList::empty(py);
        match maps {
            Maps::Cells(cams) => cams.into_iter().try_for_each(|a| list.append(array(py, vec![grid.0, grid.1], a)?))?,
            Maps::Pixels(pixels) => pixels.into_iter().try_for_each(|a| list.append(array(py, vec![3, h, w], a)?))?,
        }
        let d = PyDict::new(py);
        d.set_item("method", &method)?;
        d.set_item("tokens", sentence.tokens.clone())?;
        let words: Vec<&str> = sentence.tokens.iter().map(|&t| self.vocab.tokens[t].as_str()).collect();
        d.set_item("words", words)?;
        d.set_item("input", array(py, vec![1, 3, h, w], frame.data.clone())?)?;
        if method == "integrated_gradients" {
            d.set_item("baseline", array(py, vec![1, 3, h, w], ria::attribution::mean_colour_frame(&frame.data))?)?;
            d.set_item("output_change", changes)?;
        }
        d.set_item("attributions", list)?;
        Ok(d)
    }

    fn __repr__(&self) -> String {
        let c = &self.model.cfg;
        let from = self.path.as_ref().map_or("a state_dict".to_string(), |p| format!("'{}'", p.display()));
        format!(
            "ria.Model({from}: {:?} encoder, {}×{} input, {} words)",
            c.encoder,
            c.image_h,
            c.image_w,
            c.tokens.len()
        )
    }
}

/// A model from a PyTorch state_dict (numpy arrays, or anything `numpy.asarray` takes,
/// such as CPU torch tensors) and its configuration (the dict `Model.config` gives).
/// It is read exactly as a checkpoint file is: the configuration checked, every tensor
/// the model has present with its shape and no other, float16 and float64 converted,
/// int64 only for `num_batches_tracked`. The model has no familiarity statistics.
#[pyfunction]
pub fn from_state_dict(py: Python<'_>, state_dict: &Bound<'_, PyDict>, config: &Bound<'_, PyAny>) -> PyResult<Model> {
    use safetensors::tensor::{Dtype, TensorView};
    let config: String = py.import("json")?.call_method1("dumps", (config,))?.extract()?;
    let np = py.import("numpy")?;
    let mut owned: Vec<(String, Dtype, Vec<usize>, Vec<u8>)> = Vec::new();
    for (key, value) in state_dict.iter() {
        let name: String = key.extract().map_err(|_| PyValueError::new_err("state_dict: a key is not a string"))?;
        // C order, as safetensors stores it (`asarray` keeps a 0-d array 0-d).
        let order = PyDict::new(py);
        order.set_item("order", "C")?;
        let array = np.call_method("asarray", (value,), Some(&order))?;
        let dtype: String = array.getattr("dtype")?.getattr("name")?.extract()?;
        let dtype = match dtype.as_str() {
            "float32" => Dtype::F32,
            "float64" => Dtype::F64,
            "float16" => Dtype::F16,
            "int64" => Dtype::I64,
            other => {
                return Err(PyValueError::new_err(format!(
                    "{name}: dtype {other} (float32, float16, float64 or int64)"
                )))
            }
        };
        // Little-endian, as safetensors stores it.
        let array = array.call_method1("astype", (array.getattr("dtype")?.call_method1("newbyteorder", ("<",))?,))?;
        let shape: Vec<usize> = array.getattr("shape")?.extract()?;
        let bytes = array.call_method0("tobytes")?;
        let bytes = bytes.downcast::<pyo3::types::PyBytes>()?.as_bytes().to_vec();
        owned.push((name, dtype, shape, bytes));
    }
    let mut views = Vec::new();
    for (name, dtype, shape, bytes) in &owned {
        let view =
            TensorView::new(*dtype, shape.clone(), bytes).map_err(|e| PyValueError::new_err(format!("{name}: {e}")))?;
        views.push((name.as_str(), view));
    }
    let meta = std::collections::HashMap::from([(ria::models::ria::CONFIG_KEY.to_string(), config)]);
    let bytes = safetensors::serialize(views, Some(meta)).map_err(|e| PyValueError::new_err(e.to_string()))?;
    let (model, store) = RiaModel::from_bytes(&bytes).map_err(value_error)?;
    let vocab = model.vocabulary().map_err(value_error)?;
    Ok(Model { path: None, model, store, vocab, familiarity: None })
}
