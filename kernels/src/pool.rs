//! Pooling over NCHW planes: max pooling (PyTorch's `nn.MaxPool2d`, floor mode, padding
//! reads −∞) and global average pooling (`nn.AdaptiveAvgPool2d(1)` then flatten).

use crate::conv::out_len;
use crate::reduce::{mean_axis_backward, mean_axis_forward, MeanAxisParams};
use crate::Float;
use rayon::prelude::*;

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct MaxPool2dParams {
    pub batch: usize,
    pub channels: usize,
    pub in_h: usize,
    pub in_w: usize,
    pub kernel: usize,
    pub stride: usize,
    pub pad: usize,
}

impl MaxPool2dParams {
    pub fn out_h(&self) -> usize {
        out_len(self.in_h, self.kernel, self.stride, self.pad, 1)
    }
    pub fn out_w(&self) -> usize {
        out_len(self.in_w, self.kernel, self.stride, self.pad, 1)
    }
    pub fn validate(&self) -> Result<(), String> {
        if self.kernel == 0 || self.stride == 0 {
            return Err("maxpool2d: kernel and stride must be positive".into());
        }
        if 2 * self.pad > self.kernel {
            return Err(format!("maxpool2d: padding {} exceeds half the kernel {}", self.pad, self.kernel));
        }
        if self.in_h + 2 * self.pad < self.kernel || self.in_w + 2 * self.pad < self.kernel {
            return Err("maxpool2d: the padded input is smaller than the kernel".into());
        }
        Ok(())
    }
}

/// y[n, c, oy, ox] = max over the window of x[n, c]; argmax holds the position of that
/// maximum inside the plane (iy·W + ix). Ties go to the first in row-major order
/// (as PyTorch's CPU kernel); a NaN wins and propagates.
pub fn maxpool2d_forward<T: Float>(
    y: &mut [T],        // [N, C, H_out, W_out]
    argmax: &mut [u32], // [N, C, H_out, W_out]
    x: &[T],            // [N, C, H, W]
    p: &MaxPool2dParams,
) {
    if let Err(e) = p.validate() {
        panic!("{e}");
    }
    let (ho, wo, hw) = (p.out_h(), p.out_w(), p.in_h * p.in_w);
    assert_eq!(x.len(), p.batch * p.channels * hw, "maxpool2d: x is not [N, C, H, W]");
    assert_eq!(y.len(), p.batch * p.channels * ho * wo, "maxpool2d: y is not [N, C, H_out, W_out]");
    assert!(hw <= u32::MAX as usize, "maxpool2d: plane too large for u32 indices");
    y.par_chunks_mut(ho * wo).zip(argmax.par_chunks_mut(ho * wo)).zip(x.par_chunks(hw)).for_each(|((y, arg), x)| {
        for oy in 0..ho {
            for ox in 0..wo {
                let (mut best, mut best_at) = (T::ZERO, usize::MAX);
                for ki in 0..p.kernel {
                    let iy = (oy * p.stride + ki) as isize - p.pad as isize;
                    if iy < 0 || iy as usize >= p.in_h {
                        continue;
                    }
                    for kj in 0..p.kernel {
                        let ix = (ox * p.stride + kj) as isize - p.pad as isize;
                        if ix < 0 || ix as usize >= p.in_w {
                            continue;
                        }
                        let at = iy as usize * p.in_w + ix as usize;
                        let v = x[at];
                        if best_at == usize::MAX || v > best || (v.is_nan_value() && !best.is_nan_value()) {
                            best = v;
                            best_at = at;
                        }
                    }
                }
                // validate() guarantees every window holds at least one input.
                y[oy * wo + ox] = best;
                arg[oy * wo + ox] = best_at as u32;
            }
        }
    });
}

/// dx[n, c, argmax[n, c, o]] += dy[n, c, o]: each output's gradient goes to its maximum.
pub fn maxpool2d_backward<T: Float>(
    dx: &mut [T],   // [N, C, H, W]
    dy: &[T],       // [N, C, H_out, W_out]
    argmax: &[u32], // [N, C, H_out, W_out]
    p: &MaxPool2dParams,
) {
    let (hw_out, hw) = (p.out_h() * p.out_w(), p.in_h * p.in_w);
    dx.par_chunks_mut(hw).zip(dy.par_chunks(hw_out)).zip(argmax.par_chunks(hw_out)).for_each(|((dx, dy), arg)| {
        for (&d, &at) in dy.iter().zip(arg) {
            dx[at as usize] += d;
        }
    });
}

/// y[n, c] = mean over (h, w) of x[n, c, h, w]
pub fn global_avg_pool_forward<T: Float>(
    y: &mut [T], // [N, C]
    x: &[T],     // [N, C, H, W]
    batch_channels: usize,
    spatial: usize,
) {
    mean_axis_forward(y, x, &MeanAxisParams { outer: batch_channels, axis: spatial, inner: 1 });
}

/// dx[n, c, h, w] += dy[n, c] / (H·W)
pub fn global_avg_pool_backward<T: Float>(
    dx: &mut [T], // [N, C, H, W]
    dy: &[T],     // [N, C]
    batch_channels: usize,
    spatial: usize,
) {
    mean_axis_backward(dx, dy, &MeanAxisParams { outer: batch_channels, axis: spatial, inner: 1 });
}
