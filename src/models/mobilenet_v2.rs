//! MobileNetV2 as torchvision builds it (`torchvision.models.mobilenet_v2`), its
//! `features` only (no classifier):
//!   features.0: 3×3/2 conv to 32·w channels, BN, ReLU6
//!   features.1 … 17: inverted residual blocks, table (t, c, n, s) =
//!     [1,16,1,1] [6,24,2,2] [6,32,3,2] [6,64,4,2] [6,96,3,1] [6,160,3,2] [6,320,1,1]
//!   features.18: 1×1 conv to 1280·max(1, w) channels, BN, ReLU6
//! Channel counts use torchvision's `_make_divisible(c · width, 8)`. Output: a feature
//! map [N, 1280, H/32, W/32] at width 1.0. `max_repeats` caps n per stage for small models.
//!
//! Output stride 16 applies torchvision's `replace_stride_with_dilation` rule for ResNet
//! to MobileNetV2 (torchvision has no such option here; DeepLabV3+'s MobileNetV2 does the
//! same): the last stride-2 stage (c = 160, `features.14` at full depth) runs with stride
//! 1, its first block's depthwise conv keeps dilation 1, and every later depthwise conv
//! (the rest of that stage and the 320 stage) has dilation 2 and padding 2. The weights
//! are unchanged, so torchvision's stay valid; the map is [N, 1280, H/16, W/16].

use crate::nn::blocks::ConvBnAct;
use crate::nn::InvertedResidual;
use crate::ops::Conv2dConfig;
use crate::params::ParamStore;
use crate::rng::Rng;
use crate::tape::{Tape, Var};
use ria_kernels::Float;

/// (expand ratio t, output channels c, repeats n, first stride s)
pub const INVERTED_RESIDUAL_SETTING: [(usize, usize, usize, usize); 7] =
    [(1, 16, 1, 1), (6, 24, 2, 2), (6, 32, 3, 2), (6, 64, 4, 2), (6, 96, 3, 1), (6, 160, 3, 2), (6, 320, 1, 1)];

#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct MobileNetV2Config {
    pub width: f64,
    /// At most this many blocks per stage (None: the table's n).
    pub max_repeats: Option<usize>,
    /// 32 (torchvision's MobileNetV2) or 16 (the last stride-2 stage dilated); checkpoints
    /// written before the option have none and mean 32.
    #[serde(default = "super::resnet::default_output_stride")]
    pub output_stride: usize,
}

impl MobileNetV2Config {
    pub const STANDARD: MobileNetV2Config = MobileNetV2Config { width: 1.0, max_repeats: None, output_stride: 32 };

    pub fn feature_dim(&self) -> usize {
        make_divisible(1280.0 * self.width.max(1.0), 8)
    }
}

/// torchvision's `_make_divisible`: the nearest multiple of `divisor` (at least
/// `divisor`), rounded up once more if rounding lost over 10 %.
pub fn make_divisible(v: f64, divisor: usize) -> usize {
    let d = divisor as f64;
    let mut new_v = (divisor as i64).max(((v + d / 2.0) as i64) / divisor as i64 * divisor as i64) as usize;
    if (new_v as f64) < 0.9 * v {
        new_v += divisor;
    }
    new_v
}

#[derive(Clone, Debug)]
pub struct MobileNetV2 {
    pub cfg: MobileNetV2Config,
    pub prefix: String,
    pub stem: ConvBnAct,
    pub blocks: Vec<InvertedResidual>,
    pub last: ConvBnAct,
}

impl MobileNetV2 {
    pub fn new<T: Float>(store: &mut ParamStore<T>, prefix: &str, cfg: MobileNetV2Config, rng: &mut Rng) -> Self {
        let first = store.len();
        let mut in_c = make_divisible(32.0 * cfg.width, 8);
        let f = |i: usize, part: usize| format!("{prefix}.features.{i}.{part}");
        let stem = ConvBnAct::new(store, &f(0, 0), &f(0, 1), 3, in_c, 3, Conv2dConfig::new(2, 1), true, rng);
        let mut blocks = Vec::new();
        // The stride so far, and the dilation the blocks after a dilated stage's first run with.
        let (mut current_stride, mut dilation) = (2, 1);
        for &(t, c, n, s) in &INVERTED_RESIDUAL_SETTING {
            let out_c = make_divisible(c as f64 * cfg.width, 8);
            let previous_dilation = dilation;
            let stride = if s > 1 && current_stride == cfg.output_stride {
                dilation *= s;
                1
            } else {
                current_stride *= s;
                s
            };
            for i in 0..cfg.max_repeats.map_or(n, |m| n.min(m)) {
                let name = format!("{prefix}.features.{}", blocks.len() + 1);
                let (stride, dilation) = if i == 0 { (stride, previous_dilation) } else { (1, dilation) };
                blocks.push(InvertedResidual::dilated(store, &name, in_c, out_c, stride, t, dilation, rng));
                in_c = out_c;
            }
        }
        let index = blocks.len() + 1;
        let last = ConvBnAct::new(
            store,
            &f(index, 0),
            &f(index, 1),
            in_c,
            cfg.feature_dim(),
            1,
            Conv2dConfig::new(1, 0),
            true,
            rng,
        );
        super::resnet::reinit_convs(store, first, rng);
        MobileNetV2 { cfg, prefix: prefix.to_string(), stem, blocks, last }
    }

    /// images: [N, 3, H, W] → features [N, f, H/s, W/s], s the output stride
    pub fn forward<T: Float>(&self, tape: &mut Tape<'_, T>, images: Var, training: bool) -> Var {
        // Each part tags its own output with its torchvision path (`features.0`, …).
        let mut x = self.stem.forward(tape, images, training);
        for block in &self.blocks {
            let y = block.forward(tape, x, training);
            tape.release(x);
            x = y;
        }
        let y = self.last.forward(tape, x, training);
        tape.release(x);
        y
    }
}
