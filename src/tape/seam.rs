//! Where training needs something from outside the engine, the tape's layer defines the
//! seam and a higher layer implements it: here, batch norm over every rank's batch
//! (src/dist/batchnorm.rs implements it; src/ops/batchnorm.rs calls it).

use super::{Tape, Var};
use crate::params::ParamId;
use ria_kernels::Float;

/// The buffers of one batchnorm layer in the store.
#[derive(Clone, Copy, Debug)]
pub struct BatchNormState {
    pub running_mean: ParamId,
    pub running_var: ParamId,
    /// PyTorch's counter of training batches (kept so checkpoints round-trip).
    pub num_batches_tracked: Option<ParamId>,
    pub eps: f64,
    pub momentum: f64,
}

/// A training batch norm whose statistics are not this batch's alone: data-parallel
/// training's synchronized batch norm, over all ranks' batches (src/dist/batchnorm.rs).
/// This layer defines the seam so that the engine knows nothing of ranks: a tape handed
/// one (`Tape::sync_batchnorm`) is in `Mode::TrainSynced` and calls it for every
/// training-mode batch norm, which then records its own op.
pub trait SharedBatchNorm<T: Float> {
    /// How many replicas' batches the statistics are over.
    fn replicas(&self) -> usize;
    /// y = bn(x) recorded on `tape`, the running statistics moved in its store.
    fn forward(&self, tape: &mut Tape<'_, T>, x: Var, gamma: Var, beta: Var, state: &BatchNormState) -> Var;
}
