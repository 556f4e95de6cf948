//! `ria`: Reason-Induced Attention, an explainable driving model on a from-scratch
//! CPU deep-learning engine.
//!
//! Layers, bottom up (arrows point one way): `ria-kernels` (the math) → [`tensor`],
//! [`tape`], [`ops`], [`params`] (autodiff) → [`nn`] (layers and blocks) → [`optim`] →
//! [`gradcheck`] → the `ria` binary.

pub mod cli;
pub mod data;
pub mod error;
pub mod eval;
pub mod explain;
pub mod gradcheck;
pub mod io;
pub mod models;
pub mod nn;
pub mod ops;
pub mod optim;
pub mod params;
pub mod rng;
pub mod tape;
pub mod tensor;
pub mod train;
pub mod weights;

pub use ria_kernels::{Float, Par};

/// The tape allocates a fresh buffer for every value; glibc would hand buffers over
/// 128 KiB back to the kernel at once and fault them in again on the next step (measured:
/// half the training time spent in the kernel). Programs that train call this first to
/// keep freed memory in the process instead.
pub fn tune_allocator() {
    #[cfg(all(target_os = "linux", target_env = "gnu"))]
    // SAFETY: mallopt only changes allocator thresholds.
    unsafe {
        libc::mallopt(libc::M_MMAP_THRESHOLD, 32 << 20);
        libc::mallopt(libc::M_TRIM_THRESHOLD, 1 << 30);
        libc::mallopt(libc::M_TOP_PAD, 64 << 20);
    }
}
