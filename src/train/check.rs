//! `ria gradcheck --weights W --data DIR`: the gradient of a trained model's own training
//! loss, on a batch of the user's frames, against central finite differences in f64.
//!
//! - The checkpoint is loaded in f64 (its f32 values are exact there); the batch is the
//!   first B frames of the split, as `ria train` would load them (images, captions,
//!   reason masks when the loss supervises attention).
//! - L is the loss `ria train` minimizes, [`super::batch_loss`]: eq. 4 averaged over the
//!   batch, plus the doubly stochastic penalty and the attention supervision with the
//!   run's λ. The encoder runs as in training: batch statistics in its batchnorms unless
//!   the run froze it (running statistics then). One backward gives every analytic
//!   gradient ∂L/∂θ.
//! - For N coordinates of every trained parameter tensor and of the input images (the
//!   one with the largest analytic gradient and N − 1 drawn by the seed), ∂L/∂θ ≈ (L(θ + h) − L(θ − h)) / 2h with h = 1e-5, each L a forward
//!   pass of the whole model on an inference tape; the estimate with h/2 beside it
//!   detects a ReLU or max-pool kink within the step (the coordinate is then skipped and
//!   counted: it says nothing about the backward). Only the chosen coordinates are
//!   perturbed, so a ResNet50 costs 4·N forward passes per tensor, not one per weight.
//! - The resolution ρ. L is a sum of cross-entropy terms of logits around ten, each
//!   rounded to about eps · 10 whatever L is, so the computed L carries noise of ~10⁻¹⁴
//!   that the difference divides by h: about 10⁻⁹ on every estimate, while a trained
//!   model's gradients are often 10⁻⁵ (measured on the demo model: L changes by 10⁻¹⁴
//!   under perturbations of 10⁻¹³ that move it by 10⁻¹⁷). So the noise is measured: n,
//!   the largest change of L over eight such perturbations, bounds a difference's
//!   rounding error by σ = n/h, and a kink too small for the tests below (a slope jump
//!   under 20σ) biases an estimate by at most 10σ. No estimate is trusted closer than
//!   ρ = 10σ, the check's resolution (about 2·10⁻⁸ on the demo model).
//! - A tensor's error: ‖a − n‖∞ over its coordinates, relative to max(‖a‖∞, ‖n‖∞,
//!   10⁻³ · G, ρ / τ), G the largest analytic gradient of the check and τ =
//!   `crate::gradcheck::TOLERANCE` (1e-6) the bar. It passes when |a − n| ≤ τ · max(|a|,
//!   10⁻³ · G) or |a − n| ≤ ρ: as tight as the op checks where the differences resolve
//!   the gradient, and within the differences' own resolution where they do not. A
//!   backward wrong by 1 % on a gradient of 10⁻⁴ is 10⁻⁶ off, a hundred times ρ.

use super::config::TrainConfig;
use super::{batch_loss, batch_reason_targets};
use crate::data::bddoia::Sample;
use crate::data::loader::load_images;
use crate::data::reasons::Vocabulary;
use crate::error::Result;
use crate::gradcheck::{pick_n_coords, STEP, TOLERANCE};
use crate::models::RiaModel;
use crate::params::{EntryKind, ParamStore};
use crate::rng::Rng;
use crate::tape::Tape;
use crate::tensor::Tensor;
use serde::Serialize;
use std::time::Instant;

/// The h and h/2 estimates of a smooth loss agree to this share of the larger (beyond
/// the resolution ρ); more disagreement means a kink within the step.
pub const KINK_SHARE: f64 = 1e-6;

/// What the loss is made of, as the run that trained the model set it.
#[derive(Clone, Debug)]
pub struct LossSettings {
    pub train: TrainConfig,
    /// Batchnorms with the batch's statistics (training an unfrozen encoder).
    pub batch_statistics: bool,
}

impl LossSettings {
    pub fn of(train: TrainConfig) -> Self {
        LossSettings { batch_statistics: !train.freeze_encoder, train }
    }
}

/// One tensor's check.
#[derive(Clone, Debug, Serialize)]
pub struct TensorCheck {
    /// A parameter's name, or `input images`.
    pub name: String,
    pub values: usize,
    pub coords: usize,
    /// Coordinates with a kink within the step.
    pub skipped: usize,
    pub max_rel_error: f64,
    /// ‖∂L/∂θ‖∞ over the checked coordinates (numeric).
    pub largest_gradient: f64,
}

#[derive(Clone, Debug, Serialize)]
pub struct ModelCheck {
    pub loss: f64,
    pub frames: usize,
    pub tensors: Vec<TensorCheck>,
    pub max_rel_error: f64,
    pub worst: String,
    /// ρ: below it no finite difference is trusted.
    pub resolution: f64,
    pub forward_passes: usize,
    pub seconds: f64,
}

impl ModelCheck {
    pub fn passed(&self) -> bool {
        self.max_rel_error <= TOLERANCE && self.tensors.iter().any(|t| t.coords > 0)
    }
}

/// L on an inference tape.
struct Loss<'a> {
    model: &'a RiaModel,
    batch: &'a [&'a Sample],
    vocab: &'a Vocabulary,
    settings: &'a LossSettings,
    targets: Option<&'a Tensor<f32>>,
}

impl Loss<'_> {
    fn value(&self, store: &mut ParamStore<f64>, images: &Tensor<f64>) -> f64 {
        let mut tape = Tape::inference(store);
        let x = tape.input(images.clone());
        let features = self.model.encoder.features(&mut tape, x, self.settings.batch_statistics);
        let loss =
            batch_loss(&mut tape, self.model, features, self.batch, self.vocab, &self.settings.train, self.targets);
        tape.data(loss)[0]
    }

    /// L and ∂L/∂images from one backward; the parameters' gradients land in the store.
    fn gradients(&self, store: &mut ParamStore<f64>, images: &Tensor<f64>) -> (f64, Tensor<f64>) {
        store.zero_grads();
        let mut tape = Tape::new(store);
        let x = tape.input_with_grad(images.clone());
        let features = self.model.encoder.features(&mut tape, x, self.settings.batch_statistics);
        let loss =
            batch_loss(&mut tape, self.model, features, self.batch, self.vocab, &self.settings.train, self.targets);
        let value = tape.data(loss)[0];
        let grads = tape.backward(loss);
        (value, grads.get(x).cloned().unwrap_or_else(|| Tensor::zeros(images.shape.clone())))
    }
}

/// A tensor's coordinates checked: (analytic, numeric) pairs and the kinks skipped.
#[derive(Default)]
struct Coords {
    analytic: Vec<f64>,
    numeric: Vec<f64>,
    skipped: usize,
}

/// How many coordinates, and (to test the checker itself) a fault to plant.
#[derive(Clone, Debug, Default)]
pub struct CheckOptions {
    /// Coordinates per tensor (and of the input images).
    pub coords: usize,
    /// Multiplies the analytic gradient of the named tensor by the factor, as a backward
    /// wrong by that much would: the check must then fail.
    pub fault: Option<(String, f64)>,
}

/// Checks ∂L/∂θ of `model` (weights `store`) on `batch`. `progress` is told each
/// tensor's name before it is checked. (One function of about ninety lines: the images'
/// loop and the parameters' share the loss, the store, the saved weights, L(θ), σ and
/// the floor; apart, each would take all of them.)
#[allow(clippy::too_many_arguments)]
pub fn check_model_gradients(
    model: &RiaModel,
    mut store: ParamStore<f64>,
    batch: &[&Sample],
    vocab: &Vocabulary,
    settings: &LossSettings,
    opts: &CheckOptions,
    rng: &mut Rng,
    progress: &mut dyn FnMut(&str),
) -> Result<ModelCheck> {
    let start = Instant::now();
    let images: Tensor<f64> = load_images(batch, model.cfg.image_h, model.cfg.image_w)?.cast();
    let supervised = settings.train.attention_supervision > 0.0;
    let targets = supervised.then(|| batch_reason_targets(batch, model, vocab)).transpose()?;
    let loss = Loss { model, batch, vocab, settings, targets: targets.as_ref() };
    // Training-mode batchnorms update their running statistics on every pass; the
    // weights are put back as they were given after each.
    let saved: Vec<Vec<f64>> = store.entries().iter().map(|e| e.value.data.clone()).collect();
    let (value, mut image_grad) = loss.gradients(&mut store, &images);
    restore(&mut store, &saved);
    if let Some((name, factor)) = &opts.fault {
        match store.id(name) {
            Some(id) => {
                store.entry_mut(id).grad.as_mut().expect("a parameter").data.iter_mut().for_each(|g| *g *= factor)
            }
            None => image_grad.data.iter_mut().for_each(|g| *g *= factor),
        }
    }
    let largest = store
        .entries()
        .iter()
        .filter_map(|e| e.grad.as_ref())
        .chain(std::iter::once(&image_grad))
        .flat_map(|g| g.data.iter())
        .fold(0.0f64, |m, v| m.max(v.abs()));
    let ids: Vec<_> = store.ids().filter(|&id| store.entry(id).kind == EntryKind::Parameter).collect();
    // σ = n/h bounds a central difference's rounding error; an undetected kink (its jump
    // below the tests' 20σ) biases one by at most 10σ: that is the resolution ρ.
    let sigma = rounding_noise(&loss, &mut store, &images, value, &ids, &saved, rng) / STEP;
    let resolution = 10.0 * sigma;
    let floor = (1e-3 * largest).max(resolution / TOLERANCE);
    let mut passes = 1 + NOISE_PASSES;

    let mut tensors = Vec::new();
    progress("input images");
    let mut perturbed = images.clone();
    let mut c = Coords::default();
    for j in coords_to_check(&image_grad.data, opts.coords, rng) {
        let mut at = |delta: f64| {
            perturbed.data[j] = images.data[j] + delta;
            let f = loss.value(&mut store, &perturbed);
            perturbed.data[j] = images.data[j];
            restore(&mut store, &saved);
            f
        };
        estimate(&mut at, value, image_grad.data[j], sigma, floor, &mut c);
        passes += 4;
    }
    tensors.push(judge("input images".to_string(), images.numel(), c, floor));
    for id in ids {
        let name = store.name(id).to_string();
        progress(&name);
        let analytic = store.grad(id).expect("parameters have gradients").data.clone();
        let mut c = Coords::default();
        for j in coords_to_check(&analytic, opts.coords, rng) {
            let original = saved[id.0][j];
            let mut at = |delta: f64| {
                store.value_mut(id).data[j] = original + delta;
                let f = loss.value(&mut store, &images);
                restore(&mut store, &saved);
                f
            };
            estimate(&mut at, value, analytic[j], sigma, floor, &mut c);
            passes += 4;
        }
        tensors.push(judge(name, analytic.len(), c, floor));
    }
    let worst = tensors.iter().fold(&tensors[0], |w, t| if t.max_rel_error > w.max_rel_error { t } else { w });
    Ok(ModelCheck {
        loss: value,
        frames: batch.len(),
        max_rel_error: worst.max_rel_error,
        worst: worst.name.clone(),
        resolution,
        tensors,
        forward_passes: passes,
        seconds: start.elapsed().as_secs_f64(),
    })
}

/// The coordinates of a tensor to check: its largest analytic gradient (so that a tensor
/// whose random coordinates all sit where the gradient is zero, behind a dead ReLU, is
/// still tested where it matters) and n − 1 others drawn by `rng`; in index order.
fn coords_to_check(analytic: &[f64], n: usize, rng: &mut Rng) -> Vec<usize> {
    if n == 0 || analytic.is_empty() {
        return Vec::new();
    }
    let top = (0..analytic.len()).fold(0, |b, i| if analytic[i].abs() > analytic[b].abs() { i } else { b });
    let mut picked: Vec<usize> = pick_n_coords(analytic.len(), n, rng).into_iter().filter(|&j| j != top).collect();
    picked.truncate(n - 1);
    picked.push(top);
    picked.sort_unstable();
    picked
}

/// Puts every entry's values back as `saved` holds them.
fn restore(store: &mut ParamStore<f64>, saved: &[Vec<f64>]) {
    for (e, s) in store.entries_mut().iter_mut().zip(saved) {
        e.value.data.copy_from_slice(s);
    }
}

/// Perturbations of L's rounding noise: each moves a parameter by 10⁻¹³ or so.
const NOISE_PASSES: usize = 32;

/// n: the largest change of L over NOISE_PASSES such perturbations, beyond the change
/// the gradient predicts (δ·g, at most 10⁻¹³·|g|). Each perturbs an entry whose
/// gradient is not zero, so that the loss is recomputed along a path that reaches it: an
/// entry behind a dead unit leaves L bit for bit as it was, and a noise measured as 0
/// let rounding pass for a wrong gradient.
fn rounding_noise(
    loss: &Loss<'_>,
    store: &mut ParamStore<f64>,
    images: &Tensor<f64>,
    value: f64,
    ids: &[crate::params::ParamId],
    saved: &[Vec<f64>],
    rng: &mut Rng,
) -> f64 {
    let live: Vec<(crate::params::ParamId, usize, f64)> = ids
        .iter()
        .flat_map(|&id| {
            let g = &store.grad(id).expect("parameters have gradients").data;
            g.iter().enumerate().filter(|(_, g)| **g != 0.0).map(move |(j, &g)| (id, j, g))
        })
        .collect();
    let mut noise = 0.0f64;
    for k in 0..NOISE_PASSES.min(live.len()) {
        let (id, j, g) = live[rng.range(0, live.len() - 1)];
        let delta = 1e-13 * (k as f64 + 1.0);
        store.value_mut(id).data[j] += delta;
        noise = noise.max((loss.value(store, images) - value - delta * g).abs());
        restore(store, saved);
    }
    noise
}

/// A tensor's error: ‖a − n‖∞ over its checked coordinates against max(‖a‖∞, ‖n‖∞, floor).
fn judge(name: String, values: usize, c: Coords, floor: f64) -> TensorCheck {
    let norm = |v: &[f64]| v.iter().fold(0.0f64, |m, x| m.max(x.abs()));
    let diff = c.analytic.iter().zip(&c.numeric).map(|(a, n)| (a - n).abs()).fold(0.0, f64::max);
    let scale = norm(&c.analytic).max(norm(&c.numeric)).max(floor);
    TensorCheck {
        name,
        values,
        coords: c.numeric.len(),
        skipped: c.skipped,
        max_rel_error: if scale > 0.0 { diff / scale } else { 0.0 },
        largest_gradient: norm(&c.numeric),
    }
}

/// One coordinate: L at θ ± h and θ ± h/2 (`at(δ)` is L with the coordinate moved by
/// δ; `center` = L(θ)). The central difference with h is kept unless a kink lies within
/// the step, which two tests find (s the kink's jump in slope, δ its distance from θ):
/// - the differences with h and h/2 differ by s·δ/2h, where a smooth L moves them by
///   O(h²): this finds kinks away from θ;
/// - the second differences D(h) = (L(θ+h) − 2L(θ) + L(θ−h))/h are h·L″ for a smooth L,
///   so D(h) = 2·D(h/2), but about s for both with a kink close to θ: this finds the
///   kinks the first test cannot see (both differences then carry the same s/2).
///
/// Either beyond KINK_SHARE of the scale the error is judged against (the larger
/// difference, or the check's floor) plus its rounding (σ = n/h for a difference with
/// h, 2σ with h/2; 4σ and 16σ for the second differences): skipped. A kink below both
/// tests moves the estimate by less than the bar allows.
fn estimate(at: &mut dyn FnMut(f64) -> f64, center: f64, analytic: f64, sigma: f64, floor: f64, c: &mut Coords) {
    let (fp, fm) = (at(STEP), at(-STEP));
    let (hp, hm) = (at(STEP / 2.0), at(-STEP / 2.0));
    let full = (fp - fm) / (2.0 * STEP);
    let half = (hp - hm) / STEP;
    let curvature_full = (fp - 2.0 * center + fm) / STEP;
    let curvature_half = (hp - 2.0 * center + hm) / (STEP / 2.0);
    let allowed = KINK_SHARE * full.abs().max(half.abs()).max(floor);
    let away = (full - half).abs() > allowed + 3.0 * sigma;
    let close = (curvature_full - 2.0 * curvature_half).abs() > allowed + 20.0 * sigma;
    if away || close {
        c.skipped += 1;
        return;
    }
    c.analytic.push(analytic);
    c.numeric.push(full);
}
