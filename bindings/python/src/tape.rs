//! `ria.Tape`, `ria.Var` and `ria.gradcheck`: the engine's own tape from Python, for
//! learners. Each method records the engine's op (src/ops/) on a real `ria::tape::Tape`;
//! `backward` runs the engine's reverse pass, `str(tape)` is the listing `ria trace`
//! and `ria gradcheck --show-tape` print, and `gradcheck` is `ria::gradcheck`'s rule
//! (central differences in f64, h = 1e-5, the same error measure and bar) applied to a
//! Python function of these ops.
//!
//! Every op's shape contract is checked here before the op runs, so a wrong shape is a
//! `ValueError` naming the shapes, never an engine assertion.

use numpy::{Element, IntoPyArray, PyReadonlyArrayDyn};
use pyo3::exceptions::PyValueError;
use pyo3::prelude::*;
use pyo3::types::{PyDict, PyTuple};
use ria::gradcheck::{central_difference, pick_n_coords, tensor_errors, MAX_COORDS_PER_TENSOR, STEP, TOLERANCE};
use ria::ops::conv::Conv2dConfig;
use ria::ops::lstm::LstmCellVars;
use ria::params::ParamStore;
use ria::rng::Rng;
use ria::tape::{Gradients, Tape, Var};
use ria::tensor::Tensor;
use ria::Float;
use std::mem::ManuallyDrop;
use std::sync::atomic::{AtomicU64, Ordering};

fn bad(msg: impl Into<String>) -> PyErr {
    PyValueError::new_err(msg.into())
}

/// A tape that owns the (empty) parameter store it borrows: a learner's values are all
/// inputs, so the store only satisfies the tape's signature.
struct Owned<T: Float> {
    tape: ManuallyDrop<Tape<'static, T>>,
    store: *mut ParamStore<T>,
    grads: Option<Gradients<T>>,
}

impl<T: Float> Owned<T> {
    fn new() -> Self {
        let store = Box::into_raw(Box::new(ParamStore::new()));
        // SAFETY: `store` is a fresh heap allocation that only this tape ever borrows,
        // and `drop` ends the tape before it frees the store, so the `'static` borrow
        // never outlives what it points to.
        let tape = ManuallyDrop::new(Tape::new(unsafe { &mut *store }));
        Owned { tape, store, grads: None }
    }
}

impl<T: Float> Drop for Owned<T> {
    fn drop(&mut self) {
        // SAFETY: the tape, the only borrower of the store, ends first; the store was
        // made by `Box::into_raw` in `new` and is freed once, here.
        unsafe {
            ManuallyDrop::drop(&mut self.tape);
            drop(Box::from_raw(self.store));
        }
    }
}

enum Live {
    F32(Owned<f32>),
    F64(Owned<f64>),
}

/// Runs `$body` with `$t` bound to the tape's `Owned<T>`, whichever T it holds.
macro_rules! on_tape {
    ($self:expr, $t:ident => $body:expr) => {
        match &mut $self.live {
            Live::F32($t) => $body,
            Live::F64($t) => $body,
        }
    };
}

static NEXT_TAPE: AtomicU64 = AtomicU64::new(1);

/// A value on a tape: its slot (`%3` in the listing) and shape.
#[pyclass(module = "ria", name = "Var", frozen)]
#[derive(Clone)]
pub struct PyVar {
    tape: u64,
    var: Var,
    #[pyo3(get)]
    shape: Vec<usize>,
}

#[pymethods]
impl PyVar {
    /// The value's slot on its tape (the `N` of `%N` in the listing).
    #[getter]
    fn index(&self) -> usize {
        self.var.0
    }
    fn __repr__(&self) -> String {
        format!("ria.Var({} {:?})", self.var, self.shape)
    }
}

/// A tape that records the engine's ops on numpy arrays and differentiates them.
/// `dtype` is "float32" (the engine's training precision) or "float64" (its gradient
/// checks').
#[pyclass(module = "ria", name = "Tape", unsendable)]
pub struct PyTape {
    id: u64,
    live: Live,
}

/// A value's shape and data in the tape's precision, from any array-like.
fn array_of<T: Float + Element>(py: Python<'_>, value: &Bound<'_, PyAny>) -> PyResult<Tensor<T>> {
    let dtype = if std::mem::size_of::<T>() == 4 { "float32" } else { "float64" };
    let np = py.import("numpy")?;
    let kwargs = PyDict::new(py);
    kwargs.set_item("dtype", dtype)?;
    kwargs.set_item("order", "C")?;
    let array = np.call_method("asarray", (value,), Some(&kwargs))?;
    let array: PyReadonlyArrayDyn<'_, T> = array.extract()?;
    let view = array.as_array();
    let data: Vec<T> = view.iter().copied().collect();
    if data.iter().any(|v| !v.to_f64().is_finite()) {
        return Err(bad("input: the array holds NaN or infinity"));
    }
    Ok(Tensor::from_vec(view.shape(), data))
}

impl<T: Float + Element> Owned<T> {
    fn recording(&self) -> PyResult<()> {
        match self.grads {
            None => Ok(()),
            Some(_) => Err(bad("this tape's backward has run: record a new ria.Tape")),
        }
    }
    fn dims(&self, v: Var) -> Vec<usize> {
        self.tape.shape(v).dims().to_vec()
    }
    fn value<'py>(&self, py: Python<'py>, v: Var) -> PyResult<Bound<'py, PyAny>> {
        let t = self.tape.value(v);
        let array = numpy::ndarray::ArrayD::from_shape_vec(t.shape.dims().to_vec(), t.data.clone())
            .map_err(|e| bad(e.to_string()))?;
        Ok(array.into_pyarray(py).into_any())
    }
    fn grad<'py>(&self, py: Python<'py>, v: Var) -> PyResult<Option<Bound<'py, PyAny>>> {
        let Some(grads) = &self.grads else {
            return Err(bad("no gradients yet: call tape.backward(loss) first"));
        };
        grads
            .get(v)
            .map(|g| {
                let array = numpy::ndarray::ArrayD::from_shape_vec(g.shape.dims().to_vec(), g.data.clone())
                    .map_err(|e| bad(e.to_string()))?;
                Ok(array.into_pyarray(py).into_any())
            })
            .transpose()
    }
    fn backward(&mut self, py: Python<'_>, loss: Var, seed: Option<&Bound<'_, PyAny>>) -> PyResult<()> {
        self.recording()?;
        let shape = self.tape.shape(loss).clone();
        let seed = match seed {
            Some(s) => {
                let s = array_of::<T>(py, s)?;
                if s.shape != shape {
                    return Err(bad(format!("backward: seed {} for a value {shape}", s.shape)));
                }
                s
            }
            None if shape.numel() == 1 => Tensor::full(shape, T::ONE),
            None => return Err(bad(format!("backward: {loss} is {shape}, not a scalar: give seed=, its gradient"))),
        };
        self.grads = Some(self.tape.backward_from(loss, seed));
        Ok(())
    }
}

impl PyTape {
    fn var(&self, t: &Bound<'_, PyAny>) -> PyResult<Var> {
        let v: PyRef<'_, PyVar> = t.extract().map_err(|_| bad("expected a ria.Var of this tape"))?;
        if v.tape != self.id {
            return Err(bad(format!("{} belongs to another tape", v.var)));
        }
        Ok(v.var)
    }
    fn wrap(&mut self, v: Var) -> PyVar {
        let shape = on_tape!(self, t => t.dims(v));
        PyVar { tape: self.id, var: v, shape }
    }
    fn shape_of(&mut self, v: Var) -> Vec<usize> {
        on_tape!(self, t => t.dims(v))
    }
    fn recording(&mut self) -> PyResult<()> {
        on_tape!(self, t => t.recording())
    }
    /// Records `f` on the tape once it is known to be recording.
    fn record(&mut self, f: impl FnOnce(&mut Live) -> Var) -> PyResult<PyVar> {
        self.recording()?;
        let v = f(&mut self.live);
        Ok(self.wrap(v))
    }
}

/// Applies `$op` to the tape inside `$live`, whichever precision it holds.
macro_rules! apply {
    ($live:expr, |$t:ident| $op:expr) => {
        match $live {
            Live::F32(o) => {
                let $t = &mut *o.tape;
                $op
            }
            Live::F64(o) => {
                let $t = &mut *o.tape;
                $op
            }
        }
    };
}

#[pymethods]
impl PyTape {
    #[new]
    #[pyo3(signature = (dtype = "float32"))]
    fn new(dtype: &str) -> PyResult<Self> {
        let live = match dtype {
            "float32" => Live::F32(Owned::new()),
            "float64" => Live::F64(Owned::new()),
            other => return Err(bad(format!("dtype {other:?}: \"float32\" or \"float64\""))),
        };
        Ok(PyTape { id: NEXT_TAPE.fetch_add(1, Ordering::Relaxed), live })
    }

    /// "float32" or "float64".
    #[getter]
    fn dtype(&self) -> &'static str {
        match self.live {
            Live::F32(_) => "float32",
            Live::F64(_) => "float64",
        }
    }

    /// A leaf holding `value` (any array-like, copied in the tape's precision);
    /// `requires_grad` asks backward for its gradient.
    #[pyo3(signature = (value, requires_grad = false))]
    fn input(&mut self, py: Python<'_>, value: &Bound<'_, PyAny>, requires_grad: bool) -> PyResult<PyVar> {
        self.recording()?;
        let v = match &mut self.live {
            Live::F32(o) => {
                let x = array_of::<f32>(py, value)?;
                if requires_grad {
                    o.tape.input_with_grad(x)
                } else {
                    o.tape.input(x)
                }
            }
            Live::F64(o) => {
                let x = array_of::<f64>(py, value)?;
                if requires_grad {
                    o.tape.input_with_grad(x)
                } else {
                    o.tape.input(x)
                }
            }
        };
        Ok(self.wrap(v))
    }

    /// op(a) · op(b), op transposing the last two axes when asked: both [m, k]·[k, n],
    /// or both rank 3 with one batch size (torch.matmul on these shapes).
    #[pyo3(signature = (a, b, transpose_a = false, transpose_b = false))]
    fn matmul(
        &mut self,
        a: &Bound<'_, PyAny>,
        b: &Bound<'_, PyAny>,
        transpose_a: bool,
        transpose_b: bool,
    ) -> PyResult<PyVar> {
        let (a, b) = (self.var(a)?, self.var(b)?);
        let (sa, sb) = (self.shape_of(a), self.shape_of(b));
        let rank_ok = sa.len() == sb.len() && (sa.len() == 2 || sa.len() == 3);
        let inner = |s: &[usize], t: bool| if t { s[s.len() - 2] } else { s[s.len() - 1] };
        let outer_first = |s: &[usize], t: bool| if t { s[s.len() - 1] } else { s[s.len() - 2] };
        if !rank_ok || (sa.len() == 3 && sa[0] != sb[0]) || inner(&sa, transpose_a) != outer_first(&sb, transpose_b) {
            return Err(bad(format!(
                "matmul: {sa:?}{} · {sb:?}{} do not multiply (both rank 2, or rank 3 with one batch size)",
                if transpose_a { "ᵀ" } else { "" },
                if transpose_b { "ᵀ" } else { "" }
            )));
        }
        self.record(|live| apply!(live, |t| t.matmul(a, b, transpose_a, transpose_b)))
    }

    /// torch.nn.functional.conv2d: x [N, C_in, H, W], weight [C_out, C_in/groups, kH, kW],
    /// bias [C_out] or None.
    #[pyo3(signature = (x, weight, bias = None, stride = 1, padding = 0, dilation = 1, groups = 1))]
    #[allow(clippy::too_many_arguments)]
    fn conv2d(
        &mut self,
        x: &Bound<'_, PyAny>,
        weight: &Bound<'_, PyAny>,
        bias: Option<&Bound<'_, PyAny>>,
        stride: usize,
        padding: usize,
        dilation: usize,
        groups: usize,
    ) -> PyResult<PyVar> {
        let (x, w) = (self.var(x)?, self.var(weight)?);
        let bias = bias.map(|b| self.var(b)).transpose()?;
        let (sx, sw) = (self.shape_of(x), self.shape_of(w));
        if sx.len() != 4 || sw.len() != 4 {
            return Err(bad(format!("conv2d: input {sx:?} and weight {sw:?} must be rank 4")));
        }
        let p = ria_kernels::conv::Conv2dParams {
            batch: sx[0],
            in_channels: sx[1],
            in_h: sx[2],
            in_w: sx[3],
            out_channels: sw[0],
            kernel_h: sw[2],
            kernel_w: sw[3],
            stride_h: stride,
            stride_w: stride,
            pad_h: padding,
            pad_w: padding,
            dilation_h: dilation,
            dilation_w: dilation,
            groups,
        };
        p.validate().map_err(|e| bad(format!("{e} (input {sx:?}, weight {sw:?})")))?;
        if sw[1] != p.in_per_group() {
            return Err(bad(format!("conv2d: weight {sw:?} does not take {} channels per group", p.in_per_group())));
        }
        if let Some(b) = bias {
            if self.shape_of(b) != [sw[0]] {
                return Err(bad(format!("conv2d: bias is {:?}, not [{}]", self.shape_of(b), sw[0])));
            }
        }
        let cfg = Conv2dConfig::new(stride, padding).dilation(dilation).groups(groups);
        self.record(|live| apply!(live, |t| t.conv2d(x, w, bias, cfg)))
    }

    /// max(x, 0)
    fn relu(&mut self, x: &Bound<'_, PyAny>) -> PyResult<PyVar> {
        let x = self.var(x)?;
        self.record(|live| apply!(live, |t| t.relu(x)))
    }
    /// 1 / (1 + e^−x)
    fn sigmoid(&mut self, x: &Bound<'_, PyAny>) -> PyResult<PyVar> {
        let x = self.var(x)?;
        self.record(|live| apply!(live, |t| t.sigmoid(x)))
    }
    /// tanh(x)
    fn tanh(&mut self, x: &Bound<'_, PyAny>) -> PyResult<PyVar> {
        let x = self.var(x)?;
        self.record(|live| apply!(live, |t| t.tanh(x)))
    }
    /// Softmax over the last axis.
    fn softmax(&mut self, x: &Bound<'_, PyAny>) -> PyResult<PyVar> {
        let x = self.var(x)?;
        if self.shape_of(x).is_empty() {
            return Err(bad("softmax: a scalar has no last axis"));
        }
        self.record(|live| apply!(live, |t| t.softmax(x)))
    }

    /// One step of torch.nn.LSTMCell: x [B, I], h and c [B, H], weight_ih [4H, I],
    /// weight_hh [4H, H], bias_ih and bias_hh [4H] → (h', c'). Gates in PyTorch's order
    /// i, f, g, o.
    #[allow(clippy::too_many_arguments)]
    fn lstm_cell(
        &mut self,
        x: &Bound<'_, PyAny>,
        h: &Bound<'_, PyAny>,
        c: &Bound<'_, PyAny>,
        weight_ih: &Bound<'_, PyAny>,
        weight_hh: &Bound<'_, PyAny>,
        bias_ih: &Bound<'_, PyAny>,
        bias_hh: &Bound<'_, PyAny>,
    ) -> PyResult<(PyVar, PyVar)> {
        let [x, h, c, wi, wh, bi, bh] = [x, h, c, weight_ih, weight_hh, bias_ih, bias_hh].map(|v| self.var(v));
        let (x, h, c, wi, wh, bi, bh) = (x?, h?, c?, wi?, wh?, bi?, bh?);
        let (sx, sh) = (self.shape_of(x), self.shape_of(h));
        if sx.len() != 2 || sh.len() != 2 || sx[0] != sh[0] {
            return Err(bad(format!("lstm_cell: x {sx:?} and h {sh:?} must be [B, I] and [B, H]")));
        }
        let (b, i, hid) = (sx[0], sx[1], sh[1]);
        let want: [(&str, Var, Vec<usize>); 5] = [
            ("c", c, vec![b, hid]),
            ("weight_ih", wi, vec![4 * hid, i]),
            ("weight_hh", wh, vec![4 * hid, hid]),
            ("bias_ih", bi, vec![4 * hid]),
            ("bias_hh", bh, vec![4 * hid]),
        ];
        for (name, v, shape) in want {
            let got = self.shape_of(v);
            if got != shape {
                return Err(bad(format!("lstm_cell: {name} is {got:?}, expected {shape:?}")));
            }
        }
        self.recording()?;
        let w = LstmCellVars { weight_ih: wi, weight_hh: wh, bias_ih: bi, bias_hh: bh, transposed: false };
        let (h2, c2) = apply!(&mut self.live, |t| t.lstm_cell(x, h, c, &w));
        Ok((self.wrap(h2), self.wrap(c2)))
    }

    /// a + b, of one shape.
    fn add(&mut self, a: &Bound<'_, PyAny>, b: &Bound<'_, PyAny>) -> PyResult<PyVar> {
        let (a, b) = self.same_shape("add", a, b)?;
        self.record(|live| apply!(live, |t| t.add(a, b)))
    }
    /// a ⊙ b, of one shape.
    fn mul(&mut self, a: &Bound<'_, PyAny>, b: &Bound<'_, PyAny>) -> PyResult<PyVar> {
        let (a, b) = self.same_shape("mul", a, b)?;
        self.record(|live| apply!(live, |t| t.mul(a, b)))
    }
    /// c · x for a constant c.
    fn scale(&mut self, x: &Bound<'_, PyAny>, c: f64) -> PyResult<PyVar> {
        let x = self.var(x)?;
        if !c.is_finite() {
            return Err(bad("scale: the constant must be finite"));
        }
        self.record(|live| apply!(live, |t| t.scale(x, c)))
    }
    /// The mean over `axis`, which leaves the shape.
    fn mean(&mut self, x: &Bound<'_, PyAny>, axis: usize) -> PyResult<PyVar> {
        let x = self.var(x)?;
        let s = self.shape_of(x);
        if axis >= s.len() {
            return Err(bad(format!("mean: axis {axis} of {s:?}")));
        }
        self.record(|live| apply!(live, |t| t.mean(x, axis)))
    }
    /// The sum of every element, a scalar: recorded as the tape's reshape, mean and
    /// scale (the engine has no sum op of its own).
    fn sum(&mut self, x: &Bound<'_, PyAny>) -> PyResult<PyVar> {
        let x = self.var(x)?;
        let n: usize = self.shape_of(x).iter().product();
        self.record(|live| {
            apply!(live, |t| {
                let flat = t.reshape(x, [n]);
                let m = t.mean(flat, 0);
                t.scale(m, n as f64)
            })
        })
    }
    /// The same values under another shape with as many elements.
    fn reshape(&mut self, x: &Bound<'_, PyAny>, shape: Vec<usize>) -> PyResult<PyVar> {
        let x = self.var(x)?;
        let s = self.shape_of(x);
        if shape.iter().product::<usize>() != s.iter().product::<usize>() {
            return Err(bad(format!("reshape: {s:?} into {shape:?}")));
        }
        self.record(|live| apply!(live, |t| t.reshape(x, shape.as_slice())))
    }
    /// torch.nn.functional.cross_entropy: logits [N, C], N class indices (or
    /// `ignore_index`) → the mean loss over the rows kept.
    #[pyo3(signature = (logits, target, ignore_index = -100))]
    fn cross_entropy(&mut self, logits: &Bound<'_, PyAny>, target: Vec<i64>, ignore_index: i64) -> PyResult<PyVar> {
        let x = self.var(logits)?;
        let s = self.shape_of(x);
        if s.len() != 2 || s[0] != target.len() {
            return Err(bad(format!("cross_entropy: logits {s:?} for {} targets", target.len())));
        }
        if let Some(t) = target.iter().find(|&&t| t != ignore_index && (t < 0 || t as usize >= s[1])) {
            return Err(bad(format!("cross_entropy: target {t} outside [0, {})", s[1])));
        }
        self.record(|live| apply!(live, |t| t.cross_entropy(x, &target, ignore_index)))
    }

    /// The value held, as a numpy array (a copy).
    fn value<'py>(&mut self, py: Python<'py>, x: &Bound<'py, PyAny>) -> PyResult<Bound<'py, PyAny>> {
        let x = self.var(x)?;
        on_tape!(self, t => t.value(py, x))
    }

    /// The engine's reverse pass from `output`: a scalar's gradient is 1; a larger
    /// value's is `seed` (a vector-Jacobian product). Runs once per tape.
    #[pyo3(signature = (output, seed = None))]
    fn backward(&mut self, py: Python<'_>, output: &Bound<'_, PyAny>, seed: Option<&Bound<'_, PyAny>>) -> PyResult<()> {
        let v = self.var(output)?;
        on_tape!(self, t => t.backward(py, v, seed))
    }

    /// The gradient backward computed for `x` (None where the output does not depend on
    /// it, or it was not asked for).
    fn grad<'py>(&mut self, py: Python<'py>, x: &Bound<'py, PyAny>) -> PyResult<Option<Bound<'py, PyAny>>> {
        let x = self.var(x)?;
        on_tape!(self, t => t.grad(py, x))
    }

    /// Ops recorded.
    fn __len__(&self) -> usize {
        match &self.live {
            Live::F32(o) => o.tape.nodes().len(),
            Live::F64(o) => o.tape.nodes().len(),
        }
    }

    /// The tape as `ria trace` prints it: each leaf and op with every shape.
    fn __str__(&self) -> String {
        match &self.live {
            Live::F32(o) => o.tape.to_string(),
            Live::F64(o) => o.tape.to_string(),
        }
    }
    fn __repr__(&self) -> String {
        format!("ria.Tape({}, {} ops)", self.dtype(), self.__len__())
    }
}

impl PyTape {
    fn same_shape(&mut self, op: &str, a: &Bound<'_, PyAny>, b: &Bound<'_, PyAny>) -> PyResult<(Var, Var)> {
        let (a, b) = (self.var(a)?, self.var(b)?);
        let (sa, sb) = (self.shape_of(a), self.shape_of(b));
        if sa != sb {
            return Err(bad(format!("{op}: {a} is {sa:?} but {b} is {sb:?}")));
        }
        Ok((a, b))
    }
}

/// `fn` on a fresh float64 tape with `inputs` as leaves: its output's value Σ out ⊙ r,
/// and the tape (for backward).
fn evaluate(
    py: Python<'_>,
    f: &Bound<'_, PyAny>,
    inputs: &[Tensor<f64>],
    with_grad: bool,
) -> PyResult<(Py<PyTape>, Var, Vec<usize>)> {
    let tape = Py::new(py, PyTape::new("float64")?)?;
    let vars: Vec<Py<PyVar>> = {
        let mut t = tape.borrow_mut(py);
        let mut vars = Vec::new();
        for x in inputs {
            let Live::F64(o) = &mut t.live else { unreachable!("a float64 tape") };
            let v = if with_grad { o.tape.input_with_grad(x.clone()) } else { o.tape.input(x.clone()) };
            vars.push(Py::new(py, t.wrap(v))?);
        }
        vars
    };
    let mut args: Vec<PyObject> = vec![tape.clone_ref(py).into_any()];
    args.extend(vars.into_iter().map(|v| v.into_any()));
    let out = f.call1(PyTuple::new(py, args)?)?;
    let t = tape.borrow(py);
    let out = t.var(&out).map_err(|_| bad("gradcheck: fn must return a ria.Var of the tape it is given"))?;
    let shape = match &t.live {
        Live::F64(o) => o.tape.shape(out).dims().to_vec(),
        Live::F32(_) => unreachable!("a float64 tape"),
    };
    drop(t);
    Ok((tape, out, shape))
}

fn weighted(py: Python<'_>, tape: &Py<PyTape>, out: Var, r: &[f64]) -> f64 {
    match &tape.borrow(py).live {
        Live::F64(o) => o.tape.data(out).iter().zip(r).map(|(a, b)| a * b).sum(),
        Live::F32(_) => unreachable!("a float64 tape"),
    }
}

/// `ria gradcheck` for a Python function: `fn(tape, *vars)` builds a graph of this
/// module's ops from `inputs` (arrays, taken in float64) and returns a Var. As the
/// engine's checks do, f = Σ out ⊙ R for a fixed random R; backward gives ∂f/∂input,
/// central differences (h = 1e-5, each also at h/2 to skip a kink within the step) give
/// the numeric one at up to 24 coordinates of each input, and each input's error is
/// ‖analytic − numeric‖∞ / max(‖analytic‖∞, ‖numeric‖∞, 1e-3·G). Passes at ≤ 1e-6.
#[pyfunction]
#[pyo3(signature = (f, inputs, seed = 0))]
pub fn gradcheck<'py>(
    py: Python<'py>,
    f: &Bound<'py, PyAny>,
    inputs: Vec<Bound<'py, PyAny>>,
    seed: u64,
) -> PyResult<Bound<'py, PyDict>> {
    if inputs.is_empty() {
        return Err(bad("gradcheck: no inputs to check"));
    }
    let values: Vec<Tensor<f64>> = inputs.iter().map(|x| array_of::<f64>(py, x)).collect::<PyResult<_>>()?;
    let mut rng = Rng::new(seed);
    // Analytic gradients, one backward.
    let (tape, out, shape) = evaluate(py, f, &values, true)?;
    let n: usize = shape.iter().product();
    let r: Vec<f64> = (0..n).map(|_| rng.normal()).collect();
    let analytic: Vec<Tensor<f64>> = {
        let mut t = tape.borrow_mut(py);
        let Live::F64(o) = &mut t.live else { unreachable!("a float64 tape") };
        let grads = o.tape.backward_from(out, Tensor::from_vec(shape.as_slice(), r.clone()));
        (0..values.len())
            .map(|k| grads.get(Var(k)).cloned().unwrap_or_else(|| Tensor::zeros(values[k].shape.clone())))
            .collect()
    };
    drop(tape);
    // Numeric gradients.
    let mut checked = Vec::new();
    let mut skipped = 0;
    let mut perturbed = values.clone();
    let mut failure: Option<PyErr> = None;
    for k in 0..values.len() {
        let (mut a, mut num) = (Vec::new(), Vec::new());
        for j in pick_n_coords(values[k].numel(), MAX_COORDS_PER_TENSOR, &mut rng) {
            let original = values[k].data[j];
            let mut f_at = |delta: f64| {
                perturbed[k].data[j] = original + delta;
                let value = match evaluate(py, f, &perturbed, false) {
                    Ok((tape, out, _)) => weighted(py, &tape, out, &r),
                    Err(e) => {
                        failure.get_or_insert(e);
                        f64::NAN
                    }
                };
                perturbed[k].data[j] = original;
                value
            };
            match central_difference(&mut f_at) {
                Some(d) => {
                    a.push(analytic[k].data[j]);
                    num.push(d);
                }
                None => skipped += 1,
            }
            if let Some(e) = failure.take() {
                return Err(e);
            }
        }
        checked.push((format!("input {k}"), a, num));
    }
    let errors = tensor_errors(&checked);
    let coords: usize = checked.iter().map(|(_, _, n)| n.len()).sum();
    let worst = errors.iter().cloned().fold(0.0f64, f64::max);
    let d = PyDict::new(py);
    d.set_item("passed", worst <= TOLERANCE && coords > 0)?;
    d.set_item("max_rel_error", worst)?;
    d.set_item("errors", errors)?;
    d.set_item("coords", coords)?;
    d.set_item("skipped", skipped)?;
    d.set_item("tolerance", TOLERANCE)?;
    d.set_item("step", STEP)?;
    Ok(d)
}
