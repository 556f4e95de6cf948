//! The paper's model: an image encoder and the reason decoder.

pub mod decoder;

pub use decoder::{Decoder, DecoderConfig, DecoderStep};
