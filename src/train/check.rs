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
//!   one with the largest analytic gradient and N − 1 drawn by the seed), ∂L/∂θ is
//!   estimated from L at θ ± h and θ ± h/2 (h = 1e-5, `estimate`), each L a forward pass
//!   of the whole model on a frozen tape: every ReLU, ReLU6 and max-pool on the piece the
//!   forward at θ took (src/ops/frozen.rs), so that L is smooth within the step and its
//!   gradient at θ is the backward's. Only the chosen coordinates are perturbed, so a
//!   ResNet50 costs 4·N forward passes per tensor, not one per weight.
//! - The resolution ρ. L is a sum of cross-entropy terms of logits around ten, each
//!   rounded to about eps · 10 whatever L is, so the computed L carries noise of ~10⁻¹⁴
//!   that a difference divides by h: about 10⁻⁹ on every estimate. It is measured
//!   (`rounding_noise`: σ), and values within ρ = RESOLUTION_SIGMAS · σ are not compared.
//! - A tensor's error: ‖a − n‖∞ over its compared coordinates, relative to max(‖a‖∞,
//!   ‖n‖∞, ρ / τ), τ = `crate::gradcheck::TOLERANCE` (1e-6) the bar. It passes when every
//!   |a − n| ≤ τ · max(|a|, |n|) or ≤ ρ: as tight as the op checks where the differences
//!   resolve the gradient, and within their own resolution where they do not. A tensor
//!   with no coordinate above ρ cannot be judged, and says so.

use super::config::TrainConfig;
use super::loss::{batch_loss, batch_reason_targets};
use crate::data::bddoia::Sample;
use crate::data::loader::load_images;
use crate::data::reasons::Vocabulary;
use crate::error::Result;
use crate::gradcheck::{pick_n_coords, STEP, TOLERANCE};
use crate::models::RiaModel;
use crate::params::{EntryKind, ParamStore};
use crate::rng::Rng;
use crate::tape::branches::Branches;
use crate::tape::Tape;
use crate::tensor::Tensor;
use serde::Serialize;
use std::time::Instant;

/// The h and h/2 differences of a smooth loss agree to this share of the larger (beyond
/// their rounding; they differ by h²/8·L‴, 10⁻¹¹·L‴); more disagreement means a kink
/// within the step that was not held.
pub const KINK_SHARE: f64 = 1e-4;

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

/// One checked coordinate: ∂L/∂θ from the backward beside its central difference.
#[derive(Clone, Debug, Serialize)]
pub struct Coordinate {
    /// The coordinate's index within its tensor (row-major).
    pub index: usize,
    pub analytic: f64,
    pub numeric: f64,
    /// Which it is: `judged`, `kink` (a kink within the step, L not smooth there) or
    /// `rounding` (both values within the resolution ρ: nothing to compare).
    pub status: &'static str,
}

/// One tensor's check.
#[derive(Clone, Debug, Serialize)]
pub struct TensorCheck {
    /// A parameter's name, or `input images`.
    pub name: String,
    pub values: usize,
    pub coordinates: Vec<Coordinate>,
    /// ‖a − n‖∞ / max(‖a‖∞, ‖n‖∞, ρ/τ) over the judged coordinates; None when none is.
    pub max_rel_error: Option<f64>,
    /// max(‖a‖∞, ‖n‖∞) over the judged coordinates.
    pub largest_gradient: f64,
    /// The smallest relative error in this tensor's gradient the check can see,
    /// max(τ, ρ / largest gradient); None when no coordinate is judged.
    pub resolves: Option<f64>,
}

impl TensorCheck {
    pub fn count(&self, status: &str) -> usize {
        self.coordinates.iter().filter(|c| c.status == status).count()
    }
    /// `pass`, `FAIL` or `cannot judge` (no coordinate above the resolution).
    pub fn verdict(&self) -> &'static str {
        match self.max_rel_error {
            None => "cannot judge",
            Some(e) if e <= TOLERANCE => "pass",
            Some(_) => "FAIL",
        }
    }
}

#[derive(Clone, Debug, Serialize)]
pub struct ModelCheck {
    pub loss: f64,
    pub frames: usize,
    pub tensors: Vec<TensorCheck>,
    /// The largest error of a judged tensor, and its name.
    pub max_rel_error: f64,
    pub worst: String,
    /// σ: a central difference's rounding error, measured (n/h).
    pub rounding: f64,
    /// ρ = RESOLUTION_SIGMAS · σ: values within it are not compared.
    pub resolution: f64,
    /// Elements whose piece (a ReLU's or ReLU6's side, a max-pool window's winner) the
    /// differences held as the forward at θ took it.
    pub held_kinks: usize,
    pub forward_passes: usize,
    pub seconds: f64,
}

impl ModelCheck {
    /// No judged tensor fails, and some tensor is judged.
    pub fn passed(&self) -> bool {
        self.tensors.iter().all(|t| t.verdict() != "FAIL") && self.tensors.iter().any(|t| t.max_rel_error.is_some())
    }
    /// The tensors no coordinate of which is above the resolution.
    pub fn unjudged(&self) -> Vec<&str> {
        self.tensors.iter().filter(|t| t.max_rel_error.is_none()).map(|t| t.name.as_str()).collect()
    }

    /// The check as it would have come out had the backward made `name`'s gradient
    /// `factor` times what it is (the differences do not depend on the backward, so they
    /// are reused; `CheckOptions::fault` plants the same fault before the check).
    pub fn with_fault(&self, name: &str, factor: f64) -> ModelCheck {
        let mut faulty = self.clone();
        for t in faulty.tensors.iter_mut().filter(|t| t.name == name) {
            let coords = t.coordinates.iter().map(|c| (c.index, c.analytic * factor, c.numeric, c.status == "kink"));
            *t = judge(t.name.clone(), t.values, coords.collect(), self.resolution);
        }
        faulty.find_worst();
        faulty
    }

    /// For every tensor, whether a backward `share` off there (its gradient times
    /// 1 + share) fails the check: the check's own test.
    pub fn fault_sweep(&self, share: f64) -> FaultSweep {
        let mut sweep = FaultSweep { share, ..FaultSweep::default() };
        for t in &self.tensors {
            match t.max_rel_error {
                None => sweep.unjudged.push(t.name.clone()),
                Some(_) if self.with_fault(&t.name, 1.0 + share).passed() => sweep.missed.push(t.name.clone()),
                Some(_) => sweep.caught += 1,
            }
        }
        sweep
    }

    fn find_worst(&mut self) {
        let worst =
            self.tensors.iter().filter_map(|t| t.max_rel_error.map(|e| (e, &t.name))).fold(None, |w, (e, n)| match w {
                Some((we, _)) if we >= e => w,
                _ => Some((e, n)),
            });
        (self.max_rel_error, self.worst) = worst.map_or((0.0, String::new()), |(e, n)| (e, n.clone()));
    }
}

/// What `ModelCheck::fault_sweep` found.
#[derive(Clone, Debug, Default, Serialize)]
pub struct FaultSweep {
    pub share: f64,
    /// Judged tensors whose fault fails the check.
    pub caught: usize,
    /// Judged tensors whose fault passes it.
    pub missed: Vec<String>,
    /// Tensors it cannot judge (their fault leaves the verdict "cannot judge").
    pub unjudged: Vec<String>,
}

/// L on frozen tapes (`Mode::Frozen`): every ReLU, ReLU6 and max-pool on the piece the
/// forward at θ took (`record`), so that L is smooth around θ and its differences
/// converge to the gradient a correct backward computes.
struct Loss<'a> {
    model: &'a RiaModel,
    batch: &'a [&'a Sample],
    vocab: &'a Vocabulary,
    settings: &'a LossSettings,
    targets: Option<&'a Tensor<f32>>,
    branches: Branches,
}

impl Loss<'_> {
    fn forward(&self, tape: &mut Tape<'_, f64>, images: &Tensor<f64>) -> crate::tape::Var {
        let x = tape.input(images.clone());
        let features = self.model.encoder.features(tape, x, self.settings.batch_statistics);
        batch_loss(tape, self.model, features, self.batch, self.vocab, &self.settings.train, self.targets)
    }

    /// L(θ), its decisions recorded for every `value` after it.
    fn record(&mut self, store: &mut ParamStore<f64>, images: &Tensor<f64>) -> f64 {
        let mut tape = Tape::frozen(store, Branches::record());
        let loss = self.forward(&mut tape, images);
        let value = tape.data(loss)[0];
        self.branches = tape.into_branches();
        value
    }

    /// L with the recorded decisions.
    fn value(&mut self, store: &mut ParamStore<f64>, images: &Tensor<f64>) -> f64 {
        let mut tape = Tape::frozen(store, std::mem::take(&mut self.branches).replay());
        let loss = self.forward(&mut tape, images);
        let value = tape.data(loss)[0];
        self.branches = tape.into_branches();
        value
    }

    /// L and ∂L/∂images from one backward of the training tape; the parameters'
    /// gradients land in the store.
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

/// A coordinate as `estimate` leaves it: (index, analytic, numeric, kink within the step).
type Raw = (usize, f64, f64, bool);

/// How many coordinates, and (to test the checker itself) a fault to plant.
#[derive(Clone, Debug, Default)]
pub struct CheckOptions {
    /// Coordinates per tensor (and of the input images).
    pub coords: usize,
    /// Multiplies the analytic gradient of the named tensor by the factor, as a backward
    /// wrong by that much would: the check must then fail.
    pub fault: Option<(String, f64)>,
}

/// ρ in units of σ (`rounding_noise`, a bound on D(h)'s rounding error from 16 draws).
/// The estimate (4·D(h/2) − D(h)) / 3 rounds with a standard deviation of about 1.1σ
/// (D(h/2)'s rounding is twice D(h)'s), so ρ = 8σ is some seven of them.
pub const RESOLUTION_SIGMAS: f64 = 8.0;

/// Checks ∂L/∂θ of `model` (weights `store`) on `batch`. `progress` is told each
/// tensor's name before it is checked.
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
    let mut loss = Loss { model, batch, vocab, settings, targets: targets.as_ref(), branches: Branches::record() };
    // Training-mode batchnorms update their running statistics on every pass; the
    // weights are put back as they were given after each.
    let saved: Vec<Vec<f64>> = store.entries().iter().map(|e| e.value.data.clone()).collect();
    let (value, mut image_grad) = loss.gradients(&mut store, &images);
    restore(&mut store, &saved);
    let recorded = loss.record(&mut store, &images);
    restore(&mut store, &saved);
    if recorded.to_bits() != value.to_bits() {
        return Err(crate::error::Error::new(format!(
            "the op-by-op forward's loss {recorded:e} differs from the training forward's {value:e}: \
             a fused op gives other bits than the ops it stands for (a bug in ria)"
        )));
    }
    if let Some((name, factor)) = &opts.fault {
        plant(&mut store, &mut image_grad, name, *factor);
    }
    let ids: Vec<_> = store.ids().filter(|&id| store.entry(id).kind == EntryKind::Parameter).collect();
    let sigma = rounding_noise(&mut loss, &mut store, &images, &ids, &saved, rng);
    let at = Point { images: &images, saved: &saved, value, sigma, resolution: RESOLUTION_SIGMAS * sigma };

    progress("input images");
    let raw = differences(&mut loss, &mut store, &at, None, &image_grad.data, opts.coords, rng);
    let mut tensors = vec![judge("input images".to_string(), images.numel(), raw, at.resolution)];
    for id in ids {
        progress(store.name(id));
        let analytic = store.grad(id).expect("parameters have gradients").data.clone();
        let raw = differences(&mut loss, &mut store, &at, Some(id), &analytic, opts.coords, rng);
        tensors.push(judge(store.name(id).to_string(), analytic.len(), raw, at.resolution));
    }
    let coordinates: usize = tensors.iter().map(|t| t.coordinates.len()).sum();
    let mut check = ModelCheck {
        loss: value,
        frames: batch.len(),
        tensors,
        max_rel_error: 0.0,
        worst: String::new(),
        rounding: sigma,
        resolution: at.resolution,
        held_kinks: loss.branches.held(),
        forward_passes: 2 + 4 * NOISE_ENTRIES + 4 * coordinates,
        seconds: start.elapsed().as_secs_f64(),
    };
    check.find_worst();
    Ok(check)
}

/// Multiplies the analytic gradient of the tensor `name` (the input images when no
/// parameter has that name) by `factor`, as a backward wrong by that much would.
fn plant(store: &mut ParamStore<f64>, image_grad: &mut Tensor<f64>, name: &str, factor: f64) {
    let grad = match store.id(name) {
        Some(id) => store.entry_mut(id).grad.as_mut().expect("a parameter"),
        None => image_grad,
    };
    grad.data.iter_mut().for_each(|g| *g *= factor);
}

/// Where the differences are taken: the images and weights at θ, L(θ), σ and ρ.
struct Point<'a> {
    images: &'a Tensor<f64>,
    saved: &'a [Vec<f64>],
    value: f64,
    sigma: f64,
    resolution: f64,
}

/// One tensor's checked coordinates (the parameter `id`, or the input images), each
/// estimated from L with it moved (`estimate`); the store is put back after each pass.
#[allow(clippy::too_many_arguments)]
fn differences(
    loss: &mut Loss<'_>,
    store: &mut ParamStore<f64>,
    at: &Point<'_>,
    id: Option<crate::params::ParamId>,
    analytic: &[f64],
    coords: usize,
    rng: &mut Rng,
) -> Vec<Raw> {
    let mut perturbed = at.images.clone();
    coords_to_check(analytic, coords, rng)
        .into_iter()
        .map(|j| {
            let mut moved = |delta: f64| {
                let f = match id {
                    Some(id) => {
                        store.value_mut(id).data[j] = at.saved[id.0][j] + delta;
                        loss.value(store, at.images)
                    }
                    None => {
                        perturbed.data[j] = at.images.data[j] + delta;
                        let f = loss.value(store, &perturbed);
                        perturbed.data[j] = at.images.data[j];
                        f
                    }
                };
                restore(store, at.saved);
                f
            };
            estimate(j, &mut moved, at.value, analytic[j], at.sigma, at.resolution)
        })
        .collect()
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

/// Entries whose loss is recomputed to measure its rounding (four passes each).
const NOISE_ENTRIES: usize = 16;

/// The step of the rounding measurement: a tenth of h, so that the perturbed forwards
/// round as the differences' forwards do.
const NOISE_STEP: f64 = STEP / 10.0;

/// σ, a central difference's rounding error: the largest of
/// N = (L(θ+2δ) − 2L(θ+δ) + 2L(θ−δ) − L(θ−2δ)) / 2 over NOISE_ENTRIES entries (δ =
/// NOISE_STEP), divided by 2h. For a smooth L, N is δ³·L‴ (10⁻¹⁸·L‴) plus rounding
/// of the size of L(θ+h) − L(θ−h)'s: the error of the difference is that divided by
/// 2h. It reads no gradient, so a wrong backward cannot hide in it. The entries are
/// drawn among those whose gradient is not zero, so that the loss is recomputed along a
/// path that reaches them (an entry behind a dead unit leaves L bit for bit as it was).
fn rounding_noise(
    loss: &mut Loss<'_>,
    store: &mut ParamStore<f64>,
    images: &Tensor<f64>,
    ids: &[crate::params::ParamId],
    saved: &[Vec<f64>],
    rng: &mut Rng,
) -> f64 {
    let live: Vec<(crate::params::ParamId, usize)> = ids
        .iter()
        .flat_map(|&id| {
            let g = &store.grad(id).expect("parameters have gradients").data;
            g.iter().enumerate().filter(|(_, g)| **g != 0.0).map(move |(j, _)| (id, j))
        })
        .collect();
    let mut noise = 0.0f64;
    for _ in 0..NOISE_ENTRIES.min(live.len()) {
        let (id, j) = live[rng.range(0, live.len() - 1)];
        let mut at = |k: f64| {
            store.value_mut(id).data[j] = saved[id.0][j] + k * NOISE_STEP;
            let f = loss.value(store, images);
            restore(store, saved);
            f
        };
        let n = (at(2.0) - 2.0 * at(1.0) + 2.0 * at(-1.0) - at(-2.0)) / 2.0;
        noise = noise.max(n.abs());
    }
    noise / (2.0 * STEP)
}

/// A tensor's verdict from its coordinates: those off kinks and above the resolution ρ
/// are judged, ‖a − n‖∞ over them against max(‖a‖∞, ‖n‖∞, ρ/τ), so that it fails when
/// some |a − n| exceeds both τ·max(|a|, |n|) and ρ.
fn judge(name: String, values: usize, raw: Vec<Raw>, resolution: f64) -> TensorCheck {
    let coordinates: Vec<Coordinate> = raw
        .into_iter()
        .map(|(index, analytic, numeric, kink)| {
            let status = match kink {
                true => "kink",
                false if analytic.abs().max(numeric.abs()) <= resolution => "rounding",
                false => "judged",
            };
            Coordinate { index, analytic, numeric, status }
        })
        .collect();
    let judged: Vec<&Coordinate> = coordinates.iter().filter(|c| c.status == "judged").collect();
    let largest = judged.iter().fold(0.0f64, |m, c| m.max(c.analytic.abs()).max(c.numeric.abs()));
    let diff = judged.iter().fold(0.0f64, |m, c| m.max((c.analytic - c.numeric).abs()));
    let (max_rel_error, resolves) = match judged.is_empty() {
        true => (None, None),
        false => (Some(diff / largest.max(resolution / TOLERANCE)), Some(TOLERANCE.max(resolution / largest))),
    };
    TensorCheck { name, values, coordinates, max_rel_error, largest_gradient: largest, resolves }
}

/// One coordinate: L at θ ± h and θ ± h/2 (`at(δ)` is L with the coordinate moved by
/// δ; `center` = L(θ)), every kink the forward at θ passed held where it was. With
/// D(h) = (L(θ+h) − L(θ−h)) / 2h = L′ + h²/6·L‴ + O(h⁴), the estimate is Richardson's
/// (4·D(h/2) − D(h)) / 3 = L′ + O(h⁴): a fresh model's first convolution has L‴ large
/// enough that D(h) alone is off by 10⁻⁶ of L′ (measured: 1.0·10⁻⁶ on the demo's
/// configuration at initialization). Two tests look for a kink within the step that
/// was not held (s the kink's jump in slope, δ its distance from θ), and mark the
/// coordinate if they find one:
/// - D(h) and D(h/2) differ by s·δ/2h, where a smooth L moves them by h²/8·L‴: this
///   finds kinks away from θ;
/// - the second differences C(h) = (L(θ+h) − 2L(θ) + L(θ−h))/h are h·L″ for a smooth L,
///   so C(h) = 2·C(h/2), but about s for both with a kink close to θ: this finds the
///   kinks the first test cannot see (both differences then carry the same s/2).
///
/// Either beyond KINK_SHARE of the larger difference (or ρ/τ) plus its rounding (σ for
/// D(h), 2σ for D(h/2); 4σ and 16σ for the second differences, each doubled) is a kink.
fn estimate(index: usize, at: &mut dyn FnMut(f64) -> f64, center: f64, analytic: f64, sigma: f64, rho: f64) -> Raw {
    let (fp, fm) = (at(STEP), at(-STEP));
    let (hp, hm) = (at(STEP / 2.0), at(-STEP / 2.0));
    let full = (fp - fm) / (2.0 * STEP);
    let half = (hp - hm) / STEP;
    let richardson = (4.0 * half - full) / 3.0;
    let curvature_full = (fp - 2.0 * center + fm) / STEP;
    let curvature_half = (hp - 2.0 * center + hm) / (STEP / 2.0);
    let allowed = KINK_SHARE * full.abs().max(half.abs()).max(rho / TOLERANCE);
    let away = (full - half).abs() > allowed + 6.0 * sigma;
    let close = (curvature_full - 2.0 * curvature_half).abs() > allowed + 40.0 * sigma;
    (index, analytic, richardson, away || close)
}
