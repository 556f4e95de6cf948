//! The ways a test that runs without scenes removes part of a frame, and how well each
//! stands in for removing the thing itself. On synthetic data the truth is known: the
//! counterfactual Δ log p of removing each cause from the scene (counterfactual.rs). Each
//! operator removes the same cause's region from the frame instead, and the reason's
//! Δ log p under it is ranked against the counterfactual's, over every (generated reason,
//! cause) pair: Spearman's ρ, with a bootstrap 95 % interval over frames
//! (`counterfactual.operator_agreement.<operator>`).
//!
//! | operator | the removed pixels become | used by |
//! | --- | --- | --- |
//! | `grey` | the frame's mean colour (per channel) | cell masking, deletion and insertion curves |
//! | `blur` | the frame blurred (Gaussian, σ = [`BLUR_SIGMA`] pixels of the model's input) | the blurring test |
//! | `road` | noisy linear imputation (imputation.rs) | ROAD |

use super::estimate::Estimate;
use super::imputation::imputed;
use super::runs::run_variants;
use super::GeneratedReason;
use crate::data::reasons::Vocabulary;
use crate::data::synthetic::Scene;
use crate::draw::MaskCanvas;
use crate::error::Result;
use crate::eval::stats::Bootstrap;
use crate::models::decode::Sentence;
use crate::models::RiaModel;
use crate::params::ParamStore;
use crate::tensor::Tensor;

/// The blur's standard deviation: a quarter of a 32-pixel cell, so a blurred car is a
/// smear of its colours, not a car.
pub const BLUR_SIGMA: f32 = 8.0;

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Operator {
    Grey,
    Blur,
    Road,
}

impl Operator {
    pub const ALL: [Operator; 3] = [Operator::Grey, Operator::Blur, Operator::Road];

    pub fn key(&self) -> &'static str {
        match self {
            Operator::Grey => "grey",
            Operator::Blur => "blur",
            Operator::Road => "road",
        }
    }

    /// One normalized frame [3, H, W] with its `removed` pixels filled by this operator
    /// (`seed`: ROAD's noise).
    #[cfg(test)]
    pub fn fill(&self, frame: &[f32], removed: &[bool], (h, w): (usize, usize), seed: u64) -> Vec<f32> {
        match self {
            Operator::Blur => Operator::fill_blurred(frame, &blurred(frame, (h, w)), removed),
            _ => self.fill_with(frame, &[], removed, (h, w), seed),
        }
    }

    /// [`Operator::fill`] given the frame's blur ([`blurred`], made once per frame;
    /// unused by the other operators).
    pub fn fill_with(
        &self,
        frame: &[f32],
        blur: &[f32],
        removed: &[bool],
        (h, w): (usize, usize),
        seed: u64,
    ) -> Vec<f32> {
        match self {
            Operator::Road => imputed(frame, removed, (h, w), seed),
            Operator::Grey => {
                let mut out = frame.to_vec();
                for plane in out.chunks_exact_mut(h * w) {
                    let mean = (plane.iter().map(|&v| v as f64).sum::<f64>() / (h * w) as f64) as f32;
                    plane.iter_mut().zip(removed).filter(|(_, r)| **r).for_each(|(v, _)| *v = mean);
                }
                out
            }
            Operator::Blur => Operator::fill_blurred(frame, blur, removed),
        }
    }

    /// The frame with its removed pixels (each plane's) taken from its blur.
    fn fill_blurred(frame: &[f32], blur: &[f32], removed: &[bool]) -> Vec<f32> {
        let plane = removed.len();
        frame.iter().zip(blur).enumerate().map(|(i, (&v, &b))| if removed[i % plane] { b } else { v }).collect()
    }
}

/// A normalized frame [3, H, W] blurred, each plane by a Gaussian of σ = [`BLUR_SIGMA`]
/// pixels (its edge pixels repeated beyond it).
pub fn blurred(frame: &[f32], (h, w): (usize, usize)) -> Vec<f32> {
    let mut out = frame.to_vec();
    for plane in out.chunks_exact_mut(h * w) {
        crate::stability::blur_plane(plane, (h, w), BLUR_SIGMA);
    }
    out
}

/// Each frame of a batch [B, 3, H, W] blurred, in parallel.
pub fn blurred_frames(frames: &Tensor<f32>) -> Vec<Vec<f32>> {
    use rayon::prelude::*;
    let dims = frames.shape.dims();
    let (h, w) = (dims[2], dims[3]);
    frames.data.par_chunks_exact(3 * h * w).map(|f| blurred(f, (h, w))).collect()
}

/// A region of a scene's mask (bit 0) laid over an h × w frame: a pixel is in it where
/// the mask's pixel under its centre is.
pub fn region_at(mask: &MaskCanvas, (h, w): (usize, usize)) -> Vec<bool> {
    let mut out = vec![false; h * w];
    for y in 0..h {
        let my = ((y as f64 + 0.5) * mask.height as f64 / h as f64) as usize;
        for x in 0..w {
            let mx = ((x as f64 + 0.5) * mask.width as f64 / w as f64) as usize;
            out[y * w + x] = mask.bits[my.min(mask.height - 1) * mask.width + mx.min(mask.width - 1)] & 1 == 1;
        }
    }
    out
}

/// Per operator and frame, the (Δ log p under the operator, counterfactual Δ log p) of
/// every (generated reason, cause) pair.
#[derive(Default)]
pub(crate) struct OperatorTally {
    /// [operator][frame of the audit] → pairs.
    pairs: [Vec<Vec<(f64, f64)>>; 3],
}

impl OperatorTally {
    /// One batch of frames ([B, 3, H, W], normalized): each frame's causes (its scene's,
    /// in `Scene::causes` order) removed by each operator, its own sentence scored again;
    /// `drops[k][j][o]` is the counterfactual Δ log p of generated reason j of frame k
    /// when cause o is removed from the scene.
    #[allow(clippy::too_many_arguments)]
    pub fn run(
        &mut self,
        model: &RiaModel,
        store: &mut ParamStore<f32>,
        vocab: &Vocabulary,
        frames: &Tensor<f32>,
        sentences: &[Sentence],
        reasons: &[Vec<GeneratedReason>],
        scenes: &[&Scene],
        drops: &[&[Vec<f64>]],
        seeds: &[u64],
        batch: usize,
    ) -> Result<()> {
        let dims = frames.shape.dims();
        let (h, w) = (dims[2], dims[3]);
        let len = 3 * h * w;
        let blurs = blurred_frames(frames);
        // (frame, operator, cause, its region)
        let mut variants = Vec::new();
        for (k, scene) in scenes.iter().enumerate() {
            for (o, object) in scene.causes().into_iter().enumerate() {
                let region = region_at(&scene.object_mask(object), (h, w));
                for op in Operator::ALL {
                    variants.push((k, op, o, region.clone()));
                }
            }
        }
        let runs = run_variants(
            model,
            store,
            vocab,
            &variants,
            batch,
            false,
            |chunk| {
                use rayon::prelude::*;
                let pieces: Vec<Vec<f32>> = chunk
                    .par_iter()
                    .map(|(k, op, o, region)| {
                        let seed = seeds[*k] ^ (*o as u64 + 1).wrapping_mul(0x9E37_79B9_7F4A_7C15);
                        op.fill_with(&frames.data[k * len..(k + 1) * len], &blurs[*k], region, (h, w), seed)
                    })
                    .collect();
                Ok(Tensor::from_vec([chunk.len(), 3, h, w], pieces.concat()))
            },
            |(k, _, _, _)| sentences[*k].tokens.clone(),
        )?;
        let mut per_frame = vec![[Vec::new(), Vec::new(), Vec::new()]; reasons.len()];
        for (run, (k, op, o, _)) in runs.iter().zip(&variants) {
            let at = Operator::ALL.iter().position(|x| x == op).expect("an operator");
            for (j, g) in reasons[*k].iter().enumerate() {
                per_frame[*k][at].push((g.log_prob - run.log_prob(&g.span), drops[*k][j][*o]));
            }
        }
        for frame in per_frame {
            for (tally, pairs) in self.pairs.iter_mut().zip(frame) {
                tally.push(pairs);
            }
        }
        Ok(())
    }

    /// Each operator's agreement with the counterfactuals: Spearman over the pairs, the
    /// frames resampled.
    pub fn figures(&self, b: &Bootstrap) -> Vec<(&'static str, Estimate)> {
        Operator::ALL
            .iter()
            .zip(&self.pairs)
            .map(|(op, frames)| (op.key(), super::counterfactual::figures::pooled_spearman(frames, b)))
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn each_operator_fills_only_the_removed_pixels_as_it_says() {
        let (h, w) = (8, 10);
        let frame: Vec<f32> = (0..3 * h * w).map(|i| ((i * 7) % 13) as f32 * 0.1).collect();
        let removed: Vec<bool> = (0..h * w).map(|i| (2..5).contains(&(i / w)) && (3..7).contains(&(i % w))).collect();
        for op in Operator::ALL {
            let out = op.fill(&frame, &removed, (h, w), 1);
            for (i, (a, b)) in frame.iter().zip(&out).enumerate() {
                if !removed[i % (h * w)] {
                    assert_eq!(a, b, "{}: a kept pixel stays", op.key());
                }
            }
        }
        let grey = Operator::Grey.fill(&frame, &removed, (h, w), 1);
        let mean: f32 = frame[..h * w].iter().sum::<f32>() / (h * w) as f32;
        assert!((grey[2 * w + 3] - mean).abs() < 1e-5, "grey is the frame's mean colour");
    }

    #[test]
    fn a_region_is_laid_over_the_frame_by_pixel_centres() {
        let mut mask = MaskCanvas::new(20, 10);
        mask.rect(10.0, 0.0, 20.0, 5.0, 0);
        // Frame rows 0, 1, 2 sample mask rows 1, 3, 5: the rect holds rows 0–4; frame
        // columns 5–9 sample mask columns 11–19, inside it.
        let want: Vec<bool> = (0..50).map(|i| i / 10 < 2 && i % 10 >= 5).collect();
        assert_eq!(region_at(&mask, (5, 10)), want);
    }
}
