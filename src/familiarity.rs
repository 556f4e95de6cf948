//! How like its training frames an input is, so that `ria explain` can say when an image
//! is unlike anything the model saw (a photograph of something else, noise, a flat
//! picture, a real dash-cam frame given to the synthetic-scene model) instead of
//! explaining it as if it were a road.
//!
//! Four descriptions of a frame are compared ([`describe`]): the encoder's pooled
//! features (each channel's mean and standard deviation over the regions), the pixels on
//! the region grid (each cell's mean and standard deviation of each colour), the
//! picture's layout (per colour, how much the cells' means differ, and the whole
//! picture's spread) and its texture (per colour, the logarithms of the neighbouring
//! values' mean differences and of the noise's standard deviation: what a blur, a
//! downscale or sensor noise change). At the end of training the mean μ_c and spread σ_c
//! of each value over (up to [`MAX_FRAMES`]) training frames go into the checkpoint's
//! metadata (`ria.familiarity`). A frame's distance in each description is the root mean
//! square of the largest tenth of its values' squared z-scores,
//!   z_c = (v_c − μ_c) / σ'_c,  σ'_c = √(σ_c² + (0.1 σ̄)²),
//! σ̄ the root mean square of the σ_c (the floor keeps a value that never varied in
//! training from turning any change into an infinite distance; the largest tenth, so
//! that a few values far out are not averaged away by many ordinary ones). Each
//! description's threshold is [`MARGIN`] times the 99th percentile of the held-out
//! (validation) frames' distances; an image above any threshold is called unlike the
//! training frames, and the warning gives the four figures and thresholds.
//!
//! Measured on the shipped demo model (thresholds 3.58, 5.68, 4.24 and 4.71 from 240
//! held-out frames): uniform noise (pixels 10.4, texture 8.9), flat grey, black and
//! sky-blue pictures (texture 19.6) and the training-curves plot (pixels 5.90) are each
//! above one; docs/explain.md §9 has the rates on held-out and shifted frames.

use crate::data::bddoia::Sample;
use crate::data::loader::load_images;
use crate::error::{Error, Result};
use crate::models::RiaModel;
use crate::params::ParamStore;
use crate::tape::Tape;
use crate::tensor::Tensor;
use serde::{Deserialize, Serialize};
use std::path::Path;

/// The checkpoint metadata key.
pub const KEY: &str = "ria.familiarity";
/// Training frames the statistics are taken over, at most (the first of the split).
pub const MAX_FRAMES: usize = 1024;
/// The threshold over the held-out frames' 99th percentile.
pub const MARGIN: f64 = 1.5;
/// Added to each texture figure before its logarithm (normalized units): a flat picture's
/// zero differences stay finite.
pub const TEXTURE_FLOOR: f64 = 1e-4;

/// The statistics of one kind of value over the training frames, and its threshold.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Part {
    /// μ_c and σ'_c (the floored spread) of each value.
    pub mean: Vec<f32>,
    pub spread: Vec<f32>,
    /// The held-out frames' 99th percentile distance, and the threshold above which an
    /// input is called unlike the training frames.
    pub held_out_p99: f64,
    pub threshold: f64,
}

impl Part {
    /// μ and σ' of `values` (one row per frame), the threshold still to be set.
    fn of(values: &[Vec<f32>]) -> Part {
        let (n, f) = (values.len() as f64, values[0].len());
        let mut mean = vec![0.0f64; f];
        for p in values {
            for (m, &v) in mean.iter_mut().zip(p) {
                *m += v as f64 / n;
            }
        }
        let mut var = vec![0.0f64; f];
        for p in values {
            for ((s, &v), m) in var.iter_mut().zip(p).zip(&mean) {
                *s += (v as f64 - m).powi(2) / n;
            }
        }
        let rms = (var.iter().sum::<f64>() / f as f64).sqrt();
        let floor = (0.1 * rms).powi(2).max(1e-12);
        Part {
            mean: mean.iter().map(|&m| m as f32).collect(),
            spread: var.iter().map(|&v| (v + floor).sqrt() as f32).collect(),
            held_out_p99: 0.0,
            threshold: 0.0,
        }
    }

    /// The root mean square z-score of `p` (see the module docs).
    pub fn distance(&self, p: &[f32]) -> f64 {
        let mut z2: Vec<f64> = p
            .iter()
            .zip(&self.mean)
            .zip(&self.spread)
            .map(|((&v, &m), &s)| ((v as f64 - m as f64) / s as f64).powi(2))
            .collect();
        z2.sort_by(|a, b| b.total_cmp(a));
        let top = (z2.len() / 10).max(1);
        (z2[..top].iter().sum::<f64>() / top as f64).sqrt()
    }

    /// The threshold from the held-out frames' values.
    fn set_threshold(&mut self, held: &[Vec<f32>]) {
        let mut d: Vec<f64> = held.iter().map(|p| self.distance(p)).collect();
        d.sort_by(f64::total_cmp);
        self.held_out_p99 = d[((d.len() as f64 * 0.99).ceil() as usize).clamp(1, d.len()) - 1];
        self.threshold = MARGIN * self.held_out_p99;
    }
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Familiarity {
    /// The encoder's pooled features (each channel's mean and spread over the regions).
    pub features: Part,
    /// The input's pixels on the region grid (each cell's mean and spread of each colour).
    pub pixels: Part,
    /// The picture's layout ([`Described::layout`]).
    pub layout: Part,
    /// The picture's texture ([`Described::texture`]); absent from checkpoints stamped
    /// before it was measured, whose frames are then not judged by it.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub texture: Option<Part>,
    /// Frames the statistics were taken over, and held-out frames the thresholds were.
    pub frames: usize,
    pub held_out: usize,
}

/// What is compared for each image of a batch [B, 3, H, W]: the encoder's pooled
/// features (each channel's mean over the regions, then its standard deviation over
/// them) and the pixels' (each grid cell's mean and standard deviation of each colour of
/// the normalized input). A flat picture is caught by the second, a picture of other
/// things by the first.
pub fn describe(model: &RiaModel, store: &mut ParamStore<f32>, images: Tensor<f32>) -> Vec<Described> {
    let pixels = pixel_stats(&images, model.cfg.feature_size());
    let textures: Vec<Vec<f32>> = (0..images.shape.dims()[0]).map(|i| texture_of(&images, i)).collect();
    let mut tape = Tape::inference(store);
    let x = tape.input(images);
    let regions = model.encoder.features(&mut tape, x, false);
    let shape = tape.shape(regions).clone();
    let (b, s, f) = (shape.dims()[0], shape.dims()[1], shape.dims()[2]);
    let data = tape.data(regions);
    (0..b)
        .map(|i| {
            let (mut sum, mut sq) = (vec![0.0f64; f], vec![0.0f64; f]);
            for r in 0..s {
                for (c, &v) in data[(i * s + r) * f..(i * s + r + 1) * f].iter().enumerate() {
                    sum[c] += v as f64;
                    sq[c] += v as f64 * v as f64;
                }
            }
            let (cells, layout) = pixels[i].clone();
            let texture = textures[i].clone();
            Described { features: mean_and_spread(&sum, &sq, s as f64), pixels: cells, layout, texture }
        })
        .collect()
}

/// What is compared of one image (see [`describe`]).
#[derive(Clone, Debug)]
pub struct Described {
    pub features: Vec<f32>,
    pub pixels: Vec<f32>,
    /// Per colour, the spread of the cells' means across the picture and the whole
    /// picture's spread: a road scene always has sky above and road below.
    pub layout: Vec<f32>,
    /// Per colour, the logarithms of the mean absolute difference between horizontally
    /// and between vertically neighbouring values, and of the noise's standard deviation
    /// by Immerkær's estimate (*Fast Noise Variance Estimation*, CVIU 64(2), 1996):
    /// what a blur, a downscale and sensor noise change, which the cells' means and
    /// spreads barely see. Logarithms, since each of them scales.
    pub texture: Vec<f32>,
}

/// [`Described::texture`] of image `i` of a batch [B, C, H, W].
fn texture_of(images: &Tensor<f32>, i: usize) -> Vec<f32> {
    let d = images.shape.dims();
    let (c, h, w) = (d[1], d[2], d[3]);
    let mut out = Vec::with_capacity(3 * c);
    if h < 3 || w < 3 {
        return vec![0.0; 3 * c];
    }
    for ch in 0..c {
        let plane = &images.data[(i * c + ch) * h * w..(i * c + ch + 1) * h * w];
        let at = |y: usize, x: usize| plane[y * w + x] as f64;
        let (mut across, mut down, mut high) = (0.0f64, 0.0f64, 0.0f64);
        for y in 0..h {
            for x in 0..w {
                if x + 1 < w {
                    across += (at(y, x + 1) - at(y, x)).abs();
                }
                if y + 1 < h {
                    down += (at(y + 1, x) - at(y, x)).abs();
                }
                if (1..h - 1).contains(&y) && (1..w - 1).contains(&x) {
                    // Immerkær's kernel [1 −2 1; −2 4 −2; 1 −2 1]: the difference of two
                    // Laplacians, which cancels the picture's edges and keeps its noise.
                    let corners = at(y - 1, x - 1) + at(y - 1, x + 1) + at(y + 1, x - 1) + at(y + 1, x + 1);
                    let sides = at(y - 1, x) + at(y, x - 1) + at(y, x + 1) + at(y + 1, x);
                    high += (corners - 2.0 * sides + 4.0 * at(y, x)).abs();
                }
            }
        }
        let noise = (std::f64::consts::FRAC_PI_2).sqrt() * high / (6.0 * ((h - 2) * (w - 2)) as f64);
        for v in [across / (h * (w - 1)) as f64, down / ((h - 1) * w) as f64, noise] {
            out.push((v + TEXTURE_FLOOR).ln() as f32);
        }
    }
    out
}

/// Means then standard deviations, from sums and sums of squares over `n` values.
fn mean_and_spread(sum: &[f64], sq: &[f64], n: f64) -> Vec<f32> {
    let mean = sum.iter().map(|&v| v / n);
    let std = sum.iter().zip(sq).map(|(&a, &q)| (q / n - (a / n).powi(2)).max(0.0).sqrt());
    mean.chain(std).map(|v| v as f32).collect()
}

/// Each grid cell's mean and standard deviation of each colour, per image.
fn pixel_stats(images: &Tensor<f32>, (gh, gw): (usize, usize)) -> Vec<(Vec<f32>, Vec<f32>)> {
    let d = images.shape.dims();
    let (b, c, h, w) = (d[0], d[1], d[2], d[3]);
    (0..b)
        .map(|i| {
            let cells = gh * gw * c;
            let (mut sum, mut sq, mut n) = (vec![0.0f64; cells], vec![0.0f64; cells], vec![0.0f64; cells]);
            for ch in 0..c {
                for y in 0..h {
                    for x in 0..w {
                        let cell = ((y * gh / h) * gw + x * gw / w) * c + ch;
                        let v = images.data[((i * c + ch) * h + y) * w + x] as f64;
                        sum[cell] += v;
                        sq[cell] += v * v;
                        n[cell] += 1.0;
                    }
                }
            }
            let mean: Vec<f64> = sum.iter().zip(&n).map(|(s, n)| s / n).collect();
            let std = sq.iter().zip(&n).zip(&mean).map(|((q, n), m)| (q / n - m * m).max(0.0).sqrt());
            // And per colour, how much the cells' means differ across the picture: a
            // road scene always has sky above and road below, a flat picture nothing.
            let across = (0..c).map(|ch| {
                let m: Vec<f64> = mean.iter().skip(ch).step_by(c).copied().collect();
                let avg = m.iter().sum::<f64>() / m.len() as f64;
                (m.iter().map(|v| (v - avg).powi(2)).sum::<f64>() / m.len() as f64).sqrt()
            });
            // And per colour, the whole picture's spread.
            let whole = (0..c).map(|ch| {
                let (s, q, k) = (0..gh * gw).fold((0.0, 0.0, 0.0), |(s, q, k), cell| {
                    (s + sum[cell * c + ch], q + sq[cell * c + ch], k + n[cell * c + ch])
                });
                (q / k - (s / k) * (s / k)).max(0.0f64).sqrt()
            });
            let cells: Vec<f32> = mean.iter().copied().chain(std).map(|v| v as f32).collect();
            (cells, across.chain(whole).map(|v| v as f32).collect())
        })
        .collect()
}

impl Familiarity {
    /// The distances of an image's features, pixels, layout and texture (0 where the
    /// checkpoint holds no texture statistics).
    pub fn distances(&self, d: &Described) -> [f64; 4] {
        [
            self.features.distance(&d.features),
            self.pixels.distance(&d.pixels),
            self.layout.distance(&d.layout),
            self.texture.as_ref().map_or(0.0, |t| t.distance(&d.texture)),
        ]
    }

    /// The statistics of `model` over `train` (its first [`MAX_FRAMES`]) and the
    /// thresholds from `held_out`, in batches of `batch` frames.
    pub fn measure(
        model: &RiaModel,
        store: &mut ParamStore<f32>,
        train: &[Sample],
        held_out: &[Sample],
        batch: usize,
    ) -> Result<Familiarity> {
        let (h, w) = (model.cfg.image_h, model.cfg.image_w);
        let mut described = |samples: &[Sample]| -> Result<Vec<Described>> {
            let mut out = Vec::with_capacity(samples.len());
            for chunk in samples.chunks(batch.max(1)) {
                let refs: Vec<&Sample> = chunk.iter().collect();
                out.extend(describe(model, store, load_images(&refs, h, w)?));
            }
            Ok(out)
        };
        let train = described(&train[..train.len().min(MAX_FRAMES)])?;
        let held = described(held_out)?;
        if train.is_empty() || held.is_empty() {
            return Err(Error::new("the familiarity statistics need training and held-out frames"));
        }
        let part = |get: fn(&Described) -> &Vec<f32>| {
            let values: Vec<Vec<f32>> = train.iter().map(|d| get(d).clone()).collect();
            let mut p = Part::of(&values);
            p.set_threshold(&held.iter().map(|d| get(d).clone()).collect::<Vec<_>>());
            p
        };
        Ok(Familiarity {
            features: part(|d| &d.features),
            pixels: part(|d| &d.pixels),
            layout: part(|d| &d.layout),
            texture: Some(part(|d| &d.texture)),
            frames: train.len(),
            held_out: held.len(),
        })
    }

    /// The statistics a checkpoint holds, if it holds them.
    pub fn of_checkpoint(path: &Path) -> Result<Option<Familiarity>> {
        let meta = crate::weights::read_metadata(path)?;
        meta.get(KEY)
            .map(|json| {
                serde_json::from_str(json)
                    .map_err(|e| Error::new(format!("{}: metadata {KEY} is not readable ({e})", path.display())))
            })
            .transpose()
    }

    /// The checkpoint metadata entry.
    pub fn metadata_entry(&self) -> (String, String) {
        (KEY.to_string(), serde_json::to_string(self).expect("the statistics serialize"))
    }

    /// Each frame's warning (None: like the training frames), for normalized frames
    /// [B, 3, H, W] as the model reads them: what every output that carries an
    /// explanation carries beside it.
    pub fn warnings(&self, model: &RiaModel, store: &mut ParamStore<f32>, frames: Tensor<f32>) -> Vec<Option<String>> {
        describe(model, store, frames).iter().map(|d| self.warning(self.distances(d))).collect()
    }

    /// The warning for an image at these distances, or None when it is like the
    /// training frames.
    pub fn warning(&self, [df, dp, dl, dt]: [f64; 4]) -> Option<String> {
        let (f, p, l) = (&self.features, &self.pixels, &self.layout);
        let t = self.texture.as_ref().map_or(f64::INFINITY, |t| t.threshold);
        (df > f.threshold || dp > p.threshold || dl > l.threshold || dt > t).then(|| {
            let texture =
                if t.is_finite() { format!("; of its texture {dt:.2}, threshold {t:.2}") } else { String::new() };
            format!(
                "warning: this image is unlike the frames the model was trained on (distance of its features {df:.2}, threshold {:.2}; of its pixels {dp:.2}, threshold {:.2}; of its layout {dl:.2}, threshold {:.2}{texture}; each threshold {MARGIN} × the 99th percentile of {} held-out frames), so its explanation says little",
                f.threshold, p.threshold, l.threshold, self.held_out
            )
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rng::Rng;

    /// The distance is the root mean square of the largest tenth of the squared
    /// z-scores: one value far out among ordinary ones sets it, as the warning needs.
    #[test]
    fn the_distance_is_the_largest_tenth_of_the_z_scores() {
        let part = Part { mean: vec![0.0; 20], spread: vec![1.0; 20], held_out_p99: 0.0, threshold: 0.0 };
        let mut v = vec![0.5f32; 20];
        (v[3], v[11]) = (6.0, -8.0);
        // The two largest of twenty: √((36 + 64) / 2).
        assert!((part.distance(&v) - 50f64.sqrt()).abs() < 1e-9, "{}", part.distance(&v));
        let spread = Part { spread: vec![2.0; 20], ..part.clone() };
        assert!((spread.distance(&v) - 50f64.sqrt() / 2.0).abs() < 1e-9, "z-scores divide by the spread");
        assert!((part.distance(&[0.5; 20]) - 0.5).abs() < 1e-9);
    }

    /// Immerkær's estimate recovers the standard deviation of noise on a smooth picture
    /// (a ramp, whose second differences vanish), and the neighbour differences follow the
    /// noise: a blur's lowering and a camera's noise show in the texture.
    #[test]
    fn the_texture_measures_the_noise_on_a_smooth_picture() {
        let (h, w) = (64, 96);
        let mut rng = Rng::new(3);
        for sigma in [0.02f64, 0.1, 0.3] {
            // Uniform noise of half-width a has standard deviation a / √3.
            let a = sigma * 3f64.sqrt();
            let data: Vec<f32> =
                (0..3 * h * w).map(|i| ((i % w) as f64 / w as f64 + rng.uniform(-a, a)) as f32).collect();
            let t = texture_of(&Tensor::from_vec([1, 3, h, w], data), 0);
            for ch in 0..3 {
                let noise = (t[3 * ch + 2] as f64).exp() - TEXTURE_FLOOR;
                assert!((noise / sigma - 1.0).abs() < 0.08, "σ {sigma}: estimated {noise}");
            }
        }
        let flat = texture_of(&Tensor::from_vec([1, 3, h, w], vec![0.5f32; 3 * h * w]), 0);
        assert!(flat.iter().all(|&v| (v as f64 - TEXTURE_FLOOR.ln()).abs() < 1e-6), "{flat:?}");
    }
}
