//! Can this explanation be trusted? Two checks on each image, whose warnings go with the
//! explanation wherever it goes (explain's figures, trace, eval's and the audit's JSON):
//!
//! - familiarity (familiarity.rs): is the image like the model's training frames?
//! - stability (here): does the explanation survive small changes a camera makes
//!   anyway? The image is explained again under each of [`PERTURBATIONS`] (brightness
//!   × 0.8, contrast × 0.8, a Gaussian blur of one pixel, sensor noise of ±0.04, each on
//!   the frame as the model reads it); the explanation is unstable when the reasons
//!   change under [`UNSTABLE_AT`] of them or more (one alone is a frame near a decision
//!   boundary, where a tie falls either way: on the shipped model's 450 held-out frames
//!   one perturbation alone moves the reasons of 1.6 % of them, two or more 0.9 %). Beside the
//!   count, the spread of the maps: the mean over perturbations and kept reasons of
//!   1 − Spearman's ρ between the reason's pooled attention on the image and on the
//!   perturbed image.
//!
//! docs/explain.md ("A warning that fires where the explanation breaks") has what both
//! checks say under each shift of the robustness section, and on held-out frames.

use crate::data::image::{IMAGENET_MEAN, IMAGENET_STD};
use crate::data::reasons::Vocabulary;
use crate::describe::{DescribeOptions, Explanation};
use crate::eval::grounding::mean_map;
use crate::eval::stats::spearman;
use crate::familiarity::Familiarity;
use crate::models::RiaModel;
use crate::params::ParamStore;
use crate::rng::Rng;
use crate::tape::Tape;
use crate::tensor::Tensor;

/// A small change of a frame: what a camera does anyway.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Perturbation {
    Brightness(f32),
    Contrast(f32),
    Blur(f32),
    Noise(f32),
}

/// The perturbations an explanation is checked under.
pub const PERTURBATIONS: [Perturbation; 4] =
    [Perturbation::Brightness(0.8), Perturbation::Contrast(0.8), Perturbation::Blur(1.0), Perturbation::Noise(0.04)];

impl Perturbation {
    pub fn describe(&self) -> String {
        match *self {
            Perturbation::Brightness(b) => format!("brightness ×{b}"),
            Perturbation::Contrast(c) => format!("contrast ×{c}"),
            Perturbation::Blur(s) => format!("a blur of {s} pixel"),
            Perturbation::Noise(n) => format!("noise of ±{n}"),
        }
    }

    /// The perturbed frame: `frame` is [3, H, W], normalized with ImageNet's statistics;
    /// brightness, contrast and noise act on the pixel values in [0, 1] (clamped),
    /// the blur on each plane (its edge pixels repeated). `seed` draws the noise.
    pub fn apply(&self, frame: &[f32], (h, w): (usize, usize), seed: u64) -> Vec<f32> {
        let plane = h * w;
        let mut out = frame.to_vec();
        let mut rng = Rng::new(crate::models::seeded::fnv1a64(&seed.to_le_bytes()));
        for (c, values) in out.chunks_exact_mut(plane).enumerate() {
            let (mean, std) = (IMAGENET_MEAN[c], IMAGENET_STD[c]);
            if let Perturbation::Blur(sigma) = *self {
                blur_plane(values, (h, w), sigma);
                continue;
            }
            for v in values.iter_mut() {
                let p = *v * std + mean;
                let q = match *self {
                    Perturbation::Brightness(b) => p * b,
                    Perturbation::Contrast(k) => 0.5 + k * (p - 0.5),
                    Perturbation::Noise(n) => p + n * (2.0 * rng.next_f64() as f32 - 1.0),
                    Perturbation::Blur(_) => unreachable!("blurred above"),
                };
                *v = (q.clamp(0.0, 1.0) - mean) / std;
            }
        }
        out
    }
}

/// Separable Gaussian blur of one plane, its kernel cut at 3σ and normalized. Each
/// value is Σ_d wt_d · v_(i+d) in the order of d (edge values repeated), over the total
/// of the weights; away from the edges the same sums are taken a row at a time, which
/// the compiler turns into vector operations (the same operations per value: the fold
/// of `Iterator::sum` starts from −0, and −0 + p = p).
pub(crate) fn blur_plane(values: &mut [f32], (h, w): (usize, usize), sigma: f32) {
    let reach = (3.0 * sigma).ceil() as usize;
    let r = reach as isize;
    let weights: Vec<f32> = (-r..=r).map(|d| (-(d * d) as f32 / (2.0 * sigma * sigma)).exp()).collect();
    let total: f32 = weights.iter().sum();
    let clamped = |i: isize, d: isize, n: usize| (i + d).clamp(0, n as isize - 1) as usize;
    if w == 0 {
        return;
    }
    let mut rows = vec![0.0f32; values.len()];
    for (src, dst) in values.chunks_exact(w).zip(rows.chunks_exact_mut(w)) {
        let edge = |x: usize| -> f32 {
            (-r..=r).zip(&weights).map(|(d, wt)| wt * src[clamped(x as isize, d, w)]).sum::<f32>() / total
        };
        if w > 2 * reach {
            weighted_sum(&mut dst[reach..w - reach], &weights, total, |i| &src[i..]);
            for x in (0..reach).chain(w - reach..w) {
                dst[x] = edge(x);
            }
        } else {
            for (x, o) in dst.iter_mut().enumerate() {
                *o = edge(x);
            }
        }
    }
    for y in 0..h {
        let out = &mut values[y * w..(y + 1) * w];
        if y >= reach && y + reach < h {
            weighted_sum(out, &weights, total, |i| &rows[(y - reach + i) * w..]);
        } else {
            for (x, o) in out.iter_mut().enumerate() {
                *o = (-r..=r).zip(&weights).map(|(d, wt)| wt * rows[clamped(y as isize, d, h) * w + x]).sum::<f32>()
                    / total;
            }
        }
    }
}

/// out[x] = Σ_i weights[i] · tap(i)[x] / total, the terms in the order of i: one pass
/// over out per tap, which vectorizes.
fn weighted_sum<'a>(out: &mut [f32], weights: &[f32], total: f32, tap: impl Fn(usize) -> &'a [f32]) {
    for (o, &v) in out.iter_mut().zip(tap(0)) {
        *o = weights[0] * v;
    }
    for (i, &wt) in weights.iter().enumerate().skip(1) {
        for (o, &v) in out.iter_mut().zip(tap(i)) {
            *o += wt * v;
        }
    }
    out.iter_mut().for_each(|o| *o /= total);
}

/// How one image's explanation fared under the perturbations.
#[derive(Clone, Debug, PartialEq)]
pub struct Stability {
    /// The perturbations that changed the reasons, by name.
    pub changed_by: Vec<String>,
    /// Mean 1 − ρ of the kept reasons' maps (0 where no reason was kept or written).
    pub map_spread: f64,
}

/// How many of the perturbations must change the reasons for an explanation to be
/// called unstable.
pub const UNSTABLE_AT: usize = 2;

impl Stability {
    pub fn is_unstable(&self) -> bool {
        self.changed_by.len() >= UNSTABLE_AT
    }

    /// The warning an unstable explanation gets.
    pub fn warning(&self) -> Option<String> {
        self.is_unstable().then(|| {
            format!(
                "warning: this explanation is unstable: small changes a camera makes anyway change its reasons ({} of the {} tried: {}; its maps' spread 1 − ρ {:.2}), so it says little",
                self.changed_by.len(),
                PERTURBATIONS.len(),
                self.changed_by.join(", "),
                self.map_spread
            )
        })
    }
}

/// Each frame's stability ([B, 3, H, W] normalized, `own` its explanations), the noise
/// of frame k seeded by `seeds[k]`.
pub fn stability(
    model: &RiaModel,
    store: &mut ParamStore<f32>,
    vocab: &Vocabulary,
    frames: &Tensor<f32>,
    own: &[Explanation],
    seeds: &[u64],
) -> Vec<Stability> {
    let dims = frames.shape.dims().to_vec();
    let (b, h, w) = (dims[0], dims[2], dims[3]);
    let len = 3 * h * w;
    let mut out: Vec<Stability> = (0..b).map(|_| Stability { changed_by: Vec::new(), map_spread: 0.0 }).collect();
    let mut spread = vec![(0.0f64, 0usize); b];
    for p in PERTURBATIONS {
        let mut data = Vec::with_capacity(b * len);
        for (frame, &seed) in frames.data.chunks_exact(len).zip(seeds) {
            data.extend(p.apply(frame, (h, w), seed));
        }
        let perturbed = {
            let mut tape = Tape::inference(store);
            let x = tape.input(Tensor::from_vec([b, 3, h, w], data));
            model.describe(&mut tape, x, vocab, &DescribeOptions::default())
        };
        for k in 0..b {
            if perturbed[k].reasons != own[k].reasons {
                out[k].changed_by.push(p.describe());
            }
            let (before, after) = (reason_maps(vocab, &own[k]), reason_maps(vocab, &perturbed[k]));
            for (r, map) in &before {
                if let Some((_, other)) = after.iter().find(|(s, _)| s == r) {
                    let as64 = |m: &[f32]| m.iter().map(|&v| v as f64).collect::<Vec<f64>>();
                    let rho = spearman(&as64(map), &as64(other));
                    if rho.is_finite() {
                        spread[k] = (spread[k].0 + 1.0 - rho, spread[k].1 + 1);
                    }
                }
            }
        }
    }
    for (s, (sum, n)) in out.iter_mut().zip(spread) {
        s.map_spread = if n > 0 { sum / n as f64 } else { 0.0 };
    }
    out
}

/// An explanation's reasons and their pooled maps.
fn reason_maps(vocab: &Vocabulary, e: &Explanation) -> Vec<(usize, Vec<f32>)> {
    vocab
        .reason_spans(&e.sentence.tokens)
        .into_iter()
        .map(|(r, span)| {
            let maps: Vec<&[f32]> = e.sentence.attention[span].iter().map(Vec::as_slice).collect();
            (r, mean_map(&maps))
        })
        .collect()
}

/// The seed of an image's perturbation noise: its file name's hash, so a frame is
/// perturbed the same way whatever batch it is in.
pub fn seed_of(image: &std::path::Path) -> u64 {
    let name = image.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default();
    crate::models::seeded::fnv1a64(name.as_bytes())
}

/// Both checks of a batch of frames ([B, 3, H, W] normalized, `own` their explanations):
/// each frame's warning, the familiarity's and the stability's joined, or None. Without
/// training-frame statistics only the stability is checked.
pub fn warnings(
    model: &RiaModel,
    store: &mut ParamStore<f32>,
    vocab: &Vocabulary,
    familiarity: Option<&Familiarity>,
    frames: &Tensor<f32>,
    own: &[Explanation],
    seeds: &[u64],
) -> Vec<Option<String>> {
    let unlike = match familiarity {
        Some(f) => f.warnings(model, store, frames.clone()),
        None => vec![None; own.len()],
    };
    let stable = stability(model, store, vocab, frames, own, seeds);
    unlike
        .into_iter()
        .zip(stable)
        .map(|(u, s)| match (u, s.warning()) {
            (Some(u), Some(s)) => Some(format!("{u}; {}", s.trim_start_matches("warning: "))),
            (u, s) => u.or(s),
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The blur as its definition reads, every value with its clamped taps: the
    /// row-wise blur must match it bit for bit.
    fn blur_reference(values: &mut [f32], (h, w): (usize, usize), sigma: f32) {
        let reach = (3.0 * sigma).ceil() as isize;
        let weights: Vec<f32> = (-reach..=reach).map(|d| (-(d * d) as f32 / (2.0 * sigma * sigma)).exp()).collect();
        let total: f32 = weights.iter().sum();
        let (wi, hi) = (w as isize, h as isize);
        let mut rows = vec![0.0f32; values.len()];
        for y in 0..hi {
            for x in 0..wi {
                rows[(y * wi + x) as usize] = (-reach..=reach)
                    .zip(&weights)
                    .map(|(d, wt)| wt * values[(y * wi + (x + d).clamp(0, wi - 1)) as usize])
                    .sum::<f32>()
                    / total;
            }
        }
        for y in 0..hi {
            for x in 0..wi {
                values[(y * wi + x) as usize] = (-reach..=reach)
                    .zip(&weights)
                    .map(|(d, wt)| wt * rows[((y + d).clamp(0, hi - 1) * wi + x) as usize])
                    .sum::<f32>()
                    / total;
            }
        }
    }

    #[test]
    fn the_blur_is_its_definition_bit_for_bit() {
        let mut rng = Rng::new(3);
        for (h, w, sigma) in [(180, 320, 1.0), (7, 6, 1.0), (6, 7, 1.0), (2, 3, 1.0), (1, 1, 1.0), (40, 30, 2.5)] {
            let mut v: Vec<f32> = (0..h * w).map(|_| (rng.next_f64() * 4.0 - 2.0) as f32).collect();
            v[0] = -0.0;
            let mut reference = v.clone();
            blur_plane(&mut v, (h, w), sigma);
            blur_reference(&mut reference, (h, w), sigma);
            let bits = |v: &[f32]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
            assert_eq!(bits(&v), bits(&reference), "{h}×{w}, σ {sigma}");
        }
    }

    #[test]
    fn each_perturbation_does_what_it_says_to_the_pixels() {
        let (h, w) = (4, 5);
        // A frame whose pixels are 0.5 in every channel, one pixel 0.9.
        let mut pixels = vec![0.5f32; 3 * h * w];
        pixels[7] = 0.9;
        let frame: Vec<f32> = pixels
            .iter()
            .enumerate()
            .map(|(i, &p)| (p - IMAGENET_MEAN[i / (h * w)]) / IMAGENET_STD[i / (h * w)])
            .collect();
        let back = |v: &[f32]| -> Vec<f32> {
            v.iter().enumerate().map(|(i, &x)| x * IMAGENET_STD[i / (h * w)] + IMAGENET_MEAN[i / (h * w)]).collect()
        };
        let b = back(&Perturbation::Brightness(0.8).apply(&frame, (h, w), 1));
        assert!((b[0] - 0.4).abs() < 1e-5 && (b[7] - 0.72).abs() < 1e-5);
        let c = back(&Perturbation::Contrast(0.8).apply(&frame, (h, w), 1));
        assert!((c[0] - 0.5).abs() < 1e-5 && (c[7] - 0.82).abs() < 1e-5, "mid-grey stays");
        let n = back(&Perturbation::Noise(0.04).apply(&frame, (h, w), 1));
        assert!(n.iter().zip(&pixels).all(|(a, b)| (a - b).abs() <= 0.04 + 1e-5));
        assert_ne!(n, back(&Perturbation::Noise(0.04).apply(&frame, (h, w), 2)), "the seed draws the noise");
        let s = back(&Perturbation::Blur(1.0).apply(&frame, (h, w), 1));
        assert!(s[7] < 0.9 && s[6] > 0.5 && (s.iter().sum::<f32>() - pixels.iter().sum::<f32>()).abs() < 0.2);
    }
}
