//! Batch norm synchronized across ranks (torch.nn.SyncBatchNorm): training-mode batch
//! norm whose statistics are those of all ranks' batches together, M values per channel
//! in all. Forward sums Σ x and the count, then Σ (x − mean)², over the ranks; backward
//! sums the ranks' Σ dy and Σ dy·x̂ for dx, while dγ and dβ take this rank's sums only
//! (the gradient all-reduce adds the ranks'). Cross-rank sums run in f64, in rank order.
//!
//! The tape knows nothing of ranks: it calls this through `tape::SharedBatchNorm`,
//! the seam its layer defines, when a training loop hands it one (`Tape::sync_batchnorm`).
//! An op cannot return an error, so a failed all-reduce is kept here: every later
//! synchronized batch norm of the step then uses this rank's own statistics without
//! calling the collective again, and the training loop, which asks [`SyncBatchNorm::failure`]
//! after its backward, ends the step with the error, naming the rank that failed.

use super::Collective;
use crate::error::{Error, Result};
use crate::tape::seam::BatchNormState;
use crate::tape::SharedBatchNorm;
use crate::tape::{BackwardCtx, Op, Reads, Tape, Var};
use ria_kernels::batchnorm::parts::{self, BatchStats};
use ria_kernels::batchnorm::BatchNormParams;
use ria_kernels::Float;
use std::sync::{Arc, Mutex};

/// Synchronized batch norm over `dist`'s ranks.
pub struct SyncBatchNorm(Arc<Sums>);

/// The ranks, and the first failure of a sum over them (shared with the recorded ops).
struct Sums {
    dist: Arc<dyn Collective>,
    failed: Mutex<Option<Error>>,
}

impl SyncBatchNorm {
    pub fn new(dist: Arc<dyn Collective>) -> Arc<Self> {
        Arc::new(SyncBatchNorm(Arc::new(Sums { dist, failed: Mutex::new(None) })))
    }

    /// The first failure since the last call, if any (and clears it).
    pub fn failure(&self) -> Result<()> {
        match self.0.failed.lock().unwrap_or_else(|p| p.into_inner()).take() {
            Some(e) => Err(e.context("synchronized batch norm")),
            None => Ok(()),
        }
    }
}

impl Sums {
    /// Keeps `e` unless an earlier failure is kept.
    fn fail(&self, e: Error) {
        self.failed.lock().unwrap_or_else(|p| p.into_inner()).get_or_insert(e);
    }

    /// buf ← Σ over the ranks; false (buf unchanged) once a sum has failed.
    fn sum(&self, buf: &mut [f64]) -> bool {
        let mut failed = self.failed.lock().unwrap_or_else(|p| p.into_inner());
        if failed.is_some() {
            return false;
        }
        match self.dist.all_reduce_f64(buf) {
            Ok(()) => true,
            Err(e) => {
                *failed = Some(e);
                false
            }
        }
    }

    /// All ranks' mean and biased variance per channel, and their count of values: Σ x
    /// and the count summed over the ranks, then Σ (x − mean)² about the global mean.
    /// This rank's own after a failure.
    fn stats<T: Float>(&self, x: &[T], p: &BatchNormParams) -> Result<(Vec<T>, Vec<T>, usize)> {
        let c = p.channels;
        let mut sums: Vec<f64> = parts::channel_sums(x, p).iter().map(|v| v.to_f64()).collect();
        sums.push((p.batch * p.spatial) as f64);
        self.sum(&mut sums);
        let count = sums[c] as usize;
        if count < 2 {
            return Err(Error::new(format!(
                "synchronized batch norm: training needs more than one value per channel over all ranks, got {count}"
            )));
        }
        let mean: Vec<T> = sums[..c].iter().map(|&s| T::from_f64(s / count as f64)).collect();
        let mut sq: Vec<f64> = parts::channel_sq_dev(x, &mean, p).iter().map(|v| v.to_f64()).collect();
        self.sum(&mut sq);
        let var = sq.iter().map(|&s| T::from_f64(s / count as f64)).collect();
        Ok((mean, var, count))
    }
}

impl<T: Float> SharedBatchNorm<T> for SyncBatchNorm {
    fn replicas(&self) -> usize {
        self.0.dist.size()
    }

    fn forward(&self, tape: &mut Tape<'_, T>, x: Var, gamma: Var, beta: Var, state: &BatchNormState) -> Var {
        let s = tape.shape(x).clone();
        let p = BatchNormParams {
            batch: s.dim(0),
            channels: s.dim(1),
            spatial: s.dim(2) * s.dim(3),
            eps: state.eps,
            momentum: state.momentum,
        };
        let (stats_mean, stats_var, count) = match self.0.stats(tape.data(x), &p) {
            Ok(stats) => stats,
            Err(e) => {
                // Too few values over all ranks (every rank sees the same count): kept as
                // the failure the step ends with; unit statistics keep y finite till then.
                self.0.fail(e);
                (vec![T::ZERO; p.channels], vec![T::ONE; p.channels], 2)
            }
        };
        let stats = BatchStats { mean: &stats_mean, var: &stats_var, count };
        let mut y = tape.output_buffer(s); // the kernel writes every element
        let (mut mean, mut invstd) = (vec![T::ZERO; p.channels], vec![T::ZERO; p.channels]);
        let mut rm = std::mem::take(&mut tape.store_mut().value_mut(state.running_mean).data);
        let mut rv = std::mem::take(&mut tape.store_mut().value_mut(state.running_var).data);
        let (xd, g, b) = (tape.data(x), tape.data(gamma), tape.data(beta));
        parts::train_apply(&mut y.data, &mut mean, &mut invstd, &mut rm, &mut rv, xd, g, b, &stats, &p);
        let store = tape.store_mut();
        store.value_mut(state.running_mean).data = rm;
        store.value_mut(state.running_var).data = rv;
        if let Some(id) = state.num_batches_tracked {
            store.value_mut(id).data[0] += T::ONE;
        }
        let op = SyncBatchNormOp { p, count, saved_mean: mean, saved_invstd: invstd, sums: self.0.clone() };
        tape.record1(op, &[x, gamma, beta], y)
    }
}

struct SyncBatchNormOp<T> {
    p: BatchNormParams,
    count: usize,
    saved_mean: Vec<T>,
    saved_invstd: Vec<T>,
    sums: Arc<Sums>,
}

impl<T: Float> Op<T> for SyncBatchNormOp<T> {
    fn name(&self) -> &'static str {
        "batchnorm2d(train, synchronized)"
    }
    fn attributes(&self) -> String {
        let (p, ranks) = (&self.p, self.sums.dist.size());
        format!("eps {} momentum {}, {ranks} ranks, {} values per channel", p.eps, p.momentum, self.count)
    }
    fn backward(&self, ctx: &mut BackwardCtx<'_, T>) {
        let (x, gamma) = (ctx.input(0), ctx.input(1));
        let Some(dy) = ctx.output_grad(0) else { return };
        let mut g = ctx.input_grads_stored(&[true]).into_iter();
        let (dx, dgamma, dbeta) = (g.next().flatten(), g.next().flatten(), g.next().flatten());
        let (dgamma, dbeta) = (dgamma.map(|g| g.0), dbeta.map(|g| g.0));
        let local = parts::grad_sums(dy, x, &self.saved_mean, &self.saved_invstd, &self.p);
        parts::accumulate_affine(dgamma, dbeta, &local);
        let mut flat: Vec<f64> = local.iter().flat_map(|&(a, b)| [a.to_f64(), b.to_f64()]).collect();
        self.sums.sum(&mut flat);
        let global: Vec<(T, T)> = flat.chunks_exact(2).map(|v| (T::from_f64(v[0]), T::from_f64(v[1]))).collect();
        if let Some((dx, store)) = dx {
            let (mean, invstd) = (&self.saved_mean, &self.saved_invstd);
            parts::input_grad(dx, store, dy, x, mean, invstd, gamma, &global, self.count, &self.p);
        }
    }
    fn reads(&self) -> Reads {
        Reads::INPUTS
    }
}
