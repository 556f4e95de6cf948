//! `ria.eval`, `ria.audit` and `ria.baselines`: the commands' reports as the dicts their
//! `--json` files hold. Keyword arguments are the commands' own flags, underscores for
//! dashes (`methods_count=4` is `--methods-count 4`), parsed by the commands' own clap
//! definitions: one set of defaults and checks, and a refused flag is refused with the
//! command's message.

use crate::model::Model;
use pyo3::exceptions::PyValueError;
use pyo3::prelude::*;
use pyo3::types::{PyBool, PyDict, PyList, PyTuple};
use ria::cli::audit::{audit_model, AuditArgs};
use ria::cli::baselines::{of_data, BaselinesArgs};
use ria::cli::eval::{evaluate_model, EvalArgs};
use ria::progress::Progress;
use std::path::PathBuf;
use std::sync::atomic::{AtomicUsize, Ordering};

#[derive(clap::Parser)]
#[command(name = "ria.eval", no_binary_name = true)]
struct EvalCall {
    #[command(flatten)]
    args: EvalArgs,
}

#[derive(clap::Parser)]
#[command(name = "ria.audit", no_binary_name = true)]
struct AuditCall {
    #[command(flatten)]
    args: AuditArgs,
}

#[derive(clap::Parser)]
#[command(name = "ria.generate", no_binary_name = true)]
struct GenerateCall {
    #[command(flatten)]
    args: ria::cli::generate::GenerateArgs,
}

#[derive(clap::Parser)]
#[command(name = "ria.baselines", no_binary_name = true)]
struct BaselinesCall {
    #[command(flatten)]
    args: BaselinesArgs,
}

/// A tqdm bar (`tqdm.auto`: a widget in Jupyter, text in a terminal) that the engine
/// advances batch by batch; none without tqdm or with `progress=False`.
struct Bar {
    bar: Option<Py<PyAny>>,
    shown: AtomicUsize,
}

impl Bar {
    fn new(py: Python<'_>, desc: &str, kwargs: Option<&Bound<'_, PyDict>>) -> PyResult<Bar> {
        let wanted = match kwargs.map(|k| k.get_item("progress")).transpose()?.flatten() {
            Some(v) => {
                kwargs.expect("it held progress").del_item("progress")?;
                v.is_truthy()?
            }
            None => true,
        };
        let bar = match (wanted, py.import("tqdm.auto")) {
            (true, Ok(tqdm)) => {
                let opts = PyDict::new(py);
                opts.set_item("desc", desc)?;
                opts.set_item("unit", "frame")?;
                Some(tqdm.getattr("tqdm")?.call((), Some(&opts))?.unbind())
            }
            _ => None,
        };
        Ok(Bar { bar, shown: AtomicUsize::new(0) })
    }
    fn close(&self, py: Python<'_>) -> PyResult<()> {
        if let Some(bar) = &self.bar {
            bar.call_method0(py, "close")?;
        }
        Ok(())
    }
    fn progress(&self) -> Option<&dyn Progress> {
        self.bar.as_ref().map(|_| self as &dyn Progress)
    }
}

impl Progress for Bar {
    fn advance(&self, _stage: &'static str, done: usize, total: usize) {
        let Some(bar) = &self.bar else { return };
        let step = done.saturating_sub(self.shown.swap(done, Ordering::Relaxed));
        Python::with_gil(|py| {
            // A bar that cannot be drawn is not worth failing the call for.
            let bar = bar.bind(py);
            let _ = bar.setattr("total", total);
            let _ = bar.call_method1("update", (step,));
        });
    }
}

/// Keyword arguments (but `progress`) as the command's flags: True is a bare flag, False and None leave
/// it out, a list repeats it; `json`, `force`, `weights` and `data` are not keywords
/// (the dict is returned; the model and folder are the positional arguments).
fn flags(kwargs: Option<&Bound<'_, PyDict>>) -> PyResult<Vec<String>> {
    flags_but(kwargs, &["json", "force", "weights", "data"])
}

/// `flags`, refusing the keywords `refused`.
fn flags_but(kwargs: Option<&Bound<'_, PyDict>>, refused: &[&str]) -> PyResult<Vec<String>> {
    let mut argv = Vec::new();
    let Some(kwargs) = kwargs else { return Ok(argv) };
    for (key, value) in kwargs.iter() {
        let key: String = key.extract()?;
        if refused.contains(&key.as_str()) {
            return Err(PyValueError::new_err(format!(
                "{key}=: not a keyword here (the report is returned as a dict; the model and the data folder are the first arguments)"
            )));
        }
        let flag = format!("--{}", key.replace('_', "-"));
        if let Ok(b) = value.downcast::<PyBool>() {
            if b.is_true() {
                argv.push(flag);
            }
        } else if value.is_none() {
        } else if value.is_instance_of::<PyList>() || value.is_instance_of::<PyTuple>() {
            for item in value.try_iter()? {
                argv.extend([flag.clone(), item?.str()?.to_string()]);
            }
        } else {
            argv.extend([flag, value.str()?.to_string()]);
        }
    }
    Ok(argv)
}

/// Parses `argv` with the command's clap definition; its message on a refusal.
fn parse<P: clap::Parser>(argv: Vec<String>) -> PyResult<P> {
    P::try_parse_from(argv).map_err(|e| PyValueError::new_err(e.render().to_string().trim_end().to_string()))
}

/// A report as the dict its JSON file holds.
fn to_dict<'py>(py: Python<'py>, report: &impl serde::Serialize) -> PyResult<Bound<'py, PyAny>> {
    let text = serde_json::to_string(report).map_err(|e| PyValueError::new_err(e.to_string()))?;
    py.import("json")?.call_method1("loads", (text,))
}

/// The flags every checkpoint command takes first: the model's file (never read: the
/// model in memory is evaluated) and the data folder.
fn head(model: &Model, data: &std::path::Path) -> PyResult<Vec<String>> {
    crate::existing(data)?;
    let weights = model.path.clone().unwrap_or_else(|| PathBuf::from("<state_dict>"));
    Ok(vec!["--weights".into(), weights.display().to_string(), "--data".into(), data.display().to_string()])
}

/// `ria eval --json`'s report of `model` on a split of `data`, as a dict: Table 2's
/// figures with their intervals, the blind baselines and the warnings. Keywords are
/// `ria eval`'s flags (split, split_mode, seed, strict_images, batch_size, beam,
/// bootstrap), and `progress=False` to draw no tqdm bar. Runs without the GIL.
#[pyfunction]
#[pyo3(signature = (model, data, **kwargs))]
pub fn eval<'py>(
    py: Python<'py>,
    model: &Bound<'py, Model>,
    data: PathBuf,
    kwargs: Option<&Bound<'py, PyDict>>,
) -> PyResult<Bound<'py, PyAny>> {
    let mut m = model.borrow_mut();
    let bar = Bar::new(py, "ria.eval", kwargs)?;
    let mut argv = head(&m, &data)?;
    argv.extend(flags(kwargs)?);
    let call: EvalCall = parse(argv)?;
    let m = &mut *m;
    let (model, store, familiarity) = (&m.model, &mut m.store, m.familiarity.as_ref());
    let single = ria::dist::Single;
    let report = py.allow_threads(|| evaluate_model(model, store, familiarity, &call.args, &single, bar.progress()));
    bar.close(py)?;
    to_dict(py, &report.map_err(crate::value_error)?)
}

/// `ria audit --json`'s report of `model` on a split of `data`, as a dict. Keywords are
/// `ria audit`'s flags (count, methods_count, sanity_count, road_count, bootstrap,
/// shifts, uniform_maps, …), and `progress=False` to draw no tqdm bar. Runs without the
/// GIL.
#[pyfunction]
#[pyo3(signature = (model, data, **kwargs))]
pub fn audit<'py>(
    py: Python<'py>,
    model: &Bound<'py, Model>,
    data: PathBuf,
    kwargs: Option<&Bound<'py, PyDict>>,
) -> PyResult<Bound<'py, PyAny>> {
    let mut m = model.borrow_mut();
    let bar = Bar::new(py, "ria.audit", kwargs)?;
    let mut argv = head(&m, &data)?;
    argv.extend(flags(kwargs)?);
    let call: AuditCall = parse(argv)?;
    let m = &mut *m;
    let (model, store, familiarity) = (&m.model, &mut m.store, m.familiarity.as_ref());
    let report = py.allow_threads(|| audit_model(model, store, familiarity, &call.args, bar.progress()));
    bar.close(py)?;
    to_dict(py, &report.map_err(crate::value_error)?)
}

/// `ria baselines --json`'s figures for the predictors that never look at an image, from
/// `data`'s label files alone. Keywords are `ria baselines`'s flags (split, reasons,
/// draws, seed).
#[pyfunction]
#[pyo3(signature = (data, **kwargs))]
pub fn baselines<'py>(
    py: Python<'py>,
    data: PathBuf,
    kwargs: Option<&Bound<'py, PyDict>>,
) -> PyResult<Bound<'py, PyAny>> {
    crate::existing(&data)?;
    let mut argv = vec!["--data".to_string(), data.display().to_string()];
    argv.extend(flags(kwargs)?);
    let call: BaselinesCall = parse(argv)?;
    let a = &call.args;
    let (b, _) =
        py.allow_threads(|| of_data(&a.data, &a.split, a.reasons, a.draws, a.seed)).map_err(crate::value_error)?;
    to_dict(py, &b)
}

/// `ria generate`: a synthetic data set in BDD-OIA's layout written to `out` (its frames,
/// reason masks, labels and scene file). Keywords are `ria generate`'s flags (count,
/// seed, size="HxW", preset, counterfactuals, twins, vary_camera, shift, force). Returns
/// the frames written per split. Runs without the GIL.
#[pyfunction]
#[pyo3(signature = (out, **kwargs))]
pub fn generate<'py>(
    py: Python<'py>,
    out: PathBuf,
    kwargs: Option<&Bound<'py, PyDict>>,
) -> PyResult<Bound<'py, PyDict>> {
    let mut argv = vec!["--out".to_string(), out.display().to_string()];
    argv.extend(flags_but(kwargs, &["out"])?);
    let call: GenerateCall = parse(argv)?;
    let cfg = call.args.config();
    let report =
        py.allow_threads(|| ria::data::synthetic::generate_into(&call.args.out, &cfg)).map_err(crate::value_error)?;
    let d = PyDict::new(py);
    d.set_item("frames", report.count)?;
    for (split, n) in &report.per_split {
        d.set_item(split, *n)?;
    }
    d.set_item("confuse", report.confuse)?;
    d.set_item("counterfactuals", report.counterfactuals)?;
    Ok(d)
}
