//! One batch's training objective, built on a recording tape.

use crate::data::bddoia::Sample;
use crate::data::loader::{load_masks, supervision_targets, teacher_forcing};
use crate::data::masks::{batch_targets, ReasonMasks};
use crate::data::reasons::Vocabulary;
use crate::error::Result;
use crate::models::RiaModel;
use crate::tape::{Tape, Var};
use crate::tensor::Tensor;
use crate::train::config::TrainConfig;
use crate::Float;

/// The loss of one batch on a recording tape: eq. 4 averaged over the batch (padding
/// left out unless asked), plus the attention penalty and the attention supervision
/// when their λ > 0. `reason_targets` [B, R, S]: the batch's pooled reason masks
/// (masks.rs), needed with supervision only.
pub fn batch_loss<T: Float>(
    tape: &mut Tape<'_, T>,
    model: &RiaModel,
    regions: Var,
    samples: &[&Sample],
    vocab: &Vocabulary,
    cfg: &TrainConfig,
    reason_targets: Option<&Tensor<f32>>,
) -> Var {
    let (inputs, targets) = teacher_forcing(samples, vocab);
    let steps = model.decoder.teacher_forcing(tape, regions, &inputs);
    let ignore = if cfg.include_padding { -1 } else { vocab.null() as i64 };
    let mut loss = model.decoder.loss(tape, &steps, &targets, ignore);
    let alphas: Vec<Var> = steps.iter().map(|s| s.alpha).collect();
    if cfg.attention_reg > 0.0 {
        let penalty = tape.attention_penalty(&alphas, cfg.attention_reg);
        loss = tape.add(loss, penalty);
    }
    if let (true, Some(reason_targets)) = (cfg.attention_supervision > 0.0, reason_targets) {
        let beta = supervision_targets(samples, vocab, reason_targets).cast::<T>();
        let supervision = tape.attention_supervision(&alphas, beta, cfg.attention_supervision);
        loss = tape.add(loss, supervision);
    }
    loss
}

/// The pooled reason masks [B, R, S] of a batch, when attention is supervised.
pub fn batch_reason_targets(samples: &[&Sample], model: &RiaModel, vocab: &Vocabulary) -> Result<Tensor<f32>> {
    let masks = load_masks(samples)?;
    let refs: Vec<Option<&ReasonMasks>> = masks.iter().map(Option::as_ref).collect();
    Ok(batch_targets(&refs, vocab.set, vocab.reason_count(), model.cfg.feature_size()))
}
