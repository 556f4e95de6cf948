//! 2-D convolution on the tape.

use crate::ops::batchnorm::BatchNormState;
use crate::tape::{BackwardCtx, Fused, Op, Reads, Tape, Var};
use crate::tensor::Tensor;
use ria_kernels::activation::Activation;
use ria_kernels::batchnorm::eval_scale_shift;
use ria_kernels::conv::{conv2d_backward, conv2d_forward_fused, expand_depthwise, winograd, Conv2dParams, Epilogue};
use ria_kernels::Float;

/// The settings of a convolution besides its weight's shape.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Conv2dConfig {
    pub stride: (usize, usize),
    pub padding: (usize, usize),
    pub dilation: (usize, usize),
    pub groups: usize,
}

impl Default for Conv2dConfig {
    fn default() -> Self {
        Conv2dConfig { stride: (1, 1), padding: (0, 0), dilation: (1, 1), groups: 1 }
    }
}

impl Conv2dConfig {
    pub fn new(stride: usize, padding: usize) -> Self {
        Conv2dConfig { stride: (stride, stride), padding: (padding, padding), ..Default::default() }
    }
    pub fn groups(self, groups: usize) -> Self {
        Conv2dConfig { groups, ..self }
    }
    pub fn dilation(self, dilation: usize) -> Self {
        Conv2dConfig { dilation: (dilation, dilation), ..self }
    }
}

struct Conv2dOp(Conv2dParams);

impl<T: Float> Op<T> for Conv2dOp {
    fn name(&self) -> &'static str {
        "conv2d"
    }
    fn attributes(&self) -> String {
        let p = &self.0;
        let mut s = format!(
            "kernel {}×{} stride {}×{} pad {}×{}",
            p.kernel_h, p.kernel_w, p.stride_h, p.stride_w, p.pad_h, p.pad_w
        );
        if p.dilation_h != 1 || p.dilation_w != 1 {
            s += &format!(" dilation {}×{}", p.dilation_h, p.dilation_w);
        }
        if p.groups != 1 {
            s += &format!(" groups {}", p.groups);
        }
        s
    }
    fn macs(&self) -> u64 {
        (self.0.y_len() * self.0.col_rows()) as u64
    }
    fn backward(&self, ctx: &mut BackwardCtx<'_, T>) {
        let (x, w, par) = (ctx.input(0), ctx.input(1), ctx.par());
        let Some(dy) = ctx.output_grad(0) else { return };
        let mut g = ctx.input_grads_stored(&[true]).into_iter();
        let (dx, dw, db) = (g.next().flatten(), g.next().flatten(), g.next().flatten());
        let (dx, store) = crate::tape::split_store(dx);
        conv2d_backward(dx, store, dw.map(|g| g.0), db.map(|g| g.0), dy, x, w, &self.0, par);
    }
    fn reads(&self) -> Reads {
        Reads::INPUTS
    }
}

impl<T: Float> Tape<'_, T> {
    /// x: [N, C_in, H, W], weight: [C_out, C_in/groups, kH, kW], bias: [C_out]
    /// → [N, C_out, H_out, W_out]
    pub fn conv2d(&mut self, x: Var, weight: Var, bias: Option<Var>, cfg: Conv2dConfig) -> Var {
        let p = self.conv2d_params(x, weight, bias, cfg);
        let y = self.conv2d_output(x, weight, bias, &p, None);
        let mut inputs = vec![x, weight];
        inputs.extend(bias);
        self.record1(Conv2dOp(p), &inputs, y)
    }

    /// An inference tape's convolution (no bias), its batch norm with running statistics,
    /// `act` (ReLU, ReLU6 or none) and, with `residual` (r, relu), r added and ReLU after
    /// it where asked, as one op: each part of the output gets the rest while in cache
    /// (kernels/src/conv/epilogue.rs). Where the mode serves `Fused::ConvBatchNormEval`;
    /// the bits of `conv2d`, `batchnorm2d`, the activation and `add` or
    /// `add_relu_consuming` (tests/it/models.rs).
    pub fn conv2d_bn_eval(
        &mut self,
        x: Var,
        weight: Var,
        cfg: Conv2dConfig,
        (gamma, beta, state): (Var, Var, &BatchNormState),
        act: Activation,
        residual: Option<(Var, bool)>,
    ) -> Var {
        assert!(self.fuses(Fused::ConvBatchNormEval), "conv2d_bn_eval: not on a {:?} tape", self.mode());
        let p = self.conv2d_params(x, weight, None, cfg);
        let c = p.out_channels;
        let (scale, shift) = self.folded_batchnorm(c, (gamma, beta, state));
        let out_dims = [p.batch, c, p.out_h(), p.out_w()];
        if let Some((r, _)) = residual {
            assert_eq!(self.shape(r).dims(), &out_dims, "conv2d_bn_eval: the residual {r} is not {out_dims:?}");
        }
        let y = self.conv2d_output(x, weight, None, &p, Some(BatchNormAfter { scale, shift, act, residual }));
        let name = match (act, residual.map(|(_, relu)| relu)) {
            (Activation::Relu, None) => "conv2d+batchnorm2d(eval)+relu",
            (Activation::Relu6, None) => "conv2d+batchnorm2d(eval)+relu6",
            (_, None) => "conv2d+batchnorm2d(eval)",
            (_, Some(false)) => "conv2d+batchnorm2d(eval)+add",
            (_, Some(true)) => "conv2d+batchnorm2d(eval)+add+relu",
        };
        self.computed(name, y)
    }

    /// On an inference tape, MobileNetV2's 1×1 expansion and 3×3 depthwise layer, each
    /// with its inference batch norm and activation, as one op
    /// (`ria_kernels::conv::expand_depthwise`: the expanded map is never written out),
    /// where that kernel computes the shapes; None (and nothing recorded) where not,
    /// for the caller to run the layers one by one. The same bits either way.
    pub fn expand_depthwise_bn_eval(
        &mut self,
        x: Var,
        (w_expand, cfg_expand, bn_expand, act_expand): (Var, Conv2dConfig, (Var, Var, &BatchNormState), Activation),
        (w_dw, cfg_dw, bn_dw, act_dw): (Var, Conv2dConfig, (Var, Var, &BatchNormState), Activation),
    ) -> Option<Var> {
        assert!(self.fuses(Fused::ConvBatchNormEval), "expand_depthwise_bn_eval: not on a {:?} tape", self.mode());
        let p_expand = self.conv2d_params(x, w_expand, None, cfg_expand);
        let hidden = p_expand.out_channels;
        let dims = [p_expand.batch, hidden, p_expand.in_h, p_expand.in_w];
        let p_dw = self.conv2d_params_for(&dims, w_dw, cfg_dw);
        if !p_expand.is_pointwise() || p_expand.groups != 1 || !expand_depthwise::applies(p_expand.in_channels, &p_dw) {
            return None;
        }
        let (scale_e, shift_e) = self.folded_batchnorm(hidden, bn_expand);
        let (scale_d, shift_d) = self.folded_batchnorm(hidden, bn_dw);
        let mut d = self.output_buffer([p_dw.batch, hidden, p_dw.out_h(), p_dw.out_w()]);
        let after_e = Epilogue { scale: &scale_e, shift: &shift_e, act: act_expand, residual: None };
        let after_d = Epilogue { scale: &scale_d, shift: &shift_d, act: act_dw, residual: None };
        let (x, we, wd) = (self.data(x), self.data(w_expand), self.data(w_dw));
        expand_depthwise::expand_depthwise_forward(&mut d.data, x, we, &after_e, wd, &p_dw, &after_d, self.par());
        Some(self.computed("expansion+depthwise: conv2d+batchnorm2d(eval)+act, twice", d))
    }

    /// Inference batch norm over `c` channels folded into a per-channel scale and shift.
    fn folded_batchnorm(&mut self, c: usize, (gamma, beta, state): (Var, Var, &BatchNormState)) -> (Vec<T>, Vec<T>) {
        let (rm, rv) = (self.param(state.running_mean), self.param(state.running_var));
        for (name, v) in [("weight", gamma), ("bias", beta), ("running_mean", rm), ("running_var", rv)] {
            assert_eq!(self.shape(v).dims(), &[c], "batchnorm2d: {name} is not [{c}]");
        }
        eval_scale_shift(self.data(rm), self.data(rv), self.data(gamma), self.data(beta), state.eps)
    }

    /// The kernel's parameters for x and weight under cfg; panics on shapes that do not
    /// fit (a caller bug).
    fn conv2d_params(&self, x: Var, weight: Var, bias: Option<Var>, cfg: Conv2dConfig) -> Conv2dParams {
        let p = self.conv2d_params_for(self.shape(x).dims(), weight, cfg);
        if let Some(b) = bias {
            assert_eq!(self.shape(b).dims(), &[p.out_channels], "conv2d: bias is not [{}]", p.out_channels);
        }
        p
    }

    /// `conv2d_params` for an input of these dimensions.
    fn conv2d_params_for(&self, x: &[usize], weight: Var, cfg: Conv2dConfig) -> Conv2dParams {
        let sw = self.shape(weight).clone();
        assert!(x.len() == 4 && sw.rank() == 4, "conv2d: input {x:?} and weight {sw} must be rank 4");
        let p = Conv2dParams {
            batch: x[0],
            in_channels: x[1],
            in_h: x[2],
            in_w: x[3],
            out_channels: sw.dim(0),
            kernel_h: sw.dim(2),
            kernel_w: sw.dim(3),
            stride_h: cfg.stride.0,
            stride_w: cfg.stride.1,
            pad_h: cfg.padding.0,
            pad_w: cfg.padding.1,
            dilation_h: cfg.dilation.0,
            dilation_w: cfg.dilation.1,
            groups: cfg.groups,
        };
        if let Err(e) = p.validate() {
            panic!("{e} (input {x:?}, weight {sw})");
        }
        assert_eq!(
            sw.dim(1),
            p.in_per_group(),
            "conv2d: weight {sw} does not take {} channels per group",
            p.in_per_group()
        );
        p
    }

    /// The convolution's output, with the batch norm after it if any.
    fn conv2d_output(
        &mut self,
        x: Var,
        weight: Var,
        bias: Option<Var>,
        p: &Conv2dParams,
        after: Option<BatchNormAfter<T>>,
    ) -> Tensor<T> {
        // Every path of conv2d_forward writes all of y.
        let mut y = self.output_buffer([p.batch, p.out_channels, p.out_h(), p.out_w()]);
        // An inference tape's Winograd convolutions of a parameter take its filter
        // transform from the store, made once for every forward while the weights stay.
        let reused = self.fuses(Fused::ReusedFilters).then(|| winograd::tile_for_reused_filters(p)).flatten();
        // Its V and M come from the tape's pool (kept from one forward to the next), as
        // the kernel reads no value of theirs it has not written.
        if let (Some(tile), Some(id)) = (reused, self.param_id(weight)) {
            let filters = self.store_mut().winograd_filters(id, tile);
            let (v_len, m_len) = winograd::forward_scratch_lens(&filters, p);
            let (mut v, mut m) = (self.scratch(v_len), self.scratch(m_len));
            let (x, bias) = (self.data(x), bias.map(|b| self.data(b)));
            let epilogue = after.as_ref().map(|a| a.epilogue(self));
            let scratch = (&mut v[..], &mut m[..]);
            winograd::forward_transformed_in(&mut y.data, x, &filters, bias, p, self.par(), scratch, epilogue.as_ref());
            self.give_scratch(v);
            self.give_scratch(m);
        } else {
            let (x, w, bias) = (self.data(x), self.data(weight), bias.map(|b| self.data(b)));
            let epilogue = after.as_ref().map(|a| a.epilogue(self));
            conv2d_forward_fused(&mut y.data, x, w, bias, p, self.par(), epilogue.as_ref());
        }
        y
    }
}

/// Inference batch norm folded into a scale and shift, its activation and the residual
/// after a convolution: `Tape::conv2d_bn_eval`'s epilogue before its borrows.
struct BatchNormAfter<T> {
    scale: Vec<T>,
    shift: Vec<T>,
    act: Activation,
    residual: Option<(Var, bool)>,
}

impl<T: Float> BatchNormAfter<T> {
    fn epilogue<'a>(&'a self, tape: &'a Tape<'_, T>) -> Epilogue<'a, T> {
        let residual = self.residual.map(|(r, relu)| (tape.data(r), relu));
        Epilogue { scale: &self.scale, shift: &self.shift, act: self.act, residual }
    }
}
