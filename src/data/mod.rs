//! Data: images as the model sees them.

pub mod bddoia;
pub mod checks;
pub mod image;
pub mod loader;
pub mod masks;
pub mod reasons;
pub mod synthetic;
