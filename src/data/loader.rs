//! Batches: images decoded and preprocessed in parallel, labels as teacher-forcing
//! inputs and targets.

use super::bddoia::Sample;
use super::image::load_tensor;
use super::masks::ReasonMasks;
use super::reasons::Vocabulary;
use crate::error::Result;
use crate::tensor::Tensor;
use rayon::prelude::*;

/// Images [B, 3, H, W] of the samples, loaded in parallel (the order is the samples').
pub fn load_images(samples: &[&Sample], h: usize, w: usize) -> Result<Tensor<f32>> {
    let images: Vec<Tensor<f32>> = samples.par_iter().map(|s| load_tensor(&s.image, h, w)).collect::<Result<_>>()?;
    let mut data = Vec::with_capacity(samples.len() * 3 * h * w);
    for t in images {
        data.extend(t.data);
    }
    Ok(Tensor::from_vec([samples.len(), 3, h, w], data))
}

/// Teacher forcing: `inputs[t]` are the words fed at step t (the label without its last
/// token), `targets[t]` the words to predict (the label without `<SOS>`), each B long.
pub fn teacher_forcing(samples: &[&Sample], vocab: &Vocabulary) -> (Vec<Vec<usize>>, Vec<Vec<i64>>) {
    let labels: Vec<Vec<usize>> = samples.iter().map(|s| vocab.encode(&s.reasons)).collect();
    let steps = vocab.sentence_len() - 1;
    let inputs = (0..steps).map(|t| labels.iter().map(|l| l[t]).collect()).collect();
    let targets = (0..steps).map(|t| labels.iter().map(|l| l[t + 1] as i64).collect()).collect();
    (inputs, targets)
}

/// The reason masks of the samples that have them, loaded in parallel (masks.rs).
pub fn load_masks(samples: &[&Sample]) -> Result<Vec<Option<ReasonMasks>>> {
    samples.par_iter().map(|s| s.mask.as_deref().map(ReasonMasks::load).transpose()).collect()
}

/// The attention targets of teacher forcing: β[t, b] is the target of the word image b
/// writes at step t (`targets[t][b]`), the pooled mask of the reason that word belongs
/// to, or zeros for delimiters, `<EOS>`, padding and reasons without a mask.
/// reason_targets: [B, R, S] (masks.rs); returns [T, B, S].
pub fn supervision_targets(samples: &[&Sample], vocab: &Vocabulary, reason_targets: &Tensor<f32>) -> Tensor<f32> {
    let (b, r, s) = (samples.len(), vocab.reason_count(), reason_targets.shape.dim(2));
    assert_eq!(reason_targets.shape.dims(), &[b, r, s], "supervision targets: reason targets are not [B, R, S]");
    let steps = vocab.sentence_len() - 1;
    let mut beta = vec![0.0f32; steps * b * s];
    for (i, sample) in samples.iter().enumerate() {
        let label = vocab.encode(&sample.reasons);
        for (reason, span) in vocab.reason_spans(&label) {
            let row = &reason_targets.data[(i * r + reason) * s..(i * r + reason + 1) * s];
            // The word at label position p is the target of step p − 1.
            for p in span {
                beta[((p - 1) * b + i) * s..((p - 1) * b + i + 1) * s].copy_from_slice(row);
            }
        }
    }
    Tensor::from_vec([steps, b, s], beta)
}
