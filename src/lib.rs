//! `ria`: Reason-Induced Attention, an explainable driving model on a from-scratch
//! CPU deep-learning engine.
//!
//! Layers, bottom up (arrows point one way): `ria-kernels` (the math) → [`tensor`],
//! [`tape`], [`ops`], [`params`] (autodiff) → [`nn`] (layers and blocks) → [`optim`] →
//! [`gradcheck`] → the `ria` binary.

// The docs write math as it is read: shapes [B, S, d], elements x[i], E[x²]. Rustdoc
// would take every such bracket for a link; links here are written as [`path`] and
// checked by reading, not by this lint.
#![allow(rustdoc::broken_intra_doc_links)]

pub mod attribution;
pub mod audit;
pub mod cli;
pub mod data;
pub mod describe;
pub mod dist;
pub mod draw;
pub mod error;
pub mod eval;
pub mod explain;
pub mod familiarity;
pub mod gradcheck;
pub mod inspect;
pub mod io;
pub mod models;
pub mod nn;
pub mod ops;
pub mod optim;
pub mod params;
pub mod parse;
pub mod pool;
pub mod precision;
pub mod progress;
pub mod reproduce;
pub mod rng;
pub mod stability;
pub mod tape;
pub mod tensor;
pub mod train;
pub mod weights;

pub use ria_kernels::{Float, Par};

// The integration tests (tests/it/main.rs says why they live in this crate's test
// harness), by the paths a user's crate would name.
#[cfg(test)]
extern crate self as ria;
#[cfg(test)]
#[path = "../tests/it/main.rs"]
mod integration;

/// Runs `f` on a thread of rayon's global pool. Every kernel's parallel loop then
/// starts from inside the pool, where rayon splits work by stealing; called from
/// outside, each loop is handed to the pool and the caller sleeps until it is done,
/// and for the decoder's many small ops those hand-overs cost more than the ops
/// (measured: docs/performance.md).
pub fn run_in_pool<R: Send>(f: impl FnOnce() -> R + Send) -> R {
    rayon::scope(|_| f())
}

/// The tape allocates a fresh buffer for every value; glibc would hand buffers over
/// 128 KiB back to the kernel at once and fault them in again on the next step (measured:
/// half the training time spent in the kernel). Programs that train call this first to
/// keep freed memory in the process instead. glibc serves any block over 32 MiB (its
/// highest mmap threshold) with its own mmap whatever the threshold, and ResNet50's
/// activations at batch 10 are 37 MiB each: unmapping them cost page clearing, faults
/// and TLB shoot-downs on every step (a third of a ResNet50 training step), so mmap is
/// turned off altogether and every block comes from the heap, which is kept.
///
/// That holds for the main arena only. A thread of rayon's pool (where commands run,
/// `run_in_pool`) allocates from an arena of its own, whose heaps are at most 64 MiB:
/// glibc serves any larger block there with mmap even with M_MMAP_MAX at 0, and unmaps it
/// on free. Batch 32's activations are 90–180 MiB, so a training step at batch 32
/// spent more time in the kernel than in ria, and cost more than its share of work
/// against batch 10; hence one arena for all threads (M_ARENA_MAX 1; measured:
/// docs/performance.md, "The measurements behind the code"). The heap is never trimmed
/// (M_TRIM_THRESHOLD −1): a training process keeps its peak, as it would reach it again.
pub fn tune_allocator() {
    #[cfg(all(target_os = "linux", target_env = "gnu"))]
    // SAFETY: mallopt only changes allocator settings.
    unsafe {
        libc::mallopt(libc::M_ARENA_MAX, 1);
        libc::mallopt(libc::M_MMAP_MAX, 0);
        libc::mallopt(libc::M_TRIM_THRESHOLD, -1);
        libc::mallopt(libc::M_TOP_PAD, 64 << 20);
    }
}
