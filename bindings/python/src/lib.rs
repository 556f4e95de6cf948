//! `import ria`: the engine's models and explanations from Python, numpy arrays in and
//! out. Each call is a thin wrapper over the library call the command line makes
//! (`RiaModel::load`, `RiaModel::describe`, `Familiarity::warnings`); nothing here
//! computes a number of its own. Errors are Python exceptions carrying ria's message: a
//! missing file `FileNotFoundError`, anything else ria refuses `ValueError`.

mod evaluate;
mod model;
mod tape;

use pyo3::exceptions::{PyFileNotFoundError, PyValueError};
use pyo3::prelude::*;
use std::path::Path;

/// ria's error as a Python exception.
fn value_error(e: ria::error::Error) -> PyErr {
    PyValueError::new_err(e.to_string())
}

/// `FileNotFoundError` naming a path that is not there.
fn existing(path: &Path) -> PyResult<()> {
    match path.exists() {
        true => Ok(()),
        false => Err(PyFileNotFoundError::new_err(format!("{}: no such file", path.display()))),
    }
}

#[pymodule]
fn _ria(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_function(wrap_pyfunction!(model::load, m)?)?;
    m.add_function(wrap_pyfunction!(model::from_state_dict, m)?)?;
    m.add_class::<model::Model>()?;
    m.add_function(wrap_pyfunction!(evaluate::eval, m)?)?;
    m.add_function(wrap_pyfunction!(evaluate::audit, m)?)?;
    m.add_function(wrap_pyfunction!(evaluate::baselines, m)?)?;
    m.add_function(wrap_pyfunction!(evaluate::generate, m)?)?;
    m.add_class::<tape::PyTape>()?;
    m.add_class::<tape::PyVar>()?;
    m.add_function(wrap_pyfunction!(tape::gradcheck, m)?)?;
    Ok(())
}
