//! What a forward convolution can do to its output while it is still in cache:
//! inference batch norm folded into a per-channel scale and shift, its ReLU or ReLU6,
//! and a residual sum with the ReLU after it,
//!
//!   y = after(act(conv(x) · scale[c] + shift[c]) + r),
//!
//! each step by the function the separate op runs (batchnorm.rs's `scale_shift_act`,
//! elementwise.rs's sum and `relu`), value by value, so the fused forward gives the
//! bits of the convolution, then `batchnorm2d_eval_act_inplace`, then `add_forward`
//! or `add_relu_forward`. Each kernel applies it to a plane, or a band of a plane's
//! rows, right after writing it, instead of one more pass (and parallel region) over
//! the whole output per layer.

use crate::activation::{relu, Activation};
use crate::batchnorm::scale_shift_act;
use crate::simd::simd_dispatch;
use crate::Float;

/// The steps after a convolution (see the module's text); `scale` and `shift` from
/// [`crate::batchnorm::eval_scale_shift`].
#[derive(Clone, Copy, Debug)]
pub struct Epilogue<'a, T> {
    pub scale: &'a [T], // [C_out]
    pub shift: &'a [T], // [C_out]
    /// Identity, ReLU or ReLU6 (what batch norm fuses).
    pub act: Activation,
    /// A value of y's shape [N, C_out, H_out, W_out] added after `act`, and whether
    /// ReLU follows the sum (ResNet's block output) or nothing (MobileNetV2's).
    pub residual: Option<(&'a [T], bool)>,
}

impl<T: Float> Epilogue<'_, T> {
    /// Checks the lengths against a convolution's output of `channels` channels and
    /// `y_len` values; panics on a mismatch (a caller bug).
    pub(crate) fn check(&self, channels: usize, y_len: usize) {
        assert!(
            self.scale.len() == channels && self.shift.len() == channels,
            "conv epilogue: scale and shift are not [{channels}]"
        );
        if let Some((r, _)) = self.residual {
            assert_eq!(r.len(), y_len, "conv epilogue: the residual is not the output's shape");
        }
    }

    /// Applies the steps to `y`, the values of output plane `plane` (n · C_out + c) from
    /// its value `offset` on; `hw` is a plane's length and `channels` C_out.
    pub(crate) fn apply(&self, y: &mut [T], plane: usize, offset: usize, hw: usize, channels: usize) {
        let c = plane % channels;
        scale_shift_act(y, self.scale[c], self.shift[c], self.act);
        if let Some((r, relu_after)) = self.residual {
            let r = &r[plane * hw + offset..][..y.len()];
            add_residual(y, r, relu_after);
        }
    }
}

simd_dispatch!(fn add_residual<T>(y: &mut [T], r: &[T], relu_after: bool) => add_residual_body);

/// y ← y + r, or max(y + r, 0): elementwise.rs's `add_forward` and `add_relu_forward`.
#[inline(always)]
fn add_residual_body<T: Float>(y: &mut [T], r: &[T], relu_after: bool) {
    let pairs = y.iter_mut().zip(r);
    if relu_after {
        pairs.for_each(|(o, &v)| *o = relu(*o + v));
    } else {
        pairs.for_each(|(o, &v)| *o += v);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::batchnorm::{batchnorm2d_eval_act_inplace, eval_scale_shift, BatchNormParams};
    use crate::conv::{conv2d_forward, conv2d_forward_fused, Conv2dParams};
    use crate::elementwise::{add_forward, add_relu_forward};
    use crate::testing::random_vec;
    use crate::Par;

    fn bits(v: &[f32]) -> Vec<u32> {
        v.iter().map(|x| x.to_bits()).collect()
    }

    /// The shapes of every forward path: depthwise 3×3 at strides 1 and 2 and a general
    /// depthwise, pointwise at batch 1 (column and row bands of the product) and 2
    /// (samples), a strided 1×1, im2col in bands (a large stem), the 3×3 by im2col at
    /// batch 2, Winograd F(2×2) at 56×56 b1 and F(4×4) at 72×72 b2 (a group per sample,
    /// two bands of tile rows each, so the epilogue's plane and row offsets are used).
    fn shapes() -> Vec<Conv2dParams> {
        let conv = |batch, c_in, c_out, h, w, k: usize, stride, groups| Conv2dParams {
            batch,
            in_channels: c_in,
            in_h: h,
            in_w: w,
            out_channels: c_out,
            kernel_h: k,
            kernel_w: k,
            stride_h: stride,
            stride_w: stride,
            pad_h: k / 2,
            pad_w: k / 2,
            dilation_h: 1,
            dilation_w: 1,
            groups,
        };
        vec![
            conv(2, 24, 24, 19, 23, 3, 1, 24),
            conv(1, 24, 24, 19, 23, 3, 2, 24),
            conv(2, 8, 8, 11, 13, 5, 1, 8),
            conv(1, 96, 160, 45, 80, 1, 1, 1),
            conv(1, 320, 1280, 6, 10, 1, 1, 1),
            conv(2, 32, 48, 14, 15, 1, 1, 1),
            conv(2, 40, 24, 9, 11, 1, 2, 1),
            conv(1, 3, 64, 180, 320, 7, 2, 1),
            conv(2, 64, 64, 9, 11, 3, 1, 1),
            conv(1, 64, 64, 56, 56, 3, 1, 1),
            conv(2, 64, 64, 72, 72, 3, 1, 1),
        ]
    }

    /// The fused forward is bit for bit the convolution, then inference batch norm with
    /// its activation in place, then the residual sum (and its ReLU), for every path
    /// and every combination of the steps.
    #[test]
    fn the_fused_forward_gives_the_bits_of_the_separate_passes() {
        for (seed, p) in shapes().into_iter().enumerate() {
            let seed = seed as u64 * 10;
            let (x, w) = (random_vec(seed, p.x_len()), random_vec(seed + 1, p.w_len()));
            let bias = random_vec(seed + 2, p.out_channels);
            let c = p.out_channels;
            let bn = BatchNormParams {
                batch: p.batch,
                channels: c,
                spatial: p.out_h() * p.out_w(),
                eps: 1e-5,
                momentum: 0.1,
            };
            let (mean, gamma, beta) = (random_vec(seed + 3, c), random_vec(seed + 4, c), random_vec(seed + 5, c));
            let var: Vec<f32> = random_vec(seed + 6, c).iter().map(|v| v.abs() + 0.1).collect();
            let residual = random_vec(seed + 7, p.y_len());
            let (scale, shift) = eval_scale_shift(&mean, &var, &gamma, &beta, bn.eps);
            for act in [Activation::Identity, Activation::Relu, Activation::Relu6] {
                for (with_bias, res) in [(false, None), (true, None), (false, Some(false)), (false, Some(true))] {
                    let bias = with_bias.then_some(&bias[..]);
                    let mut want = vec![0.0; p.y_len()];
                    conv2d_forward(&mut want, &x, &w, bias, &p, Par::rayon(0));
                    batchnorm2d_eval_act_inplace(&mut want, &mean, &var, &gamma, &beta, act, &bn);
                    let bn_out = want.clone();
                    match res {
                        Some(false) => add_forward(&mut want, &bn_out, &residual),
                        Some(true) => add_relu_forward(&mut want, &bn_out, &residual),
                        None => {}
                    }
                    let epilogue =
                        Epilogue { scale: &scale, shift: &shift, act, residual: res.map(|r| (&residual[..], r)) };
                    let mut got = vec![f32::NAN; p.y_len()];
                    conv2d_forward_fused(&mut got, &x, &w, bias, &p, Par::rayon(0), Some(&epilogue));
                    assert_eq!(bits(&got), bits(&want), "{p:?}, {act:?}, bias {with_bias}, residual {res:?}");
                }
            }
        }
    }
}
