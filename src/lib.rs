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
