//! Gradient checks: every op's and block's analytic backward against central finite
//! differences, in f64.
//!
//! A check builds a scalar f = Σ out ⊙ R from the graph's output `out` and a fixed random
//! R (so every output element carries a different weight), runs backward once for the
//! analytic gradients of every input and parameter, then, for up to
//! [`MAX_COORDS_PER_TENSOR`] coordinates θ of each, estimates
//!   ∂f/∂θ ≈ (f(θ + h) − f(θ − h)) / 2h,   h = 1e-5.
//! The error of one tensor is ‖analytic − numeric‖∞ / max(‖analytic‖∞, ‖numeric‖∞) over
//! its checked coordinates (with a floor, see `judge`); a check's error is the largest
//! over its tensors. The truncation error of the estimate is O(h²) ≈ 1e-10 relative, far
//! below the 1e-6 bar.
//!
//! Inputs are drawn off every kink (relu at 0, relu6 at 0 and 6, maxpool ties), so no
//! perturbation crosses one. Inside composite blocks pre-activations cannot be placed,
//! and a caller's own inputs (`ria.gradcheck` from Python) may sit on a kink, so each
//! coordinate is also estimated with h/2, and its one-sided slopes compared: where the
//! estimates disagree by more than smoothness allows, a kink lies within h (or at θ
//! itself) and the coordinate is skipped and counted (it says nothing about the
//! backward).
//!
//! The same case generators serve `ria gradcheck` and the property tests.

pub mod blocks;
pub mod ops;

use crate::params::{EntryKind, ParamStore};
use crate::rng::Rng;
use crate::tape::{Tape, Var};
use crate::tensor::Tensor;

pub const STEP: f64 = 1e-5;
pub const MAX_COORDS_PER_TENSOR: usize = 24;
/// The bar every check must clear.
pub const TOLERANCE: f64 = 1e-6;

/// Builds a graph on the tape from its input values and returns the value to check.
pub type BuildFn = Box<dyn Fn(&mut Tape<'_, f64>, &[Var]) -> Var>;

/// A graph to check: its parameters, its data inputs, and how to build it.
pub struct Case {
    /// The configuration drawn, as a person reads it ("N 2, C 3→4, k 3×1, stride 2, …").
    pub config: String,
    pub store: ParamStore<f64>,
    pub inputs: Vec<Tensor<f64>>,
    pub build: BuildFn,
}

/// What a check found.
#[derive(Clone, Debug)]
pub struct Outcome {
    pub config: String,
    pub max_rel_error: f64,
    /// The tensor with the largest error ("input 0", "param lstm.weight_ih").
    pub worst: String,
    pub coords: usize,
    /// Coordinates skipped because a kink lay within the step.
    pub skipped: usize,
}

impl Outcome {
    pub fn passed(&self) -> bool {
        self.max_rel_error <= TOLERANCE && self.coords > 0
    }
}

/// A named family of cases: `generate` draws one configuration from the generator.
pub struct CheckKind {
    pub name: &'static str,
    pub generate: fn(&mut Rng) -> Case,
}

/// Every op and block, in the order `ria gradcheck` prints them.
pub fn all_checks() -> Vec<CheckKind> {
    let mut all = ops::checks();
    all.extend(blocks::checks());
    all
}

/// Σ out ⊙ weights on an inference tape.
fn weighted_output(
    store: &mut ParamStore<f64>,
    inputs: &[Tensor<f64>],
    build: &dyn Fn(&mut Tape<'_, f64>, &[Var]) -> Var,
    weights: &[f64],
) -> f64 {
    let mut tape = Tape::inference(store);
    let vars: Vec<Var> = inputs.iter().map(|t| tape.input(t.clone())).collect();
    let out = build(&mut tape, &vars);
    tape.data(out).iter().zip(weights).map(|(a, b)| a * b).sum()
}

/// Runs one check: the analytic gradients from one backward, then finite differences.
pub fn run(case: Case, rng: &mut Rng) -> Outcome {
    let Case { config, mut store, inputs, build } = case;
    store.zero_grads();
    let (input_grads, weights) = {
        let mut tape = Tape::new(&mut store);
        let vars: Vec<Var> = inputs.iter().map(|t| tape.input_with_grad(t.clone())).collect();
        let out = build(&mut tape, &vars);
        let shape = tape.shape(out).clone();
        let weights: Vec<f64> = (0..shape.numel()).map(|_| rng.normal()).collect();
        let grads = tape.backward_from(out, Tensor::from_vec(shape, weights.clone()));
        let input_grads: Vec<Tensor<f64>> = vars
            .iter()
            .zip(&inputs)
            .map(|(&v, t)| grads.get(v).cloned().unwrap_or_else(|| Tensor::zeros(t.shape.clone())))
            .collect();
        (input_grads, weights)
    };

    // (tensor, analytic, numeric) for every checked tensor; judged once all are in.
    let mut checked: Vec<(String, Vec<f64>, Vec<f64>)> = Vec::new();
    let mut skipped_total = 0;
    // Data inputs.
    let mut perturbed = inputs.clone();
    for k in 0..inputs.len() {
        let coords = pick_coords(inputs[k].numel(), rng);
        let (mut a, mut n, mut skipped) = (Vec::new(), Vec::new(), 0);
        for &j in &coords {
            let original = inputs[k].data[j];
            let mut f_at = |delta: f64| {
                perturbed[k].data[j] = original + delta;
                let f = weighted_output(&mut store, &perturbed, &*build, &weights);
                perturbed[k].data[j] = original;
                f
            };
            match central_difference(&mut f_at) {
                Some(d) => {
                    a.push(input_grads[k].data[j]);
                    n.push(d);
                }
                None => skipped += 1,
            }
        }
        skipped_total += skipped;
        checked.push((format!("input {k}"), a, n));
    }

    // Parameters.
    let ids: Vec<_> = store
        .ids()
        .filter(|&id| store.entry(id).kind == EntryKind::Parameter && store.entry(id).requires_grad)
        .collect();
    for id in ids {
        let analytic = store.grad(id).expect("parameters have gradients").data.clone();
        let coords = pick_coords(analytic.len(), rng);
        let (mut a, mut n, mut skipped) = (Vec::new(), Vec::new(), 0);
        for &j in &coords {
            let original = store.value(id).data[j];
            let mut f_at = |delta: f64| {
                store.value_mut(id).data[j] = original + delta;
                let f = weighted_output(&mut store, &inputs, &*build, &weights);
                store.value_mut(id).data[j] = original;
                f
            };
            match central_difference(&mut f_at) {
                Some(d) => {
                    a.push(analytic[j]);
                    n.push(d);
                }
                None => skipped += 1,
            }
        }
        skipped_total += skipped;
        checked.push((format!("param {}", store.name(id)), a, n));
    }
    judge(config, &checked, skipped_total)
}

/// One case laid open, for learners (`ria gradcheck --only NAME --show-tape`): its
/// configuration, the tape its graph records, f = Σ out ⊙ R, and for the first
/// coordinates of input 0 the gradient backward computes beside the central difference.
pub fn walkthrough(case: Case, rng: &mut Rng) -> String {
    let Case { config, mut store, inputs, build } = case;
    store.zero_grads();
    let mut s = format!("case: {config}\n");
    let (analytic, weights) = {
        let mut tape = Tape::new(&mut store);
        let vars: Vec<Var> = inputs.iter().map(|t| tape.input_with_grad(t.clone())).collect();
        let out = build(&mut tape, &vars);
        let shape = tape.shape(out).clone();
        let weights: Vec<f64> = (0..shape.numel()).map(|_| rng.normal()).collect();
        let f: f64 = tape.data(out).iter().zip(&weights).map(|(a, b)| a * b).sum();
        s += &tape.to_string();
        s += &format!("f = Σ {out} ⊙ R, R {shape} drawn at random: f = {f:.6}\n");
        let grads = tape.backward_from(out, Tensor::from_vec(shape, weights.clone()));
        let g = grads.get(vars[0]).cloned().unwrap_or_else(|| Tensor::zeros(inputs[0].shape.clone()));
        (g, weights)
    };
    s += &format!("backward: ∂f/∂%0 beside (f(θ + h) − f(θ − h)) / 2h, h = {STEP:e}\n");
    let mut perturbed = inputs.clone();
    for j in 0..analytic.numel().min(4) {
        let original = inputs[0].data[j];
        let mut f_at = |delta: f64| {
            perturbed[0].data[j] = original + delta;
            let f = weighted_output(&mut store, &perturbed, &*build, &weights);
            perturbed[0].data[j] = original;
            f
        };
        let numeric = central_difference(&mut f_at).map_or("a kink within h".to_string(), |d| format!("{d:+.9}"));
        s += &format!("  %0[{j}]  analytic {:+.9}  numeric {numeric}\n", analytic.data[j]);
    }
    s
}

/// The error of each tensor is ‖a − n‖∞ / max(‖a‖∞, ‖n‖∞, FLOOR · G), G the largest
/// numeric gradient of the whole case: a tensor whose gradient is a thousand times
/// smaller than the case's largest is measured against that thousandth, since below it
/// the finite difference resolves rounding noise (≈ eps·|f|/h), not the gradient.
fn judge(config: String, checked: &[(String, Vec<f64>, Vec<f64>)], skipped: usize) -> Outcome {
    let mut outcome = Outcome { config, max_rel_error: 0.0, worst: String::new(), coords: 0, skipped };
    for ((label, _, n), err) in checked.iter().zip(tensor_errors(checked)) {
        outcome.coords += n.len();
        if err >= outcome.max_rel_error {
            outcome.max_rel_error = err;
            outcome.worst = label.clone();
        }
    }
    outcome
}

/// Each (label, analytic, numeric) tensor's error, by `judge`'s rule.
pub fn tensor_errors(checked: &[(String, Vec<f64>, Vec<f64>)]) -> Vec<f64> {
    const FLOOR: f64 = 1e-3;
    let largest = checked.iter().flat_map(|(_, _, n)| n.iter()).fold(0.0f64, |m, v| m.max(v.abs()));
    checked
        .iter()
        .map(|(_, a, n)| {
            let diff = a.iter().zip(n).map(|(a, n)| (a - n).abs()).fold(0.0, f64::max);
            let scale = a.iter().chain(n).map(|v| v.abs()).fold(FLOOR * largest, f64::max);
            if scale == 0.0 {
                0.0
            } else {
                diff / scale
            }
        })
        .collect()
}

/// (f(θ+h) − f(θ−h)) / 2h, or None when a kink lies within the step: where the
/// estimate with h/2 disagrees beyond what a smooth f allows (a kink between h/2 and h),
/// or where the one-sided slopes' gap does not halve with the step (a kink at θ itself,
/// which a central difference averages over unseen: relu at exactly 0 gives half its
/// slope).
pub fn central_difference(f_at: &mut dyn FnMut(f64) -> f64) -> Option<f64> {
    let (fp, fm) = (f_at(STEP), f_at(-STEP));
    let (hp, hm) = (f_at(STEP / 2.0), f_at(-STEP / 2.0));
    let f0 = f_at(0.0);
    let d_full = (fp - fm) / (2.0 * STEP);
    let d_half = (hp - hm) / STEP;
    // For smooth f the two differ by O(h²)·f''' + O(eps·|f|/h), about 1e-10; across a kink
    // by a share of the slope's jump.
    let bar = 1e-8 * (d_full.abs() + 1.0);
    // The one-sided slopes differ by h·f'' + O(h³) for smooth f, so the gap halves with
    // the step; at a kink on θ it is the slope's jump at every step.
    let gap_full = (fp - 2.0 * f0 + fm) / STEP;
    let gap_half = (hp - 2.0 * f0 + hm) / (STEP / 2.0);
    if (d_full - d_half).abs() > bar || (gap_half - gap_full / 2.0).abs() > bar {
        return None;
    }
    Some(d_full)
}

/// Every coordinate of a small tensor, a random sample of a large one.
fn pick_coords(len: usize, rng: &mut Rng) -> Vec<usize> {
    pick_n_coords(len, MAX_COORDS_PER_TENSOR, rng)
}

/// `n` distinct coordinates of `0..len` drawn by `rng`, in increasing order (all of
/// them when `len <= n`).
pub fn pick_n_coords(len: usize, n: usize, rng: &mut Rng) -> Vec<usize> {
    if len <= n {
        return (0..len).collect();
    }
    let mut all: Vec<usize> = (0..len).collect();
    rng.shuffle(&mut all);
    all.truncate(n);
    all.sort_unstable();
    all
}

/// Values uniform in [−range, range], none within `margin` of any kink.
pub fn off_kinks(shape: &[usize], range: f64, kinks: &[f64], margin: f64, rng: &mut Rng) -> Tensor<f64> {
    let n: usize = shape.iter().product();
    let data = (0..n)
        .map(|_| loop {
            let v = rng.uniform(-range, range);
            if kinks.iter().all(|k| (v - k).abs() > margin) {
                break v;
            }
        })
        .collect();
    Tensor::from_vec(shape, data)
}

/// Values uniform in [−range, range].
pub fn uniform(shape: &[usize], range: f64, rng: &mut Rng) -> Tensor<f64> {
    off_kinks(shape, range, &[], 0.0, rng)
}

/// Distinct values at least 0.01 apart in random order: no two can tie within a step.
pub fn distinct(shape: &[usize], rng: &mut Rng) -> Tensor<f64> {
    let n: usize = shape.iter().product();
    let mut data: Vec<f64> = (0..n).map(|i| (i as f64 - n as f64 / 2.0) * 0.02 + rng.uniform(0.0, 0.005)).collect();
    rng.shuffle(&mut data);
    Tensor::from_vec(shape, data)
}
