//! The image feature encoder: a CNN backbone without its classifier, whose feature map
//! [N, f, h, w] becomes s = h·w region features X: [N, s, f].

use super::mobilenet_v2::{MobileNetV2, MobileNetV2Config};
use super::resnet::{ResNet, ResNetConfig};
use crate::error::{Error, Result};
use crate::params::ParamStore;
use crate::rng::Rng;
use crate::tape::{Tape, Var};
use ria_kernels::Float;

#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(tag = "arch")]
pub enum EncoderConfig {
    #[serde(rename = "resnet50")]
    ResNet(ResNetConfig),
    #[serde(rename = "mobilenet_v2")]
    MobileNetV2(MobileNetV2Config),
}

impl EncoderConfig {
    /// The encoder configuration an `--arch` (and optional `--width`, `--depth`) names.
    pub fn from_arch(arch: &str, width: Option<f64>, depth: Option<usize>) -> Result<EncoderConfig> {
        Self::from_arch_with_stride(arch, width, depth, 32)
    }

    /// [`EncoderConfig::from_arch`] with an output stride of 32 (the backbones as
    /// torchvision builds them) or 16 (the last stage dilated, see resnet.rs and
    /// mobilenet_v2.rs).
    pub fn from_arch_with_stride(
        arch: &str,
        width: Option<f64>,
        depth: Option<usize>,
        output_stride: usize,
    ) -> Result<EncoderConfig> {
        if output_stride != 32 && output_stride != 16 {
            return Err(Error::new(format!("--feature-stride {output_stride}: expected 32 or 16")));
        }
        match arch {
            "resnet50" => {
                let w = width.unwrap_or(64.0);
                if w < 1.0 || w.fract() != 0.0 {
                    return Err(Error::new(format!(
                        "--width {w}: ResNet's width is the stem's channel count, a whole number ≥ 1 (64 in ResNet50)"
                    )));
                }
                let layers = match depth {
                    None => ResNetConfig::RESNET50.layers,
                    Some(0) => return Err(Error::new("--depth must be at least 1")),
                    Some(d) => ResNetConfig::RESNET50.layers.map(|n| n.min(d)),
                };
                Ok(EncoderConfig::ResNet(ResNetConfig { layers, width: w as usize, output_stride }))
            }
            "mobilenet_v2" => {
                let w = width.unwrap_or(1.0);
                if !(w > 0.0 && w <= 4.0) {
                    return Err(Error::new(format!("--width {w}: MobileNetV2's width multiplier must be in (0, 4]")));
                }
                if depth == Some(0) {
                    return Err(Error::new("--depth must be at least 1"));
                }
                Ok(EncoderConfig::MobileNetV2(MobileNetV2Config { width: w, max_repeats: depth, output_stride }))
            }
            other => Err(Error::new(format!("unknown architecture {other:?}: expected resnet50 or mobilenet_v2"))),
        }
    }

    pub fn feature_dim(&self) -> usize {
        match self {
            EncoderConfig::ResNet(c) => c.feature_dim(),
            EncoderConfig::MobileNetV2(c) => c.feature_dim(),
        }
    }
    /// The output stride: 32 as torchvision builds both backbones, or 16 with the last
    /// stage dilated.
    pub fn stride(&self) -> usize {
        match self {
            EncoderConfig::ResNet(c) => c.output_stride,
            EncoderConfig::MobileNetV2(c) => c.output_stride,
        }
    }
    /// Feature map size for an input of h × w (each stride-2 layer maps n to ⌊(n−1)/2⌋+1).
    pub fn feature_size(&self, h: usize, w: usize) -> (usize, usize) {
        let halve = |n: usize| (n - 1) / 2 + 1;
        let (mut fh, mut fw) = (h, w);
        for _ in 0..self.stride().trailing_zeros() {
            fh = halve(fh);
            fw = halve(fw);
        }
        (fh, fw)
    }
}

#[derive(Clone, Debug)]
pub enum Encoder {
    ResNet(Box<ResNet>),
    MobileNetV2(Box<MobileNetV2>),
}

impl Encoder {
    pub fn new<T: Float>(store: &mut ParamStore<T>, prefix: &str, cfg: EncoderConfig, rng: &mut Rng) -> Self {
        match cfg {
            EncoderConfig::ResNet(c) => Encoder::ResNet(Box::new(ResNet::new(store, prefix, c, rng))),
            EncoderConfig::MobileNetV2(c) => Encoder::MobileNetV2(Box::new(MobileNetV2::new(store, prefix, c, rng))),
        }
    }

    pub fn config(&self) -> EncoderConfig {
        match self {
            Encoder::ResNet(r) => EncoderConfig::ResNet(r.cfg),
            Encoder::MobileNetV2(m) => EncoderConfig::MobileNetV2(m.cfg),
        }
    }

    /// images: [N, 3, H, W] (normalized) → feature map [N, f, h, w]. `training` selects
    /// batchnorm's mode: a frozen encoder runs in eval mode.
    pub fn feature_map<T: Float>(&self, tape: &mut Tape<'_, T>, images: Var, training: bool) -> Var {
        match self {
            Encoder::ResNet(r) => r.forward(tape, images, training),
            Encoder::MobileNetV2(m) => m.forward(tape, images, training),
        }
    }

    /// images → the region features X: [N, S = h·w, f], one row per cell of the map in
    /// row-major order. (The decoder's *regions* are these projected: [N, S, d].)
    pub fn features<T: Float>(&self, tape: &mut Tape<'_, T>, images: Var, training: bool) -> Var {
        let map = self.feature_map(tape, images, training);
        let s = tape.shape(map).clone();
        let flat = tape.reshape(map, [s.dim(0), s.dim(1), s.dim(2) * s.dim(3)]);
        tape.release(map);
        let x = tape.transpose(flat);
        tape.release(flat);
        tape.tag(x, || "encoder.features".into());
        x
    }
}
