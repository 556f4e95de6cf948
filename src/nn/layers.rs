//! The basic layers, named and initialized as PyTorch's `nn` modules.

use crate::nn::init;
use crate::ops::{BatchNormState, Conv2dConfig, LstmCellVars};
use crate::params::{ParamId, ParamStore};
use crate::rng::Rng;
use crate::tape::{Fused, Tape, Var};
use crate::tensor::Tensor;
use ria_kernels::activation::Activation;
use ria_kernels::Float;

/// `nn.Conv2d`: `{name}.weight` [C_out, C_in/groups, k, k], optional `{name}.bias` [C_out].
#[derive(Clone, Debug)]
pub struct Conv2d {
    /// The module path, e.g. `encoder.layer1.0.conv1`.
    pub name: String,
    pub weight: ParamId,
    pub bias: Option<ParamId>,
    pub cfg: Conv2dConfig,
}

impl Conv2d {
    #[allow(clippy::too_many_arguments)]
    pub fn new<T: Float>(
        store: &mut ParamStore<T>,
        name: &str,
        in_channels: usize,
        out_channels: usize,
        kernel: usize,
        cfg: Conv2dConfig,
        bias: bool,
        rng: &mut Rng,
    ) -> Self {
        let fan_in = in_channels / cfg.groups * kernel * kernel;
        let shape = [out_channels, in_channels / cfg.groups, kernel, kernel];
        let weight =
            store.add_parameter_init(&format!("{name}.weight"), shape, |s| init::uniform_fan_in(s, fan_in, rng));
        let bias = bias.then(|| {
            store.add_parameter_init(&format!("{name}.bias"), [out_channels], |s| init::uniform_fan_in(s, fan_in, rng))
        });
        Conv2d { name: name.to_string(), weight, bias, cfg }
    }
    pub fn forward<T: Float>(&self, tape: &mut Tape<'_, T>, x: Var) -> Var {
        let w = tape.param(self.weight);
        let b = self.bias.map(|b| tape.param(b));
        let y = tape.conv2d(x, w, b, self.cfg);
        tape.tag(y, || self.name.clone());
        y
    }
}

/// `nn.BatchNorm2d`: `{name}.weight` (γ, ones), `.bias` (β, zeros), and the buffers
/// `.running_mean` (zeros), `.running_var` (ones), `.num_batches_tracked` (0).
#[derive(Clone, Debug)]
pub struct BatchNorm2d {
    /// The module path, e.g. `encoder.layer1.0.conv1`.
    pub name: String,
    pub weight: ParamId,
    pub bias: ParamId,
    pub state: BatchNormState,
}

impl BatchNorm2d {
    pub fn new<T: Float>(store: &mut ParamStore<T>, name: &str, channels: usize) -> Self {
        let c = [channels];
        let weight = store.add_parameter_init(&format!("{name}.weight"), c, |s| Tensor::full(s, T::ONE));
        let bias = store.add_parameter_init(&format!("{name}.bias"), c, Tensor::zeros);
        let running_mean = store.add_buffer_init(&format!("{name}.running_mean"), c, Tensor::zeros);
        let running_var = store.add_buffer_init(&format!("{name}.running_var"), c, |s| Tensor::full(s, T::ONE));
        let tracked = store.add_buffer_init(&format!("{name}.num_batches_tracked"), [0usize; 0], Tensor::zeros);
        let state =
            BatchNormState { running_mean, running_var, num_batches_tracked: Some(tracked), eps: 1e-5, momentum: 0.1 };
        BatchNorm2d { name: name.to_string(), weight, bias, state }
    }
    /// The batchnorm then `act` (ReLU, ReLU6 or none). In training mode on a tape
    /// without trace or tags (and batch norm not synchronized across ranks), with an
    /// activation, one op (`Tape::batchnorm2d_act`); elsewhere the separate ops, and the
    /// batchnorm's output is tagged as usual. `x` is left alone but there.
    pub fn forward_act<T: Float>(&self, tape: &mut Tape<'_, T>, x: Var, training: bool, act: Activation) -> Var {
        if training && act != Activation::Identity && tape.fuses(Fused::BatchNormTrainAct) {
            let (g, b) = (tape.param(self.weight), tape.param(self.bias));
            return tape.batchnorm2d_act(x, g, b, &self.state, act);
        }
        let y = self.forward(tape, x, training);
        tape.activation_consuming(y, act)
    }
    /// `conv` of x, then this batch norm and `act`: on a tape that serves
    /// `Fused::ConvBatchNormEval` (inference, no names kept) one op, elsewhere the
    /// convolution's op and `forward_act`.
    pub fn after_conv<T: Float>(
        &self,
        tape: &mut Tape<'_, T>,
        conv: &Conv2d,
        x: Var,
        training: bool,
        act: Activation,
    ) -> Var {
        if Self::fuses_after_conv(tape, training) {
            return self.after_conv_fused(tape, conv, x, act, None);
        }
        let c = conv.forward(tape, x);
        let y = self.forward_act(tape, c, training, act);
        tape.release(c);
        y
    }
    /// Whether `after_conv` and `after_conv_fused` run as one op here.
    pub fn fuses_after_conv<T: Float>(tape: &Tape<'_, T>, training: bool) -> bool {
        !training && tape.fuses(Fused::ConvBatchNormEval)
    }
    /// The one op of `after_conv` on an inference tape, with a residual (r, relu) added
    /// (and ReLU after it) when given: `Tape::conv2d_bn_eval`. For a convolution without
    /// bias, where `fuses_after_conv`.
    pub fn after_conv_fused<T: Float>(
        &self,
        tape: &mut Tape<'_, T>,
        conv: &Conv2d,
        x: Var,
        act: Activation,
        residual: Option<(Var, bool)>,
    ) -> Var {
        let (w, bn) = self.fused_with(tape, conv);
        tape.conv2d_bn_eval(x, w, conv.cfg, bn, act, residual)
    }
    /// What a fused inference op takes of `conv` (no bias) and this batch norm after it:
    /// the convolution's weight, and the batch norm's weight, bias and state.
    pub fn fused_with<'a, T: Float>(
        &'a self,
        tape: &mut Tape<'_, T>,
        conv: &Conv2d,
    ) -> (Var, (Var, Var, &'a BatchNormState)) {
        assert!(conv.bias.is_none(), "{}: a convolution before batch norm has no bias here", conv.name);
        let (w, g, b) = (tape.param(conv.weight), tape.param(self.weight), tape.param(self.bias));
        (w, (g, b, &self.state))
    }
    /// Training mode normalizes with batch statistics and updates the running ones.
    pub fn forward<T: Float>(&self, tape: &mut Tape<'_, T>, x: Var, training: bool) -> Var {
        let (g, b) = (tape.param(self.weight), tape.param(self.bias));
        let y = tape.batchnorm2d(x, g, b, &self.state, training);
        tape.tag(y, || self.name.clone());
        y
    }
}

/// `nn.Linear`: `{name}.weight` [out, in], optional `{name}.bias` [out].
#[derive(Clone, Debug)]
pub struct Linear {
    /// The module path, e.g. `encoder.layer1.0.conv1`.
    pub name: String,
    pub weight: ParamId,
    pub bias: Option<ParamId>,
}

impl Linear {
    pub fn new<T: Float>(
        store: &mut ParamStore<T>,
        name: &str,
        in_features: usize,
        out_features: usize,
        bias: bool,
        rng: &mut Rng,
    ) -> Self {
        let weight = store.add_parameter_init(&format!("{name}.weight"), [out_features, in_features], |s| {
            init::uniform_fan_in(s, in_features, rng)
        });
        let bias = bias.then(|| {
            store.add_parameter_init(&format!("{name}.bias"), [out_features], |s| {
                init::uniform_fan_in(s, in_features, rng)
            })
        });
        Linear { name: name.to_string(), weight, bias }
    }
    pub fn forward<T: Float>(&self, tape: &mut Tape<'_, T>, x: Var) -> Var {
        let w = tape.param(self.weight);
        let b = self.bias.map(|b| tape.param(b));
        let y = tape.linear(x, w, b);
        tape.tag(y, || self.name.clone());
        y
    }
}

/// `nn.Embedding`: `{name}.weight` [V, D], N(0, 1).
#[derive(Clone, Debug)]
pub struct Embedding {
    /// The module path, e.g. `encoder.layer1.0.conv1`.
    pub name: String,
    pub weight: ParamId,
}

impl Embedding {
    pub fn new<T: Float>(store: &mut ParamStore<T>, name: &str, vocab: usize, dim: usize, rng: &mut Rng) -> Self {
        Embedding {
            name: name.to_string(),
            weight: store.add_parameter_init(&format!("{name}.weight"), [vocab, dim], |s| init::normal(s, 1.0, rng)),
        }
    }
    pub fn forward<T: Float>(&self, tape: &mut Tape<'_, T>, index: &[usize]) -> Var {
        let w = tape.param(self.weight);
        tape.embedding(w, index)
    }
}

/// `nn.LSTMCell`: `{name}.weight_ih` [4H, I], `.weight_hh` [4H, H], `.bias_ih`, `.bias_hh` [4H],
/// all U(−1/√H, 1/√H); gates in the order i, f, g, o.
#[derive(Clone, Debug)]
pub struct LstmCell {
    /// The module path, e.g. `encoder.layer1.0.conv1`.
    pub name: String,
    pub weight_ih: ParamId,
    pub weight_hh: ParamId,
    pub bias_ih: ParamId,
    pub bias_hh: ParamId,
}

impl LstmCell {
    pub fn new<T: Float>(
        store: &mut ParamStore<T>,
        name: &str,
        input_size: usize,
        hidden_size: usize,
        rng: &mut Rng,
    ) -> Self {
        let h = hidden_size;
        let mut add = |suffix: &str, shape: &[usize], rng: &mut Rng| {
            store.add_parameter_init(&format!("{name}.{suffix}"), shape, |s| init::uniform_fan_in(s, h, rng))
        };
        let weight_ih = add("weight_ih", &[4 * h, input_size], rng);
        let weight_hh = add("weight_hh", &[4 * h, h], rng);
        let bias_ih = add("bias_ih", &[4 * h], rng);
        let bias_hh = add("bias_hh", &[4 * h], rng);
        LstmCell { name: name.to_string(), weight_ih, weight_hh, bias_ih, bias_hh }
    }
    /// (h', c') from the input and the previous state.
    pub fn forward<T: Float>(&self, tape: &mut Tape<'_, T>, x: Var, h: Var, c: Var) -> (Var, Var) {
        let vars = LstmCellVars {
            weight_ih: tape.param(self.weight_ih),
            weight_hh: tape.param(self.weight_hh),
            bias_ih: tape.param(self.bias_ih),
            bias_hh: tape.param(self.bias_hh),
            transposed: false,
        };
        tape.lstm_cell(x, h, c, &vars)
    }
}
