//! The two residual blocks the encoders are built from, named as torchvision names them.

use crate::nn::layers::{BatchNorm2d, Conv2d};
use crate::ops::batchnorm::BatchNormState;
use crate::ops::Conv2dConfig;
use crate::params::ParamStore;
use crate::rng::Rng;
use crate::tape::{Tape, Var};
use ria_kernels::activation::Activation;
use ria_kernels::Float;

/// torchvision's ResNet `Bottleneck` (v1.5: the stride sits in the 3×3 conv2):
///   out = relu(bn3(conv3(relu(bn2(conv2(relu(bn1(conv1(x)))))))) + identity)
/// where identity is x, or `downsample` (1×1 conv with the stride, then bn) when the
/// shape changes. Output channels: planes · 4.
#[derive(Clone, Debug)]
pub struct Bottleneck {
    pub name: String,
    pub conv1: Conv2d,
    pub bn1: BatchNorm2d,
    pub conv2: Conv2d,
    pub bn2: BatchNorm2d,
    pub conv3: Conv2d,
    pub bn3: BatchNorm2d,
    pub downsample: Option<(Conv2d, BatchNorm2d)>,
}

impl Bottleneck {
    pub const EXPANSION: usize = 4;

    /// `name` is the block's path, e.g. `encoder.layer1.0`; `width` the 3×3 conv's channels
    /// (planes · base_width/64 · groups in torchvision; planes for ResNet50).
    pub fn new<T: Float>(
        store: &mut ParamStore<T>,
        name: &str,
        in_channels: usize,
        planes: usize,
        stride: usize,
        rng: &mut Rng,
    ) -> Self {
        Self::dilated(store, name, in_channels, planes, stride, 1, rng)
    }

    /// A block whose 3×3 conv2 has this dilation (and padding): torchvision's
    /// `replace_stride_with_dilation`, which trades a stage's stride for dilation.
    pub fn dilated<T: Float>(
        store: &mut ParamStore<T>,
        name: &str,
        in_channels: usize,
        planes: usize,
        stride: usize,
        dilation: usize,
        rng: &mut Rng,
    ) -> Self {
        let width = planes;
        let out = planes * Self::EXPANSION;
        let conv1 =
            Conv2d::new(store, &format!("{name}.conv1"), in_channels, width, 1, Conv2dConfig::new(1, 0), false, rng);
        let bn1 = BatchNorm2d::new(store, &format!("{name}.bn1"), width);
        let conv2_cfg = Conv2dConfig::new(stride, dilation).dilation(dilation);
        let conv2 = Conv2d::new(store, &format!("{name}.conv2"), width, width, 3, conv2_cfg, false, rng);
        let bn2 = BatchNorm2d::new(store, &format!("{name}.bn2"), width);
        let conv3 = Conv2d::new(store, &format!("{name}.conv3"), width, out, 1, Conv2dConfig::new(1, 0), false, rng);
        let bn3 = BatchNorm2d::new(store, &format!("{name}.bn3"), out);
        let downsample = (stride != 1 || in_channels != out).then(|| {
            let conv = Conv2d::new(
                store,
                &format!("{name}.downsample.0"),
                in_channels,
                out,
                1,
                Conv2dConfig::new(stride, 0),
                false,
                rng,
            );
            (conv, BatchNorm2d::new(store, &format!("{name}.downsample.1"), out))
        });
        Bottleneck { name: name.to_string(), conv1, bn1, conv2, bn2, conv3, bn3, downsample }
    }

    pub fn forward<T: Float>(&self, tape: &mut Tape<'_, T>, x: Var, training: bool) -> Var {
        if BatchNorm2d::fuses_after_conv(tape, training) {
            return self.forward_fused(tape, x);
        }
        let mut y = x;
        for (conv, bn, relu) in
            [(&self.conv1, &self.bn1, true), (&self.conv2, &self.bn2, true), (&self.conv3, &self.bn3, false)]
        {
            let c = conv.forward(tape, y);
            if y != x {
                tape.release(y);
            }
            let act = if relu { Activation::Relu } else { Activation::Identity };
            y = bn.forward_act(tape, c, training, act);
            tape.release(c);
        }
        let identity = match &self.downsample {
            Some((conv, bn)) => {
                let c = conv.forward(tape, x);
                let d = bn.forward_act(tape, c, training, Activation::Identity);
                tape.release(c);
                d
            }
            None => x,
        };
        let out = tape.add_relu_consuming(y, identity);
        if identity != x {
            tape.release(identity);
        }
        tape.tag(out, || self.name.clone());
        out
    }

    /// `forward` on an inference tape: each convolution with its batch norm and ReLU as
    /// one op, conv3's with the residual sum and its ReLU too (the identity first).
    fn forward_fused<T: Float>(&self, tape: &mut Tape<'_, T>, x: Var) -> Var {
        let identity = match &self.downsample {
            Some((conv, bn)) => bn.after_conv(tape, conv, x, false, Activation::Identity),
            None => x,
        };
        let a = self.bn1.after_conv(tape, &self.conv1, x, false, Activation::Relu);
        let b = self.bn2.after_conv(tape, &self.conv2, a, false, Activation::Relu);
        tape.release(a);
        let out = self.bn3.after_conv_fused(tape, &self.conv3, b, Activation::Identity, Some((identity, true)));
        tape.release(b);
        if identity != x {
            tape.release(identity);
        }
        out
    }
}

/// A convolution, its batchnorm and optionally ReLU6: torchvision's `Conv2dNormActivation`
/// inside MobileNetV2 (`{name}.0` conv, `{name}.1` bn).
#[derive(Clone, Debug)]
pub struct ConvBnAct {
    /// The `Conv2dNormActivation` path when conv and bn are its `.0` and `.1`.
    pub name: Option<String>,
    pub conv: Conv2d,
    pub bn: BatchNorm2d,
    pub relu6: bool,
}

impl ConvBnAct {
    #[allow(clippy::too_many_arguments)]
    pub fn new<T: Float>(
        store: &mut ParamStore<T>,
        conv_name: &str,
        bn_name: &str,
        in_c: usize,
        out_c: usize,
        kernel: usize,
        cfg: Conv2dConfig,
        relu6: bool,
        rng: &mut Rng,
    ) -> Self {
        let conv = Conv2d::new(store, conv_name, in_c, out_c, kernel, cfg, false, rng);
        let bn = BatchNorm2d::new(store, bn_name, out_c);
        let name = match (conv_name.strip_suffix(".0"), bn_name.strip_suffix(".1")) {
            (Some(a), Some(b)) if a == b => Some(a.to_string()),
            _ => None,
        };
        ConvBnAct { name, conv, bn, relu6 }
    }
    pub fn forward<T: Float>(&self, tape: &mut Tape<'_, T>, x: Var, training: bool) -> Var {
        let out = self.bn.after_conv(tape, &self.conv, x, training, self.act());
        if self.relu6 {
            if let Some(name) = &self.name {
                tape.tag(out, || format!("{name}.2"));
            }
        }
        if let Some(name) = &self.name {
            tape.tag(out, || name.clone());
        }
        out
    }
    /// The convolution's weight and config, the batch norm's weight, bias and state, and
    /// the activation: what a fused inference op takes (`Tape::expand_depthwise_bn_eval`).
    #[allow(clippy::type_complexity)]
    fn parts<'a, T: Float>(
        &'a self,
        tape: &mut Tape<'_, T>,
    ) -> (Var, Conv2dConfig, (Var, Var, &'a BatchNormState), Activation) {
        let (w, bn) = self.bn.fused_with(tape, &self.conv);
        (w, self.conv.cfg, bn, self.act())
    }
    fn act(&self) -> Activation {
        if self.relu6 {
            Activation::Relu6
        } else {
            Activation::Identity
        }
    }
}

/// torchvision's MobileNetV2 `InvertedResidual`: an optional 1×1 expansion to
/// in·expand_ratio channels (ReLU6), a 3×3 depthwise conv with the stride (ReLU6), and a
/// linear 1×1 projection; x is added back when stride is 1 and the channels agree.
/// Names: with expansion `conv.0.{0,1}`, `conv.1.{0,1}`, `conv.2`, `conv.3`; without,
/// `conv.0.{0,1}`, `conv.1`, `conv.2`.
#[derive(Clone, Debug)]
pub struct InvertedResidual {
    pub name: String,
    pub expand: Option<ConvBnAct>,
    pub depthwise: ConvBnAct,
    pub project: ConvBnAct,
    pub use_residual: bool,
}

impl InvertedResidual {
    pub fn new<T: Float>(
        store: &mut ParamStore<T>,
        name: &str,
        in_c: usize,
        out_c: usize,
        stride: usize,
        expand_ratio: usize,
        rng: &mut Rng,
    ) -> Self {
        Self::dilated(store, name, in_c, out_c, stride, expand_ratio, 1, rng)
    }

    /// A block whose 3×3 depthwise conv has this dilation (and padding), for an encoder
    /// whose last stages trade their stride for dilation (see `MobileNetV2Config`).
    #[allow(clippy::too_many_arguments)]
    pub fn dilated<T: Float>(
        store: &mut ParamStore<T>,
        name: &str,
        in_c: usize,
        out_c: usize,
        stride: usize,
        expand_ratio: usize,
        dilation: usize,
        rng: &mut Rng,
    ) -> Self {
        let hidden = in_c * expand_ratio;
        let mut index = 0;
        let mut next = || {
            index += 1;
            format!("{name}.conv.{}", index - 1)
        };
        let expand = (expand_ratio != 1).then(|| {
            let n = next();
            ConvBnAct::new(
                store,
                &format!("{n}.0"),
                &format!("{n}.1"),
                in_c,
                hidden,
                1,
                Conv2dConfig::new(1, 0),
                true,
                rng,
            )
        });
        let n = next();
        let dw_cfg = Conv2dConfig::new(stride, dilation).dilation(dilation).groups(hidden);
        let depthwise =
            ConvBnAct::new(store, &format!("{n}.0"), &format!("{n}.1"), hidden, hidden, 3, dw_cfg, true, rng);
        let (conv_name, bn_name) = (next(), next());
        let project =
            ConvBnAct::new(store, &conv_name, &bn_name, hidden, out_c, 1, Conv2dConfig::new(1, 0), false, rng);
        InvertedResidual {
            name: name.to_string(),
            expand,
            depthwise,
            project,
            use_residual: stride == 1 && in_c == out_c,
        }
    }

    pub fn forward<T: Float>(&self, tape: &mut Tape<'_, T>, x: Var, training: bool) -> Var {
        let mut y = x;
        if let (Some(expand), true) = (&self.expand, BatchNorm2d::fuses_after_conv(tape, training)) {
            // On an inference tape the expansion and the depthwise layer as one op.
            let (e, d) = (expand.parts(tape), self.depthwise.parts(tape));
            y = tape.expand_depthwise_bn_eval(x, e, d).unwrap_or(x);
        }
        if y == x {
            for layer in self.expand.iter().chain([&self.depthwise]) {
                let next = layer.forward(tape, y, training);
                if y != x {
                    tape.release(y);
                }
                y = next;
            }
        }
        if self.use_residual && BatchNorm2d::fuses_after_conv(tape, training) {
            // On an inference tape the projection, its batch norm and the sum as one op.
            let (conv, bn) = (&self.project.conv, &self.project.bn);
            let out = bn.after_conv_fused(tape, conv, y, Activation::Identity, Some((x, false)));
            tape.release(y);
            return out;
        }
        let next = self.project.forward(tape, y, training);
        if y != x {
            tape.release(y);
        }
        y = next;
        let out = if self.use_residual {
            let sum = tape.add(x, y);
            tape.release(y);
            sum
        } else {
            y
        };
        tape.tag(out, || self.name.clone());
        out
    }
}
