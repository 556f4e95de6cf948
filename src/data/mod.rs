//! Data: images as the model sees them.

pub mod bddoia;
pub mod image;
pub mod loader;
pub mod reasons;
pub mod synthetic;
