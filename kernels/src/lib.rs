//! `ria-kernels`: the math of `ria`, and nothing else.
//!
//! Every op is a pair of plain functions over slices, `<op>_forward` and
//! `<op>_backward`, in the style of llm.c:
//! - outputs come first, then saved state, then inputs, then a small params struct;
//! - every buffer's shape is written beside it (`// x: [N, C, H, W]`), row-major;
//! - forward OVERWRITES its outputs; backward ACCUMULATES (`+=`) into gradient
//!   buffers, so a caller that wants fresh gradients zeroes them first; the kernels
//!   whose input gradient is a large activation's (convolution, batch norm, ReLU) also
//!   take a [`GradStore`]: `Write` writes every element over whatever the buffer held
//!   (the first gradient to arrive needs no zeroed buffer), `Add` accumulates;
//! - a gradient argument that is `None` is not wanted and not computed;
//! - where a kernel is optimized, a naive reference kernel (`*_naive`) sits beside it
//!   and the tests check one against the other.
//!
//! No I/O and no global state, with one exception: which vector unit the kernels use
//! (`simd::level`) is the CPU's, read once into a static and capped by the environment
//! variable `RIA_SIMD` (baseline, avx2) or, on one thread, by `simd::with_level_cap`
//! (a thread-local the tests use to compare the levels' bits). Every level gives the
//! same bits. Parallel loops write disjoint outputs and every
//! reduction runs in a fixed order, so results are bitwise identical for any
//! number of threads. Inside our own rayon loops faer always runs with `Par::Seq`.

// The docs write math as it is read: shapes [B, S, d], elements x[i], E[x²]. Rustdoc
// would take every such bracket for a link; links here are written as [`path`] and
// checked by reading, not by this lint.
#![allow(rustdoc::broken_intra_doc_links)]
// Kernels take every buffer as its own argument, outputs first, as llm.c does: the
// signature is the documentation of what a kernel reads and writes.
#![allow(clippy::too_many_arguments)]

pub mod activation;
pub mod attention;
pub mod batchnorm;
pub mod concat;
pub mod conv;
pub mod decoder;
pub mod dropout;
pub mod elementwise;
pub mod embedding;
pub mod float;
pub mod frozen;
pub mod layout;
pub mod linear;
pub mod loss;
pub mod lstm;
pub mod matmul;
pub mod optim;
pub mod pool;
pub mod reduce;
pub mod simd;
pub mod softmax;

pub use faer::Par;
pub use float::Float;

/// How a backward kernel stores an input gradient: added to the buffer (`+=`, the
/// contract of every backward), or written over it, every element, whatever the buffer
/// held before (for the first gradient an input receives: the caller need not zero it).
/// From a zeroed buffer both give the same values.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum GradStore {
    Add,
    Write,
}

/// Below this many multiply-adds a GEMM runs sequentially: thread start-up costs more.
pub(crate) const PARALLEL_GEMM_MIN_WORK: usize = 1 << 20;

/// `par`, or `Par::Seq` when `work` multiply-adds are too few to share out.
pub(crate) fn par_for_work(par: Par, work: usize) -> Par {
    if work < PARALLEL_GEMM_MIN_WORK {
        Par::Seq
    } else {
        par
    }
}

/// Runs `a` and `b`, on two threads when `par` allows it and `work` multiply-adds are
/// worth a hand-over. Their outputs must be disjoint; each runs its matrix products with
/// `Par::Seq`, so the bits do not depend on whether they ran side by side.
pub(crate) fn join_for_work<A: FnOnce(Par) + Send, B: FnOnce(Par) + Send>(par: Par, work: usize, a: A, b: B) {
    match par_for_work(par, work) {
        Par::Rayon(n) if n.get() > 1 => {
            rayon::join(|| a(Par::Seq), || b(Par::Seq));
        }
        _ => {
            a(Par::Seq);
            b(Par::Seq);
        }
    }
}

#[cfg(test)]
pub(crate) mod testing;
