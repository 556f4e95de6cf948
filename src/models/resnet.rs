//! ResNet as torchvision builds it (`torchvision.models.resnet50`, v1.5: the stride sits
//! in the bottleneck's 3×3 conv2), without its classifier (`avgpool`, `fc`):
//!   conv1 7×7/2 → bn1 → relu → maxpool 3×3/2 → layer1 … layer4 (Bottleneck × [3, 4, 6, 3])
//! Output: a feature map [N, 2048, H/32, W/32]. Depth (blocks per stage) and width
//! (the stem's channels, 64 in ResNet50) are configurable for small models; the code
//! path is the same.
//!
//! Output stride 16 is torchvision's `replace_stride_with_dilation=[False, False, True]`
//! (as DeepLab uses it): layer4 keeps layer3's resolution; its first block runs with
//! stride 1 and dilation 1 (the downsample 1×1 with stride 1), the others with dilation
//! 2 (padding 2) in their 3×3 conv. The weights are the same tensors, so torchvision's
//! pretrained weights stay valid; the map is [N, 2048, H/16, W/16].

use crate::nn::init::kaiming_normal_fan_out;
use crate::nn::{BatchNorm2d, Bottleneck, Conv2d};
use crate::ops::Conv2dConfig;
use crate::params::ParamStore;
use crate::rng::Rng;
use crate::tape::{Tape, Var};
use ria_kernels::activation::Activation;
use ria_kernels::Float;

/// What an encoder configuration without an `output_stride` (written before the option)
/// means: torchvision's 32, for ResNet and MobileNetV2 alike.
pub fn default_output_stride() -> usize {
    32
}

#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct ResNetConfig {
    /// Bottleneck blocks in layer1 … layer4.
    pub layers: [usize; 4],
    /// Channels of the stem; stage i has planes = width · 2^i.
    pub width: usize,
    /// 32 (torchvision's ResNet50) or 16 (layer4 dilated); checkpoints written before the
    /// option have none and mean 32.
    #[serde(default = "default_output_stride")]
    pub output_stride: usize,
}

impl ResNetConfig {
    pub const RESNET50: ResNetConfig = ResNetConfig { layers: [3, 4, 6, 3], width: 64, output_stride: 32 };

    /// Channels of the output feature map: width · 8 · 4.
    pub fn feature_dim(&self) -> usize {
        self.width * 8 * Bottleneck::EXPANSION
    }
}

#[derive(Clone, Debug)]
pub struct ResNet {
    pub cfg: ResNetConfig,
    pub prefix: String,
    pub conv1: Conv2d,
    pub bn1: BatchNorm2d,
    /// layer1 … layer4
    pub stages: Vec<Vec<Bottleneck>>,
}

impl ResNet {
    /// Registers every parameter under `{prefix}.` with torchvision's names and
    /// initializes as torchvision does (kaiming_normal fan_out for convolutions,
    /// γ = 1 and β = 0 for batchnorm).
    pub fn new<T: Float>(store: &mut ParamStore<T>, prefix: &str, cfg: ResNetConfig, rng: &mut Rng) -> Self {
        let first = store.len();
        let w = cfg.width;
        let conv1 = Conv2d::new(store, &format!("{prefix}.conv1"), 3, w, 7, Conv2dConfig::new(2, 3), false, rng);
        let bn1 = BatchNorm2d::new(store, &format!("{prefix}.bn1"), w);
        let mut in_c = w;
        let mut stages = Vec::new();
        for (i, &blocks) in cfg.layers.iter().enumerate() {
            let planes = w << i;
            // torchvision's _make_layer: a dilated stage's first block keeps the dilation
            // before it, the others take the stride's place as dilation.
            let dilate = i == 3 && cfg.output_stride == 16;
            let stride = if i == 0 || dilate { 1 } else { 2 };
            let stage = (0..blocks)
                .map(|b| {
                    let block = Bottleneck::dilated(
                        store,
                        &format!("{prefix}.layer{}.{b}", i + 1),
                        in_c,
                        planes,
                        if b == 0 { stride } else { 1 },
                        if dilate && b > 0 { 2 } else { 1 },
                        rng,
                    );
                    in_c = planes * Bottleneck::EXPANSION;
                    block
                })
                .collect();
            stages.push(stage);
        }
        reinit_convs(store, first, rng);
        ResNet { cfg, prefix: prefix.to_string(), conv1, bn1, stages }
    }

    /// images: [N, 3, H, W] → features [N, f, H/s, W/s], s the output stride
    pub fn forward<T: Float>(&self, tape: &mut Tape<'_, T>, images: Var, training: bool) -> Var {
        let r = self.bn1.after_conv(tape, &self.conv1, images, training, Activation::Relu);
        tape.tag(r, || format!("{}.relu", self.prefix));
        let mut x = tape.maxpool2d(r, 3, 2, 1);
        tape.release(r);
        tape.tag(x, || format!("{}.maxpool", self.prefix));
        for (i, stage) in self.stages.iter().enumerate() {
            for block in stage {
                let y = block.forward(tape, x, training);
                tape.release(x);
                x = y;
            }
            tape.tag(x, || format!("{}.layer{}", self.prefix, i + 1));
        }
        x
    }
}

/// torchvision's init for every convolution registered since entry `first`:
/// N(0, 2 / fan_out), fan_out = C_out · kH · kW.
pub(crate) fn reinit_convs<T: Float>(store: &mut ParamStore<T>, first: usize, rng: &mut Rng) {
    for e in &mut store.entries_mut()[first..] {
        if e.name.ends_with(".weight") && e.value.shape.rank() == 4 {
            let d = e.value.shape.dims();
            let fan_out = d[0] * d[2] * d[3];
            e.value = kaiming_normal_fan_out(e.value.shape.clone(), fan_out, rng);
        }
    }
}
