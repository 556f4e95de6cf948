//! The reference convolution of conv.rs: the definition as seven plain loops, which
//! the tests hold the fast paths to.

use super::Conv2dParams;
use crate::Float;

/// The input position a tap reads, or None in the padding.
#[inline]
fn tap(o: usize, k: usize, stride: usize, pad: usize, dilation: usize, input: usize) -> Option<usize> {
    let pos = (o * stride + k * dilation) as isize - pad as isize;
    (pos >= 0 && (pos as usize) < input).then_some(pos as usize)
}

/// The reference forward: the definition, one output at a time.
pub fn conv2d_naive_forward<T: Float>(y: &mut [T], x: &[T], w: &[T], bias: Option<&[T]>, p: &Conv2dParams) {
    p.check_lengths(y.len(), x.len(), w.len());
    let (ho, wo, cg, cog) = (p.out_h(), p.out_w(), p.in_per_group(), p.out_per_group());
    for n in 0..p.batch {
        for oc in 0..p.out_channels {
            let g = oc / cog;
            for oy in 0..ho {
                for ox in 0..wo {
                    let mut acc = bias.map_or(T::ZERO, |b| b[oc]);
                    for c in 0..cg {
                        let ic = g * cg + c;
                        for ki in 0..p.kernel_h {
                            let Some(iy) = tap(oy, ki, p.stride_h, p.pad_h, p.dilation_h, p.in_h) else {
                                continue;
                            };
                            for kj in 0..p.kernel_w {
                                let Some(ix) = tap(ox, kj, p.stride_w, p.pad_w, p.dilation_w, p.in_w) else {
                                    continue;
                                };
                                let xv = x[((n * p.in_channels + ic) * p.in_h + iy) * p.in_w + ix];
                                let wv = w[((oc * cg + c) * p.kernel_h + ki) * p.kernel_w + kj];
                                acc += xv * wv;
                            }
                        }
                    }
                    y[((n * p.out_channels + oc) * ho + oy) * wo + ox] = acc;
                }
            }
        }
    }
}

/// The reference backward: the same loops, each product's two partial derivatives.
pub fn conv2d_naive_backward<T: Float>(
    mut dx: Option<&mut [T]>,
    mut dw: Option<&mut [T]>,
    mut db: Option<&mut [T]>,
    dy: &[T],
    x: &[T],
    w: &[T],
    p: &Conv2dParams,
) {
    p.check_lengths(dy.len(), x.len(), w.len());
    let (ho, wo, cg, cog) = (p.out_h(), p.out_w(), p.in_per_group(), p.out_per_group());
    for n in 0..p.batch {
        for oc in 0..p.out_channels {
            let g = oc / cog;
            for oy in 0..ho {
                for ox in 0..wo {
                    let d = dy[((n * p.out_channels + oc) * ho + oy) * wo + ox];
                    if let Some(db) = db.as_deref_mut() {
                        db[oc] += d;
                    }
                    for c in 0..cg {
                        let ic = g * cg + c;
                        for ki in 0..p.kernel_h {
                            let Some(iy) = tap(oy, ki, p.stride_h, p.pad_h, p.dilation_h, p.in_h) else {
                                continue;
                            };
                            for kj in 0..p.kernel_w {
                                let Some(ix) = tap(ox, kj, p.stride_w, p.pad_w, p.dilation_w, p.in_w) else {
                                    continue;
                                };
                                let xi = ((n * p.in_channels + ic) * p.in_h + iy) * p.in_w + ix;
                                let wi = ((oc * cg + c) * p.kernel_h + ki) * p.kernel_w + kj;
                                if let Some(dx) = dx.as_deref_mut() {
                                    dx[xi] += d * w[wi];
                                }
                                if let Some(dw) = dw.as_deref_mut() {
                                    dw[wi] += d * x[xi];
                                }
                            }
                        }
                    }
                }
            }
        }
    }
}
