//! The paper's model: an image encoder (ResNet50 or MobileNetV2, torchvision-exact)
//! and the reason decoder.

pub mod decode;
pub mod decoder;
pub mod encoder;
pub mod mobilenet_v2;
pub mod resnet;
pub mod ria;
pub mod seeded;
pub mod summary;

pub use decoder::{Attend, Decoder, DecoderConfig, DecoderStep, DecoderWeights, InitState};
pub use encoder::{Encoder, EncoderConfig};
pub use mobilenet_v2::{MobileNetV2, MobileNetV2Config};
pub use resnet::{ResNet, ResNetConfig};
pub use ria::{ModelConfig, RiaModel};
