//! Data: images as the model sees them.

pub mod image;
