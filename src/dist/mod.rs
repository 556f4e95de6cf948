//! Data-parallel training's communication: the `Collective` interface and what training
//! builds on it.
//!
//! N ranks (processes under `mpirun`, or threads in one process) train one model. Every
//! rank holds the whole model; each global batch (the single-process batch, in the
//! single-process order) is cut into N contiguous shares, rank r computing share r:
//!
//!   share_r = batch[⌈r·B/N⌉ .. ⌈(r+1)·B/N⌉]                       (B frames, N ranks)
//!   loss_r  = (Σ over share_r of the per-frame loss) / B            (the global B)
//!   grad    = Σ_r ∂loss_r/∂θ = ∂/∂θ (Σ over the batch / B)          (one all-reduce)
//!
//! so the reduced gradient is the single-process one up to the order of its sums, and
//! every rank then takes the same optimizer step on the same bits. Sums across ranks run
//! in rank order, element by element (((x_0 + x_1) + x_2) + …), in every backend: a run
//! is bitwise reproducible for a given N, and the simulated backend gives the MPI one's
//! bits.
//!
//! Backends: `Single` (one process, every operation the identity), `threads::Threads`
//! (N simulated ranks on threads of one process: the test suite's), and the MPI
//! library's (mpi/, a crate of its own: the `ria-mpi` binary).

pub mod batchnorm;
pub mod threads;

use crate::error::{Error, Result};
use crate::params::{EntryKind, ParamStore};
use serde::{de::DeserializeOwned, Serialize};
use std::sync::Arc;
use std::time::{Duration, Instant};

/// What data-parallel training needs from a communication library. Every rank calls the
/// same operations in the same order; an operation returns an error when another rank
/// failed (the simulated backend; MPI stops the job itself).
pub trait Collective: Send + Sync {
    fn rank(&self) -> usize;
    fn size(&self) -> usize;
    /// buf ← Σ_r buf_r over the ranks, summed in rank order element by element: every
    /// rank receives the same bits.
    fn all_reduce_f32(&self, buf: &mut [f32]) -> Result<()>;
    /// As `all_reduce_f32`, for the statistics that are summed in f64.
    fn all_reduce_f64(&self, buf: &mut [f64]) -> Result<()>;
    /// buf ← rank `root`'s buf (every rank passes a buffer of the same length).
    fn broadcast_f32(&self, buf: &mut [f32], root: usize) -> Result<()>;
    /// Every rank's `bytes`, in rank order (lengths may differ).
    fn all_gather_bytes(&self, bytes: &[u8]) -> Result<Vec<Vec<u8>>>;
    fn barrier(&self) -> Result<()>;
    /// The backend, as a log line names it ("one process", "2 simulated ranks", "MPI …").
    fn describe(&self) -> String;
    /// Tells the other ranks that this one failed with `message` (the simulated backend
    /// wakes the ranks waiting for it; MPI aborts the job). Never fails.
    fn abort(&self, message: &str);
}

/// One process: rank 0 of 1.
pub struct Single;

impl Collective for Single {
    fn rank(&self) -> usize {
        0
    }
    fn size(&self) -> usize {
        1
    }
    fn all_reduce_f32(&self, _: &mut [f32]) -> Result<()> {
        Ok(())
    }
    fn all_reduce_f64(&self, _: &mut [f64]) -> Result<()> {
        Ok(())
    }
    fn broadcast_f32(&self, _: &mut [f32], _: usize) -> Result<()> {
        Ok(())
    }
    fn all_gather_bytes(&self, bytes: &[u8]) -> Result<Vec<Vec<u8>>> {
        Ok(vec![bytes.to_vec()])
    }
    fn barrier(&self) -> Result<()> {
        Ok(())
    }
    fn describe(&self) -> String {
        "one process".into()
    }
    fn abort(&self, _: &str) {}
}

pub fn single() -> Arc<dyn Collective> {
    Arc::new(Single)
}

/// Rank r's share of a batch of `len` frames over `size` ranks: ⌈r·len/size⌉ ..
/// ⌈(r+1)·len/size⌉. When len < size the last ranks' shares are empty, never rank 0's
/// (whose running statistics the others take, see `broadcast_store`).
pub fn share(len: usize, rank: usize, size: usize) -> std::ops::Range<usize> {
    (rank * len).div_ceil(size)..((rank + 1) * len).div_ceil(size)
}

/// Every rank's outcome of a step that can fail on one rank only (reading its frames,
/// a check): Ok on every rank when all succeeded, otherwise the same error on every rank,
/// naming the ranks that failed and why. Keeps a failure on one rank from leaving the
/// others waiting in their next collective.
pub fn agree<T>(dist: &dyn Collective, outcome: Result<T>) -> Result<T> {
    let mine = match &outcome {
        Ok(_) => Vec::new(),
        Err(e) => {
            let mut b = vec![1u8];
            b.extend(e.message().as_bytes());
            b
        }
    };
    let all = dist.all_gather_bytes(&mine)?;
    let failed: Vec<String> = all
        .iter()
        .enumerate()
        .filter(|(_, b)| !b.is_empty())
        .map(|(r, b)| format!("rank {r}: {}", String::from_utf8_lossy(&b[1..])))
        .collect();
    match (outcome, failed.is_empty()) {
        (Ok(v), true) => Ok(v),
        (Err(e), _) if dist.size() == 1 => Err(e),
        _ => Err(Error::new(failed.join("; "))),
    }
}

/// Pieces of work shared out over the ranks: rank r computes the pieces k with
/// k mod N = r (`compute(k)`), and every rank receives every piece's value, in piece
/// order. An evaluation cut into batches this way computes each batch exactly as one
/// process would, so its figures are one process's. Values travel as postcard's bytes,
/// every float bit for bit; one process exchanges nothing.
pub fn gather<T: Serialize + DeserializeOwned>(
    dist: &dyn Collective,
    pieces: usize,
    mut compute: impl FnMut(usize) -> Result<T>,
) -> Result<Vec<T>> {
    if dist.size() == 1 {
        return (0..pieces).map(compute).collect();
    }
    let encode = |k| postcard::to_allocvec(&compute(k)?).map_err(|e| Error::new(format!("piece {k}: {e}")));
    let bytes = gather_pieces(dist, pieces, encode)?;
    let n = dist.size();
    let decode = |(k, b): (usize, &Vec<u8>)| {
        postcard::from_bytes(b).map_err(|e| Error::new(format!("piece {k} from rank {}: {e}", k % n)))
    };
    bytes.iter().enumerate().map(decode).collect()
}

/// What every rank adds up after its step: its share of the batch's loss (summed in
/// rank order, in f64) and whether it was asked to stop (then all ranks stop after
/// this step).
pub fn step_totals(dist: &dyn Collective, loss: f64, stop: bool) -> Result<(f64, bool)> {
    let mut sums = [loss, if stop { 1.0 } else { 0.0 }];
    dist.all_reduce_f64(&mut sums)?;
    Ok((sums[0], sums[1] > 0.0))
}

/// `gather`'s exchange: each piece as bytes.
fn gather_pieces(
    dist: &dyn Collective,
    pieces: usize,
    mut compute: impl FnMut(usize) -> Result<Vec<u8>>,
) -> Result<Vec<Vec<u8>>> {
    let (rank, n) = (dist.rank(), dist.size());
    let mut mine = Vec::new();
    let outcome = (rank..pieces).step_by(n).try_for_each(|k| {
        let b = compute(k)?;
        mine.extend((b.len() as u64).to_le_bytes());
        mine.extend(b);
        Ok(())
    });
    agree(dist, outcome)?;
    if n == 1 {
        return Ok(split_pieces(&mine));
    }
    let per_rank: Vec<Vec<Vec<u8>>> = dist.all_gather_bytes(&mine)?.iter().map(|b| split_pieces(b)).collect();
    let mut out = Vec::with_capacity(pieces);
    for k in 0..pieces {
        let piece =
            per_rank[k % n].get(k / n).ok_or_else(|| Error::new(format!("rank {} sent no piece {k}", k % n)))?;
        out.push(piece.clone());
    }
    Ok(out)
}

/// The length-prefixed pieces `gather_pieces` packs one rank's results into.
fn split_pieces(mut b: &[u8]) -> Vec<Vec<u8>> {
    let mut out = Vec::new();
    while let Some((len, rest)) = b.split_first_chunk::<8>() {
        let len = (u64::from_le_bytes(*len) as usize).min(rest.len());
        out.push(rest[..len].to_vec());
        b = &rest[len..];
    }
    out
}

/// Checks that every rank holds the same `what` (a hash of the configuration, of the
/// data set's listing): an error naming the ranks whose value differs from rank 0's.
pub fn check_same(dist: &dyn Collective, what: &str, value: u64, detail: &str) -> Result<()> {
    let mut mine = value.to_le_bytes().to_vec();
    mine.extend(detail.as_bytes());
    let all = dist.all_gather_bytes(&mine)?;
    let differing: Vec<String> = all
        .iter()
        .enumerate()
        .filter(|(_, b)| b[..8] != all[0][..8])
        .map(|(r, b)| format!("rank {r} ({})", String::from_utf8_lossy(&b[8..])))
        .collect();
    if differing.is_empty() {
        return Ok(());
    }
    Err(Error::new(format!(
        "the ranks disagree on {what}: {} differ from rank 0 ({}); every rank must be started with the same \
         settings and see the same files",
        differing.join(", "),
        String::from_utf8_lossy(&all[0][8..])
    )))
}

/// The fingerprint `check_same` compares: FNV-1a, 64 bits (`rng::fnv1a64`).
pub use crate::rng::fnv1a64 as fingerprint;

/// Time a rank spends communicating, against the rest of its step.
#[derive(Clone, Copy, Debug, Default)]
pub struct CommTimer {
    pub communication: Duration,
}

impl CommTimer {
    /// Runs `f`, counting its time as communication.
    pub fn time<R>(&mut self, f: impl FnOnce() -> R) -> R {
        let t = Instant::now();
        let r = f();
        self.communication += t.elapsed();
        r
    }
}

/// The element types a gradient is reduced in: f32 (training) and f64 (the checks).
pub trait Reducible: ria_kernels::Float {
    fn all_reduce(dist: &dyn Collective, buf: &mut [Self]) -> Result<()>;
}

impl Reducible for f32 {
    fn all_reduce(dist: &dyn Collective, buf: &mut [f32]) -> Result<()> {
        dist.all_reduce_f32(buf)
    }
}

impl Reducible for f64 {
    fn all_reduce(dist: &dyn Collective, buf: &mut [f64]) -> Result<()> {
        dist.all_reduce_f64(buf)
    }
}

/// Sums the trainable parameters' gradients over the ranks (one all-reduce of one flat
/// buffer, in store order), together with `extra` values (a step's loss, flags); returns
/// the summed `extra`. One process: nothing moves.
pub fn reduce_gradients<T: Reducible>(dist: &dyn Collective, store: &mut ParamStore<T>, extra: &[T]) -> Result<Vec<T>> {
    if dist.size() == 1 {
        return Ok(extra.to_vec());
    }
    let trainable = |e: &crate::params::Entry<T>| e.kind == EntryKind::Parameter && e.requires_grad;
    let len: usize =
        store.entries().iter().filter(|e| trainable(e)).filter_map(|e| e.grad.as_ref()).map(|g| g.data.len()).sum();
    let mut buf = Vec::with_capacity(len + extra.len());
    for g in store.entries().iter().filter(|e| trainable(e)).filter_map(|e| e.grad.as_ref()) {
        buf.extend_from_slice(&g.data);
    }
    buf.extend_from_slice(extra);
    T::all_reduce(dist, &mut buf)?;
    let mut at = 0;
    for g in store.entries_mut().iter_mut().filter(|e| trainable(e)).filter_map(|e| e.grad.as_mut()) {
        let n = g.data.len();
        g.data.copy_from_slice(&buf[at..at + n]);
        at += n;
    }
    Ok(buf[at..].to_vec())
}

/// Sets every rank's parameters (`buffers`: and the buffers, the running statistics) to
/// rank 0's: at the start of a run, on resume, and after each step with per-rank
/// batch-norm statistics (as PyTorch's DistributedDataParallel broadcasts buffers).
pub fn broadcast_store(dist: &dyn Collective, store: &mut ParamStore<f32>, params: bool, buffers: bool) -> Result<()> {
    if dist.size() == 1 {
        return Ok(());
    }
    let wanted = |kind: EntryKind| match kind {
        EntryKind::Parameter => params,
        EntryKind::Buffer => buffers,
    };
    let mut buf: Vec<f32> = Vec::new();
    for e in store.entries().iter().filter(|e| wanted(e.kind)) {
        buf.extend_from_slice(&e.value.data);
    }
    dist.broadcast_f32(&mut buf, 0)?;
    let mut at = 0;
    for e in store.entries_mut().iter_mut().filter(|e| wanted(e.kind)) {
        let n = e.value.data.len();
        e.value.data.copy_from_slice(&buf[at..at + n]);
        at += n;
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn shares_cover_the_batch_in_order() {
        for len in 0..20 {
            for size in 1..6 {
                let mut next = 0;
                for r in 0..size {
                    let s = share(len, r, size);
                    assert_eq!(s.start, next);
                    next = s.end;
                    assert!(s.len() <= len.div_ceil(size) && s.len() >= len / size);
                }
                assert_eq!(next, len);
                assert!(len == 0 || !share(len, 0, size).is_empty());
            }
        }
    }

    #[test]
    fn fingerprints_differ() {
        assert_ne!(fingerprint(b"abc"), fingerprint(b"abd"));
        assert_eq!(fingerprint(b""), 0xcbf2_9ce4_8422_2325);
    }
}
