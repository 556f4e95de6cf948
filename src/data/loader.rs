//! Batches: images decoded and preprocessed in parallel, labels as teacher-forcing
//! inputs and targets.

use super::bddoia::Sample;
use super::image::load_tensor;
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

/// A reason mask file (bit r for reason r), at its own resolution.
pub fn load_mask(path: &std::path::Path) -> Result<(Vec<u8>, usize, usize)> {
    let img = image::open(path).map_err(|e| crate::error::Error::new(format!("{}: {e}", path.display())))?.to_luma8();
    let (w, h) = (img.width() as usize, img.height() as usize);
    Ok((img.into_raw(), w, h))
}
