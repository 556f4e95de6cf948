//! Layers: each owns the ids of its parameters in the store (registered under
//! PyTorch's names when it is built) and a `forward` onto the tape.
//!
//! Initialization follows PyTorch's defaults for each layer type; models may
//! re-initialize (torchvision's ResNet and MobileNetV2 do).

pub mod blocks;
pub mod init;
pub mod layers;

pub use blocks::{Bottleneck, InvertedResidual};
pub use layers::{BatchNorm2d, Conv2d, Embedding, Linear, LstmCell};
