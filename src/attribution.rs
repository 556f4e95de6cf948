//! Post-hoc explanations of a written sentence, computed with ria's own tape, so that they
//! can be set beside the model's own attention on the same scale (the audit's method
//! comparison, docs/explain.md):
//!
//! - **Grad-CAM** (Selvaraju et al., *Grad-CAM: visual explanations from deep networks
//!   via gradient-based localization*, ICCV 2017) on the encoder's last feature map,
//!   the features X [S, f] the decoder reads: w_k = (1/S) Σ_s ∂y/∂X_{s,k}, and cell s
//!   gets ReLU(Σ_k w_k X_{s,k}).
//! - **input × gradient**: x ⊙ ∂y/∂x at the normalized input frame.
//! - **integrated gradients** (Sundararajan et al., *Axiomatic attribution for deep
//!   networks*, ICML 2017): (x − x′) ⊙ ∫₀¹ ∂y/∂x(x′ + a(x − x′)) da, the integral by the
//!   midpoint rule over `steps` points a = (k − ½)/steps; the baseline x′ is the frame's
//!   mean colour per channel (the frame the audit's deletion curves end in and its
//!   insertion curves start from). Completeness, Σ attributions = y(x) − y(x′), is
//!   measured for every target and reported.
//!
//! y is the log-probability of chosen words of a sentence, teacher-forced:
//! Σ_{t ∈ words} log p(tokens[t] | tokens[..t], frame), a tape value (minus the summed
//! cross-entropy of those words), so its gradient is the tape's (ops/loss.rs, checked
//! with the rest of the path by `ria gradcheck`'s "attribution objective" rows). The
//! parameters are frozen while it runs: only the inputs' gradients are computed.
//!
//! The pixel methods are pooled to the feature grid: a cell's value is Σ over its pixels
//! (laid out as data/masks.rs lays cells) of |Σ_c a_c|. Every map is normalized to sum
//! to 1 (a map that is zero everywhere becomes uniform).

use crate::error::{Error, Result};
use crate::models::decode::score;
use crate::models::{Attend, Decoder, RiaModel};
use crate::params::ParamStore;
use crate::tape::{Tape, Var};
use crate::tensor::Tensor;
use ria_kernels::Float;

/// An explanation method.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Hash)]
pub enum Method {
    /// The model's own attention (eqs. 2–3).
    #[default]
    Attention,
    GradCam,
    InputXGradient,
    IntegratedGradients,
}

impl Method {
    pub const ALL: [Method; 4] =
        [Method::Attention, Method::GradCam, Method::InputXGradient, Method::IntegratedGradients];

    /// The JSON key (`methods.<key>`).
    pub fn key(&self) -> &'static str {
        match self {
            Method::Attention => "attention",
            Method::GradCam => "gradcam",
            Method::InputXGradient => "input_x_gradient",
            Method::IntegratedGradients => "integrated_gradients",
        }
    }

    /// The command-line name (`ria explain --method`).
    pub fn flag(&self) -> &'static str {
        match self {
            Method::Attention => "attention",
            Method::GradCam => "gradcam",
            Method::InputXGradient => "input-x-gradient",
            Method::IntegratedGradients => "integrated-gradients",
        }
    }

    pub fn parse(name: &str) -> Result<Method> {
        Method::ALL.into_iter().find(|m| m.flag() == name).ok_or_else(|| {
            let names: Vec<&str> = Method::ALL.iter().map(|m| m.flag()).collect();
            Error::new(format!("unknown method {name:?}: expected one of {}", names.join(", ")))
        })
    }
}

/// What one map explains: frame `frame` of a batch, whose sentence `tokens` (without
/// `<SOS>`) is teacher-forced, and the positions of the words whose Σ log p is y.
#[derive(Clone, Debug, PartialEq)]
pub struct Target {
    pub frame: usize,
    pub tokens: Vec<usize>,
    pub words: Vec<usize>,
}

/// y of every row as one scalar tape value, Σ_rows Σ_{t ∈ words} log p(tokens[t]):
/// features [R, S, f], one row per target.
pub fn words_log_prob<T: Float>(
    decoder: &Decoder,
    tape: &mut Tape<'_, T>,
    features: Var,
    targets: &[Target],
    sos: usize,
    pad: usize,
) -> Var {
    let rows = targets.len();
    assert_eq!(tape.shape(features).dim(0), rows, "words_log_prob: one row of features per target");
    let steps = targets.iter().map(|t| t.tokens.len()).max().unwrap_or(0).max(1);
    let inputs: Vec<Vec<usize>> = (0..steps)
        .map(|t| {
            targets.iter().map(|g| if t == 0 { sos } else { g.tokens.get(t - 1).copied().unwrap_or(pad) }).collect()
        })
        .collect();
    // Time-major like the decoder's logits; words outside `words` are ignored (−1).
    let chosen: Vec<i64> = (0..steps)
        .flat_map(|t| targets.iter().map(move |g| if g.words.contains(&t) { g.tokens[t] as i64 } else { -1 }))
        .collect();
    let out = decoder.teacher_forcing(tape, features, &inputs);
    let logits: Vec<Var> = out.iter().map(|s| s.logits).collect();
    let all = tape.concat(&logits, 0);
    let nll = tape.cross_entropy_ignoring(all, &chosen, -1, crate::ops::loss::Reduction::Sum);
    tape.scale(nll, -1.0)
}

/// Runs `f` with every parameter frozen, then gives each its own setting back.
fn frozen<R>(store: &mut ParamStore<f32>, f: impl FnOnce(&mut ParamStore<f32>) -> R) -> R {
    let before: Vec<bool> = store.entries().iter().map(|e| e.requires_grad).collect();
    store.set_requires_grad("", false);
    let out = f(store);
    for (e, r) in store.entries_mut().iter_mut().zip(before) {
        e.requires_grad = r;
    }
    out
}

/// ∂y/∂input for each target: input [R, ...] (frames [R, 3, H, W] through the encoder in
/// eval mode, or features [R, S, f] straight into the decoder), one row per target.
fn input_gradients(
    model: &RiaModel,
    store: &mut ParamStore<f32>,
    input: Tensor<f32>,
    through_encoder: bool,
    targets: &[Target],
) -> Tensor<f32> {
    let (sos, pad) = special_tokens(model);
    frozen(store, |store| {
        let mut tape = Tape::new(store);
        let x = tape.input_with_grad(input);
        let features = if through_encoder { model.encoder.features(&mut tape, x, false) } else { x };
        let y = words_log_prob(&model.decoder, &mut tape, features, targets, sos, pad);
        let grads = tape.backward(y);
        grads.get(x).expect("the input needs a gradient").clone()
    })
}

fn special_tokens(model: &RiaModel) -> (usize, usize) {
    let id = |t: &str| model.cfg.token_id(t).expect("the vocabulary was checked when the model was loaded");
    (id(crate::data::reasons::SOS), id(crate::data::reasons::NULL))
}

/// The rows of `frames` [B, ...] that the targets name, stacked: [R, ...].
fn rows_of(frames: &Tensor<f32>, targets: &[Target]) -> Tensor<f32> {
    let dims = frames.shape.dims().to_vec();
    let len: usize = dims[1..].iter().product();
    let mut data = Vec::with_capacity(targets.len() * len);
    for t in targets {
        data.extend_from_slice(&frames.data[t.frame * len..(t.frame + 1) * len]);
    }
    let mut shape = dims;
    shape[0] = targets.len();
    Tensor::from_vec(&shape[..], data)
}

/// A map scaled to sum to 1; a map with nothing in it becomes uniform.
pub fn normalized(map: Vec<f64>) -> Vec<f32> {
    let total: f64 = map.iter().sum();
    if total > 0.0 && total.is_finite() {
        map.iter().map(|v| (v / total) as f32).collect()
    } else {
        vec![1.0 / map.len().max(1) as f32; map.len()]
    }
}

/// Pixel attributions [3, H, W] pooled to an h × w grid: Σ over each cell's pixels of
/// |Σ_c a_c|, normalized.
pub fn pool_to_grid(attribution: &[f32], (h, w): (usize, usize), (gh, gw): (usize, usize)) -> Vec<f32> {
    assert_eq!(attribution.len(), 3 * h * w, "pool_to_grid: attributions are not [3, {h}, {w}]");
    let mut cells = vec![0.0f64; gh * gw];
    for gy in 0..gh {
        for gx in 0..gw {
            let mut sum = 0.0;
            for y in gy * h / gh..(gy + 1) * h / gh {
                for x in gx * w / gw..(gx + 1) * w / gw {
                    let p: f64 = (0..3).map(|c| attribution[(c * h + y) * w + x] as f64).sum();
                    sum += p.abs();
                }
            }
            cells[gy * gw + gx] = sum;
        }
    }
    normalized(cells)
}

/// Grad-CAM maps [S] of the targets, from the encoder's features of `frames` [B, 3, H, W].
pub fn gradcam(
    model: &RiaModel,
    store: &mut ParamStore<f32>,
    frames: &Tensor<f32>,
    targets: &[Target],
) -> Vec<Vec<f32>> {
    gradcam_cams(model, store, frames, targets).into_iter().map(normalized).collect()
}

/// Grad-CAM of the targets before normalization: ReLU(Σ_k w_k X_{s,k}) over the cells,
/// [S] each (what Captum's `LayerGradCam` on the encoder gives).
pub fn gradcam_cams(
    model: &RiaModel,
    store: &mut ParamStore<f32>,
    frames: &Tensor<f32>,
    targets: &[Target],
) -> Vec<Vec<f64>> {
    if targets.is_empty() {
        return Vec::new();
    }
    let features = {
        let mut tape = Tape::inference(store);
        let x = tape.input(frames.clone());
        let f = model.encoder.features(&mut tape, x, false);
        tape.value(f).clone()
    };
    let rows = rows_of(&features, targets);
    let grad = input_gradients(model, store, rows.clone(), false, targets);
    let (s, f) = (rows.shape.dim(1), rows.shape.dim(2));
    (0..targets.len())
        .map(|r| {
            let x = &rows.data[r * s * f..(r + 1) * s * f];
            let g = &grad.data[r * s * f..(r + 1) * s * f];
            let weights: Vec<f64> =
                (0..f).map(|k| (0..s).map(|i| g[i * f + k] as f64).sum::<f64>() / s as f64).collect();
            (0..s).map(|i| (0..f).map(|k| weights[k] * x[i * f + k] as f64).sum::<f64>().max(0.0)).collect()
        })
        .collect()
}

/// Input × gradient maps [S] of the targets on `frames` [B, 3, H, W] (normalized).
pub fn input_x_gradient(
    model: &RiaModel,
    store: &mut ParamStore<f32>,
    frames: &Tensor<f32>,
    targets: &[Target],
) -> Vec<Vec<f32>> {
    let (h, w) = (model.cfg.image_h, model.cfg.image_w);
    let raw = input_x_gradient_attributions(model, store, frames, targets);
    raw.iter().map(|a| pool_to_grid(a, (h, w), model.cfg.feature_size())).collect()
}

/// x ⊙ ∂y/∂x of the targets before pooling: [3, H, W] each, at the normalized frame
/// (what Captum's `InputXGradient` gives).
pub fn input_x_gradient_attributions(
    model: &RiaModel,
    store: &mut ParamStore<f32>,
    frames: &Tensor<f32>,
    targets: &[Target],
) -> Vec<Vec<f32>> {
    if targets.is_empty() {
        return Vec::new();
    }
    let rows = rows_of(frames, targets);
    let grad = input_gradients(model, store, rows.clone(), true, targets);
    let len = rows.numel() / targets.len();
    (0..targets.len()).map(|r| (0..len).map(|i| rows.data[r * len + i] * grad.data[r * len + i]).collect()).collect()
}

/// One map per word of a sentence written for frame 0 of `frames` [1, 3, H, W], by
/// `method` (the attention's are the sentence's own; a post-hoc method's explain each
/// word's log p on its own).
pub fn word_maps(
    model: &RiaModel,
    store: &mut ParamStore<f32>,
    frames: &Tensor<f32>,
    sentence: &crate::models::decode::Sentence,
    method: Method,
    ig_steps: usize,
) -> Vec<Vec<f32>> {
    let targets: Vec<Target> = (0..sentence.tokens.len())
        .map(|t| Target { frame: 0, tokens: sentence.tokens.clone(), words: vec![t] })
        .collect();
    if targets.is_empty() {
        return Vec::new();
    }
    match method {
        Method::Attention => sentence.attention.clone(),
        Method::GradCam => gradcam(model, store, frames, &targets),
        Method::InputXGradient => input_x_gradient(model, store, frames, &targets),
        Method::IntegratedGradients => {
            integrated_gradients(model, store, frames, &targets, ig_steps).into_iter().map(|g| g.map).collect()
        }
    }
}

/// One target's integrated gradients: the map, and completeness — Σ attributions
/// against y(x) − y(x′).
#[derive(Clone, Debug, PartialEq)]
pub struct IntegratedGradients {
    pub map: Vec<f32>,
    pub attribution_sum: f64,
    pub output_change: f64,
}

impl IntegratedGradients {
    /// |Σ attributions − (y(x) − y(x′))| / max(|y(x) − y(x′)|, 10⁻³).
    pub fn completeness_error(&self) -> f64 {
        (self.attribution_sum - self.output_change).abs() / self.output_change.abs().max(1e-3)
    }
}

/// The frame's mean colour per channel, everywhere: [3, H, W].
pub fn mean_colour_frame(frame: &[f32]) -> Vec<f32> {
    let plane = frame.len() / 3;
    let mut out = Vec::with_capacity(frame.len());
    for c in 0..3 {
        let p = &frame[c * plane..(c + 1) * plane];
        let mean = (p.iter().map(|&v| v as f64).sum::<f64>() / plane as f64) as f32;
        out.extend(std::iter::repeat_n(mean, plane));
    }
    out
}

/// Points of an integrated-gradients path differentiated together.
const PATH_BATCH: usize = 8;

/// Integrated gradients of the targets on `frames` [B, 3, H, W], `steps` points each
/// (the targets one at a time, their points in batches of `PATH_BATCH`).
pub fn integrated_gradients(
    model: &RiaModel,
    store: &mut ParamStore<f32>,
    frames: &Tensor<f32>,
    targets: &[Target],
    steps: usize,
) -> Vec<IntegratedGradients> {
    let (h, w) = (model.cfg.image_h, model.cfg.image_w);
    targets
        .iter()
        .map(|target| {
            let (attribution, output_change) = integrated_gradients_attribution(model, store, frames, target, steps);
            IntegratedGradients {
                attribution_sum: attribution.iter().map(|&v| v as f64).sum(),
                output_change,
                map: pool_to_grid(&attribution, (h, w), model.cfg.feature_size()),
            }
        })
        .collect()
}

/// One target's integrated gradients before pooling, [3, H, W] (what Captum's
/// `IntegratedGradients` with `method="riemann_middle"` and the mean-colour baseline
/// gives), and y(x) − y(x′).
pub fn integrated_gradients_attribution(
    model: &RiaModel,
    store: &mut ParamStore<f32>,
    frames: &Tensor<f32>,
    target: &Target,
    steps: usize,
) -> (Vec<f32>, f64) {
    let (h, w) = (model.cfg.image_h, model.cfg.image_w);
    let len = 3 * h * w;
    let (sos, _) = special_tokens(model);
    let x = &frames.data[target.frame * len..(target.frame + 1) * len];
    let baseline = mean_colour_frame(x);
    // The path's points, PATH_BATCH at a time (a recording tape holds every activation
    // of its batch).
    let mut grad_sum = vec![0.0f64; len];
    for first in (0..steps).step_by(PATH_BATCH) {
        let points = PATH_BATCH.min(steps - first);
        let mut path = Vec::with_capacity(points * len);
        for k in first..first + points {
            let a = (k as f32 + 0.5) / steps as f32;
            path.extend(x.iter().zip(&baseline).map(|(&v, &b)| b + a * (v - b)));
        }
        let rows: Vec<Target> = (0..points).map(|_| Target { frame: 0, ..target.clone() }).collect();
        let grad = input_gradients(model, store, Tensor::from_vec([points, 3, h, w], path), true, &rows);
        for k in 0..points {
            for (s, &g) in grad_sum.iter_mut().zip(&grad.data[k * len..(k + 1) * len]) {
                *s += g as f64;
            }
        }
    }
    let attribution: Vec<f32> =
        (0..len).map(|i| ((x[i] - baseline[i]) as f64 * grad_sum[i] / steps as f64) as f32).collect();
    let ends = Tensor::from_vec([2, 3, h, w], [x, &baseline[..]].concat());
    let y = words_value(model, store, ends, &[target.clone(), target.clone()], sos);
    (attribution, y[0] - y[1])
}

/// y of each target on its row of `frames` [R, 3, H, W], on an inference tape.
fn words_value(
    model: &RiaModel,
    store: &mut ParamStore<f32>,
    frames: Tensor<f32>,
    targets: &[Target],
    sos: usize,
) -> Vec<f64> {
    let mut tape = Tape::inference(store);
    let x = tape.input(frames);
    let features = model.encoder.features(&mut tape, x, false);
    let sentences: Vec<Vec<usize>> = targets.iter().map(|t| t.tokens.clone()).collect();
    let cfg = crate::models::decode::DecodeConfig { sos, eos: usize::MAX, max_len: usize::MAX, attend: Attend::Model };
    let scored = score(&model.decoder, &mut tape, features, &sentences, &cfg);
    scored.iter().zip(targets).map(|(s, t)| t.words.iter().map(|&k| s.log_probs[k]).sum()).collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn pixel_attributions_pool_to_cells_by_their_absolute_channel_sum() {
        // A 2×4 frame, three channels, on a 1×2 grid of 2×2 cells.
        let mut a = vec![0.0f32; 3 * 2 * 4];
        a[0] = 1.0; // channel 0, pixel (0, 0): left cell
        a[8] = -3.0; // channel 1, pixel (0, 0): the same pixel, channel sum −2 → 2
        a[2 * 8 + 7] = 6.0; // channel 2, pixel (1, 3): right cell
        let map = pool_to_grid(&a, (2, 4), (1, 2));
        assert_eq!(map, vec![0.25, 0.75]);
        assert_eq!(pool_to_grid(&[0.0; 24], (2, 4), (1, 2)), vec![0.5, 0.5], "nothing: uniform");
    }

    #[test]
    fn the_baseline_is_the_frames_mean_colour() {
        let frame: Vec<f32> = (0..12).map(|i| i as f32).collect(); // 3 channels of 4
        assert_eq!(mean_colour_frame(&frame), vec![1.5, 1.5, 1.5, 1.5, 5.5, 5.5, 5.5, 5.5, 9.5, 9.5, 9.5, 9.5]);
    }
}
