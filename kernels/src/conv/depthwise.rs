//! The direct depthwise kernels of conv.rs (groups == in_channels): no im2col, one
//! output plane at a time, the inner loops over rows of valid outputs.

use super::depthwise3x3::{
    self, forward_plane_body, input_grad_plane_body, input_grad_s2_plane_body, weight_grad_body,
};
use super::depthwise_lanes::{self, forward_lanes, LANES};
use super::{valid_range, Conv2dParams, Epilogue};
use crate::simd::simd_dispatch;
use crate::{Float, GradStore};
use rayon::prelude::*;

/// Depthwise forward, direct: y[n, oc] = b[oc] + Σ_{ki,kj} w[oc, 0, ki, kj] · x[n, oc / mult] shifted,
/// where mult = C_out / C_in. Output planes in parallel; the inner loop runs over a row
/// of valid outputs with no bounds tests.
pub(super) fn depthwise_forward<T: Float>(
    y: &mut [T],        // [N, C_out, H_out, W_out]
    x: &[T],            // [N, C_in, H, W]
    w: &[T],            // [C_out, 1, kH, kW]
    bias: Option<&[T]>, // [C_out]
    p: &Conv2dParams,
    epilogue: Option<&Epilogue<'_, T>>,
) {
    let (ho, wo) = (p.out_h(), p.out_w());
    let (hw_in, taps) = (p.in_h * p.in_w, p.kernel_h * p.kernel_w);
    let mult = p.out_per_group();
    let three = depthwise3x3::applies(p);
    if three && mult == 1 && depthwise_lanes::applies(p) {
        return forward_in_lanes(y, x, w, bias, p, epilogue);
    }
    y.par_chunks_mut(ho * wo).enumerate().for_each_init(Vec::new, |phases, (plane_idx, y_plane)| {
        let (n, oc) = (plane_idx / p.out_channels, plane_idx % p.out_channels);
        let ic = oc / mult;
        let x_plane = &x[(n * p.in_channels + ic) * hw_in..][..hw_in];
        let w_oc = &w[oc * taps..(oc + 1) * taps];
        let b = bias.map_or(T::ZERO, |b| b[oc]);
        if three {
            depthwise3x3_forward_plane(y_plane, x_plane, w_oc, b, p, phases);
        } else {
            depthwise_forward_plane(y_plane, x_plane, w_oc, b, p);
        }
        if let Some(e) = epilogue {
            e.apply(y_plane, plane_idx, 0, ho * wo, p.out_channels);
        }
    });
}

/// `depthwise_forward` for small planes with one output per input channel: each
/// sample's channels in groups of LANES (depthwise_lanes.rs), the groups in parallel.
fn forward_in_lanes<T: Float>(
    y: &mut [T],
    x: &[T],
    w: &[T],
    bias: Option<&[T]>,
    p: &Conv2dParams,
    epilogue: Option<&Epilogue<'_, T>>,
) {
    let (c, hw, hw_out) = (p.out_channels, p.in_h * p.in_w, p.out_h() * p.out_w());
    y.par_chunks_mut(c * hw_out)
        .enumerate()
        .flat_map(|(n, y_n)| y_n.par_chunks_mut(LANES * hw_out).enumerate().map(move |(i, g)| (n, i * LANES, g)))
        .for_each_init(Vec::new, |scratch, (n, c0, y_group)| {
            let g = y_group.len() / hw_out;
            let x_group = &x[(n * c + c0) * hw..][..g * hw];
            let b = bias.map(|b| &b[c0..c0 + g]);
            forward_lanes(y_group, x_group, &w[9 * c0..9 * (c0 + g)], b, p, scratch);
            if let Some(e) = epilogue {
                for (i, plane) in y_group.chunks_exact_mut(hw_out).enumerate() {
                    e.apply(plane, n * c + c0 + i, 0, hw_out, c);
                }
            }
        });
}

simd_dispatch!(fn depthwise_forward_plane<T>(y_plane: &mut [T], x_plane: &[T], w_oc: &[T], bias: T, p: &Conv2dParams) => depthwise_forward_plane_body);
simd_dispatch!(pub(super) fn depthwise3x3_forward_plane<T>(y_plane: &mut [T], x_plane: &[T], w_oc: &[T], bias: T, p: &Conv2dParams, phases: &mut Vec<T>) => forward_plane_body);
simd_dispatch!(fn depthwise3x3_input_grad_plane<T>(dx_plane: &mut [T], store: GradStore, dy_plane: &[T], w_oc: &[T], p: &Conv2dParams, sum: &mut Vec<T>) => input_grad_plane_body);
simd_dispatch!(fn depthwise3x3_input_grad_s2_plane<T>(dx_plane: &mut [T], store: GradStore, dy_plane: &[T], w_oc: &[T], p: &Conv2dParams, split: &mut Vec<T>) => input_grad_s2_plane_body);
simd_dispatch!(fn depthwise3x3_weight_grad<T>(dw_oc: &mut [T], x: &[T], dy: &[T], oc: usize, ic: usize, p: &Conv2dParams, phases: &mut Vec<T>, masked: &mut Vec<T>) => weight_grad_body);

/// One output plane: y_plane [H_out, W_out] from x_plane [H, W] and w_oc [kH, kW].
///
/// This and the two backward plane kernels below walk the same taps and rows, each
/// written out: with one walker taking a closure the row loops inside the closure no
/// longer vectorized.
#[inline(always)]
pub(super) fn depthwise_forward_plane_body<T: Float>(
    y_plane: &mut [T],
    x_plane: &[T],
    w_oc: &[T],
    bias: T,
    p: &Conv2dParams,
) {
    let (ho, wo) = (p.out_h(), p.out_w());
    y_plane.fill(bias);
    for ki in 0..p.kernel_h {
        let (oy_lo, oy_hi) = valid_range(ho, p.in_h, p.stride_h, p.pad_h, ki * p.dilation_h);
        for kj in 0..p.kernel_w {
            let (ox_lo, ox_hi) = valid_range(wo, p.in_w, p.stride_w, p.pad_w, kj * p.dilation_w);
            if ox_lo >= ox_hi {
                continue;
            }
            let wv = w_oc[ki * p.kernel_w + kj];
            let base = kj * p.dilation_w;
            for oy in oy_lo..oy_hi {
                let iy = oy * p.stride_h + ki * p.dilation_h - p.pad_h;
                let x_row = &x_plane[iy * p.in_w..(iy + 1) * p.in_w];
                let y_row = &mut y_plane[oy * wo..(oy + 1) * wo];
                if p.stride_w == 1 {
                    axpy(&mut y_row[ox_lo..ox_hi], wv, &x_row[ox_lo + base - p.pad_w..ox_hi + base - p.pad_w]);
                } else {
                    for ox in ox_lo..ox_hi {
                        y_row[ox] += wv * x_row[ox * p.stride_w + base - p.pad_w];
                    }
                }
            }
        }
    }
}

/// Depthwise backward, direct.
/// dx[n, ic] += Σ_{oc of ic} Σ_{ki,kj} w[oc, ki, kj] · dy[n, oc] shifted back (input planes in parallel);
/// dw[oc, ki, kj] += Σ_n Σ_{oy,ox} dy[n, oc, oy, ox] · x[n, ic, iy, ix] (output channels in parallel, n in order).
pub(super) fn depthwise_backward<T: Float>(
    dx: Option<&mut [T]>, // [N, C_in, H, W]
    dx_store: GradStore,
    mut dw: Option<&mut [T]>, // [C_out, 1, kH, kW]
    dy: &[T],                 // [N, C_out, H_out, W_out]
    x: &[T],                  // [N, C_in, H, W]
    w: &[T],                  // [C_out, 1, kH, kW]
    p: &Conv2dParams,
) {
    let (ho, wo) = (p.out_h(), p.out_w());
    let (hw_in, taps) = (p.in_h * p.in_w, p.kernel_h * p.kernel_w);
    let mult = p.out_per_group();
    let three = depthwise3x3::applies(p);
    if let Some(dx) = dx {
        dx.par_chunks_mut(hw_in).enumerate().for_each_init(Vec::new, |edges, (plane_idx, dx_plane)| {
            let (n, ic) = (plane_idx / p.in_channels, plane_idx % p.in_channels);
            for oc in ic * mult..(ic + 1) * mult {
                let dy_plane = &dy[(n * p.out_channels + oc) * ho * wo..][..ho * wo];
                let w_oc = &w[oc * taps..(oc + 1) * taps];
                // The first output channel of this input channel writes, when told to.
                let store = if oc == ic * mult { dx_store } else { GradStore::Add };
                if three && p.stride_h == 1 {
                    depthwise3x3_input_grad_plane(dx_plane, store, dy_plane, w_oc, p, edges);
                } else if three {
                    depthwise3x3_input_grad_s2_plane(dx_plane, store, dy_plane, w_oc, p, edges);
                } else {
                    if store == GradStore::Write {
                        dx_plane.fill(T::ZERO);
                    }
                    depthwise_input_grad_plane(dx_plane, dy_plane, w_oc, p);
                }
            }
        });
    }
    if let (Some(dw), true) = (dw.as_deref_mut(), three) {
        let scratch = || (Vec::new(), Vec::new());
        dw.par_chunks_mut(taps).enumerate().for_each_init(scratch, |(phases, masked), (oc, dw_oc)| {
            depthwise3x3_weight_grad(dw_oc, x, dy, oc, oc / mult, p, phases, masked);
        });
    } else if let Some(dw) = dw {
        dw.par_chunks_mut(taps).enumerate().for_each(|(oc, dw_oc)| {
            let ic = oc / mult;
            // acc[tap, ox]: the products of each tap summed over samples and rows, one
            // column per output x, then summed across x in order at the end.
            let mut acc = vec![T::ZERO; taps * wo];
            for n in 0..p.batch {
                let x_plane = &x[(n * p.in_channels + ic) * hw_in..][..hw_in];
                let dy_plane = &dy[(n * p.out_channels + oc) * ho * wo..][..ho * wo];
                depthwise_weight_grad_plane(&mut acc, dy_plane, x_plane, p);
            }
            for (d, row) in dw_oc.iter_mut().zip(acc.chunks_exact(wo)) {
                *d += row.iter().fold(T::ZERO, |a, &v| a + v);
            }
        });
    }
}

simd_dispatch!(fn depthwise_input_grad_plane<T>(dx_plane: &mut [T], dy_plane: &[T], w_oc: &[T], p: &Conv2dParams) => depthwise_input_grad_plane_body);

/// dx_plane [H, W] += the taps w_oc [kH, kW] of dy_plane [H_out, W_out], shifted back.
#[inline(always)]
pub(super) fn depthwise_input_grad_plane_body<T: Float>(
    dx_plane: &mut [T],
    dy_plane: &[T],
    w_oc: &[T],
    p: &Conv2dParams,
) {
    let (ho, wo) = (p.out_h(), p.out_w());
    for ki in 0..p.kernel_h {
        let (oy_lo, oy_hi) = valid_range(ho, p.in_h, p.stride_h, p.pad_h, ki * p.dilation_h);
        for kj in 0..p.kernel_w {
            let (ox_lo, ox_hi) = valid_range(wo, p.in_w, p.stride_w, p.pad_w, kj * p.dilation_w);
            if ox_lo >= ox_hi {
                continue;
            }
            let wv = w_oc[ki * p.kernel_w + kj];
            let base = kj * p.dilation_w;
            for oy in oy_lo..oy_hi {
                let iy = oy * p.stride_h + ki * p.dilation_h - p.pad_h;
                let dx_row = &mut dx_plane[iy * p.in_w..(iy + 1) * p.in_w];
                let dy_row = &dy_plane[oy * wo..(oy + 1) * wo];
                if p.stride_w == 1 {
                    axpy(&mut dx_row[ox_lo + base - p.pad_w..ox_hi + base - p.pad_w], wv, &dy_row[ox_lo..ox_hi]);
                } else {
                    for ox in ox_lo..ox_hi {
                        dx_row[ox * p.stride_w + base - p.pad_w] += wv * dy_row[ox];
                    }
                }
            }
        }
    }
}

simd_dispatch!(fn depthwise_weight_grad_plane<T>(acc: &mut [T], dy_plane: &[T], x_plane: &[T], p: &Conv2dParams) => depthwise_weight_grad_plane_body);

/// acc[tap, ox] += Σ_oy dy_plane[oy, ox] · x_plane[iy, ix] for each tap (kH·kW rows of
/// W_out): multiply-adds along rows, which vectorize, with no reduction inside.
#[inline(always)]
fn depthwise_weight_grad_plane_body<T: Float>(acc: &mut [T], dy_plane: &[T], x_plane: &[T], p: &Conv2dParams) {
    let (ho, wo) = (p.out_h(), p.out_w());
    for ki in 0..p.kernel_h {
        let (oy_lo, oy_hi) = valid_range(ho, p.in_h, p.stride_h, p.pad_h, ki * p.dilation_h);
        for kj in 0..p.kernel_w {
            let (ox_lo, ox_hi) = valid_range(wo, p.in_w, p.stride_w, p.pad_w, kj * p.dilation_w);
            if ox_lo >= ox_hi {
                continue;
            }
            let base = kj * p.dilation_w;
            let acc_row = &mut acc[(ki * p.kernel_w + kj) * wo..][..wo];
            for oy in oy_lo..oy_hi {
                let iy = oy * p.stride_h + ki * p.dilation_h - p.pad_h;
                let x_row = &x_plane[iy * p.in_w..(iy + 1) * p.in_w];
                let dy_row = &dy_plane[oy * wo..(oy + 1) * wo];
                if p.stride_w == 1 {
                    let x_seg = &x_row[ox_lo + base - p.pad_w..ox_hi + base - p.pad_w];
                    for ((a, &d), &v) in acc_row[ox_lo..ox_hi].iter_mut().zip(&dy_row[ox_lo..ox_hi]).zip(x_seg) {
                        *a += d * v;
                    }
                } else {
                    for ox in ox_lo..ox_hi {
                        acc_row[ox] += dy_row[ox] * x_row[ox * p.stride_w + base - p.pad_w];
                    }
                }
            }
        }
    }
}

/// y += alpha · x, elementwise over equal lengths.
#[inline(always)]
fn axpy<T: Float>(y: &mut [T], alpha: T, x: &[T]) {
    for (o, &v) in y.iter_mut().zip(x) {
        *o += alpha * v;
    }
}
