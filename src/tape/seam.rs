//! What the tape's seam for batch norm over every rank's batch carries: a batch-norm
//! layer's buffers. The seam itself, `SharedBatchNorm`, is in tape/mod.rs beside the
//! tape it records on (src/dist/batchnorm.rs implements it; src/ops/batchnorm.rs calls it).

use crate::params::ParamId;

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
