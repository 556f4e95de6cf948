//! The GEMM path of conv.rs: each sample and group lowered to one matrix product, via
//! im2col (a 1×1 stride-1 convolution needs none: the input plane already is the
//! column matrix), and its adjoint col2im for the input gradient.

use super::{deinterleave, interleave_with, valid_range, Conv2dParams};
use crate::matmul::{gemm, MatView};
use crate::simd::simd_dispatch;
use crate::{Float, GradStore, Par};
use rayon::prelude::*;

/// y = conv(x, w) + bias, the samples in parallel.
pub(super) fn forward<T: Float>(y: &mut [T], x: &[T], w: &[T], bias: Option<&[T]>, p: &Conv2dParams, par: Par) {
    let (x_per_n, y_per_n) = (x.len() / p.batch.max(1), y.len() / p.batch.max(1));
    // Samples in parallel with sequential GEMMs, or one sample with a parallel GEMM:
    // faer's product is bitwise the same either way, so results do not depend on threads.
    let inner_par = if p.batch > 1 { Par::Seq } else { par };
    // One column buffer per rayon job, reused across its samples (im2col overwrites it).
    let col_len = if p.is_pointwise() { 0 } else { p.col_rows() * p.out_h() * p.out_w() };
    y.par_chunks_mut(y_per_n.max(1)).zip(x.par_chunks(x_per_n.max(1))).for_each_init(
        || vec![T::ZERO; col_len],
        |col, (y_n, x_n)| forward_one_sample(y_n, x_n, w, bias, p, col, inner_par),
    );
}

fn forward_one_sample<T: Float>(
    y_n: &mut [T], // [C_out, H_out·W_out]
    x_n: &[T],     // [C_in, H·W]
    w: &[T],
    bias: Option<&[T]>,
    p: &Conv2dParams,
    col: &mut [T], // [Cg·kH·kW, H_out·W_out] scratch
    par: Par,
) {
    let (k, hw_out) = (p.col_rows(), p.out_h() * p.out_w());
    let (cg, cog) = (p.in_per_group(), p.out_per_group());
    for g in 0..p.groups {
        let x_g = &x_n[g * cg * p.in_h * p.in_w..(g + 1) * cg * p.in_h * p.in_w];
        let w_g = MatView::new(&w[g * cog * k..(g + 1) * cog * k], cog, k);
        let y_g = &mut y_n[g * cog * hw_out..(g + 1) * cog * hw_out];
        gemm(y_g, false, w_g, columns(col, x_g, p), T::ONE, par);
        if let Some(b) = bias {
            for (oc, plane) in y_g.chunks_exact_mut(hw_out).enumerate() {
                let b_oc = b[g * cog + oc];
                plane.iter_mut().for_each(|v| *v += b_oc);
            }
        }
    }
}

/// dx += convᵀ(dy, w) (col2im of wᵀ·dy per group) and dw += Σ_n dy_n · im2col(x_n)ᵀ.
pub(super) fn backward<T: Float>(
    dx: Option<&mut [T]>,
    dx_store: GradStore,
    dw: Option<&mut [T]>,
    dy: &[T],
    x: &[T],
    w: &[T],
    p: &Conv2dParams,
    par: Par,
) {
    let (k, hw_out) = (p.col_rows(), p.out_h() * p.out_w());
    let (cg, cog) = (p.in_per_group(), p.out_per_group());
    let (x_per_n, y_per_n) = (x.len() / p.batch.max(1), dy.len() / p.batch.max(1));
    let col_len = if p.is_pointwise() { 0 } else { k * hw_out };
    if let Some(dx) = dx {
        let inner_par = if p.batch > 1 { Par::Seq } else { par };
        // One scratch buffer per rayon job (the GEMM overwrites it for every group).
        dx.par_chunks_mut(x_per_n.max(1)).zip(dy.par_chunks(y_per_n.max(1))).for_each_init(
            || vec![T::ZERO; col_len],
            |dcol, (dx_n, dy_n)| {
                let add = dx_store == GradStore::Add;
                if !add && !p.is_pointwise() {
                    dx_n.fill(T::ZERO); // col2im adds into it
                }
                for g in 0..p.groups {
                    let dx_g = &mut dx_n[g * cg * p.in_h * p.in_w..(g + 1) * cg * p.in_h * p.in_w];
                    let w_g = MatView::new(&w[g * cog * k..(g + 1) * cog * k], cog, k);
                    let dy_g = MatView::new(&dy_n[g * cog * hw_out..(g + 1) * cog * hw_out], cog, hw_out);
                    if p.is_pointwise() {
                        gemm(dx_g, add, w_g.t(), dy_g, T::ONE, inner_par);
                    } else {
                        gemm(dcol, false, w_g.t(), dy_g, T::ONE, inner_par);
                        col2im_accumulate(dx_g, dcol, p);
                    }
                }
            },
        );
    }
    if let Some(dw) = dw {
        // dw_n = dy_n · im2col(x_n)ᵀ for every sample in parallel (sequential GEMMs),
        // then dw += Σ_n dw_n with the samples in order: the same sum for any thread
        // count. (One sample's product runs as one parallel GEMM instead.)
        if p.batch == 1 {
            let mut col = vec![T::ZERO; col_len];
            weight_grad_one_sample(dw, &mut col, &dy[..y_per_n], &x[..x_per_n], p, true, par);
        } else {
            let per_sample: Vec<Vec<T>> = x
                .par_chunks_exact(x_per_n)
                .zip(dy.par_chunks_exact(y_per_n))
                .map_init(
                    || vec![T::ZERO; col_len],
                    |col, (x_n, dy_n)| {
                        let mut dw_n = vec![T::ZERO; dw.len()];
                        weight_grad_one_sample(&mut dw_n, col, dy_n, x_n, p, false, Par::Seq);
                        dw_n
                    },
                )
                .collect();
            dw.par_chunks_mut(4096).enumerate().for_each(|(i, dst)| {
                for dw_n in &per_sample {
                    for (d, &v) in dst.iter_mut().zip(&dw_n[i * 4096..]) {
                        *d += v;
                    }
                }
            });
        }
    }
}

/// dw (+)= dy_n · im2col(x_n)ᵀ, group by group.
fn weight_grad_one_sample<T: Float>(
    dw: &mut [T],  // [C_out, C_in/groups, kH, kW]
    col: &mut [T], // [Cg·kH·kW, H_out·W_out] scratch
    dy_n: &[T],    // [C_out, H_out·W_out]
    x_n: &[T],     // [C_in, H·W]
    p: &Conv2dParams,
    accumulate: bool,
    par: Par,
) {
    let (k, hw_out) = (p.col_rows(), p.out_h() * p.out_w());
    let (cg, cog) = (p.in_per_group(), p.out_per_group());
    for g in 0..p.groups {
        let x_g = &x_n[g * cg * p.in_h * p.in_w..(g + 1) * cg * p.in_h * p.in_w];
        let dy_g = MatView::new(&dy_n[g * cog * hw_out..(g + 1) * cog * hw_out], cog, hw_out);
        let dw_g = &mut dw[g * cog * k..(g + 1) * cog * k];
        gemm(dw_g, accumulate, dy_g, columns(col, x_g, p).t(), T::ONE, par);
    }
}

/// One group's column matrix [Cg·kH·kW, H_out·W_out]: the input plane itself for a 1×1
/// stride-1 convolution, else im2col written into `col`.
fn columns<'a, T: Float>(col: &'a mut [T], x_g: &'a [T], p: &Conv2dParams) -> MatView<'a, T> {
    let (k, hw_out) = (p.col_rows(), p.out_h() * p.out_w());
    if p.is_pointwise() {
        MatView::new(x_g, k, hw_out)
    } else {
        im2col(col, x_g, p);
        MatView::new(col, k, hw_out)
    }
}

simd_dispatch!(fn im2col<T>(col: &mut [T], x_g: &[T], p: &Conv2dParams) => im2col_body);

/// col[(c·kH + ki)·kW + kj, oy·W_out + ox] = x[c, oy·sh − ph + ki·dh, ox·sw − pw + kj·dw], 0 in the padding.
///
/// With a column stride sw > 1 each input row is first split into its sw phases
/// (columns r, r + sw, r + 2·sw, … for r < sw): tap kj then reads one phase at unit
/// stride, ix = ox·sw + o with o = kj·dw − pw is element ox + ⌊o / sw⌋ of phase
/// o mod sw, so every row of col is a contiguous copy (a strided gather per element
/// before: a quarter of a strided convolution's time).
#[inline(always)]
fn im2col_body<T: Float>(
    col: &mut [T], // [Cg·kH·kW, H_out·W_out]
    x_g: &[T],     // [Cg, H, W]
    p: &Conv2dParams,
) {
    let (ho, wo) = (p.out_h(), p.out_w());
    let (sw, pw) = (p.stride_w, p.pad_w as isize);
    let phase_w = p.in_w.div_ceil(sw); // the longest phase's length (phase 0)
    let mut phases = vec![T::ZERO; if sw > 1 { sw * p.in_h * phase_w } else { 0 }]; // [sw, H, phase_w]
    let mut row = 0;
    for c in 0..p.in_per_group() {
        let plane = &x_g[c * p.in_h * p.in_w..(c + 1) * p.in_h * p.in_w];
        if sw > 1 {
            split_phases(&mut phases, plane, p.in_h, p.in_w, sw);
        }
        for ki in 0..p.kernel_h {
            let (oy_lo, oy_hi) = valid_range(ho, p.in_h, p.stride_h, p.pad_h, ki * p.dilation_h);
            for kj in 0..p.kernel_w {
                let (ox_lo, ox_hi) = valid_range(wo, p.in_w, sw, p.pad_w, kj * p.dilation_w);
                // The tap's source row: the plane's (sw = 1) or one phase's, and where ox = 0 reads in it.
                let o = (kj * p.dilation_w) as isize - pw;
                let (src_plane, src_w, shift) = if sw == 1 {
                    (plane, p.in_w, o)
                } else {
                    let r = o.rem_euclid(sw as isize) as usize;
                    (&phases[r * p.in_h * phase_w..(r + 1) * p.in_h * phase_w], phase_w, o.div_euclid(sw as isize))
                };
                let dst = &mut col[row * ho * wo..(row + 1) * ho * wo];
                for oy in 0..ho {
                    let dst_row = &mut dst[oy * wo..(oy + 1) * wo];
                    if oy < oy_lo || oy >= oy_hi || ox_lo >= ox_hi {
                        dst_row.fill(T::ZERO);
                        continue;
                    }
                    let iy = oy * p.stride_h + ki * p.dilation_h - p.pad_h;
                    let src = &src_plane[iy * src_w..(iy + 1) * src_w];
                    dst_row[..ox_lo].fill(T::ZERO);
                    dst_row[ox_hi..].fill(T::ZERO);
                    let (lo, hi) = ((ox_lo as isize + shift) as usize, (ox_hi as isize + shift) as usize);
                    dst_row[ox_lo..ox_hi].copy_from_slice(&src[lo..hi]);
                }
                row += 1;
            }
        }
    }
}

/// phases[r, iy, j] = plane[iy, j·sw + r] for j < ⌈(W − r) / sw⌉ (the rest of each phase
/// row is never read).
#[inline(always)]
fn split_phases<T: Float>(
    phases: &mut [T], // [sw, H, ⌈W / sw⌉]
    plane: &[T],      // [H, W]
    h: usize,
    w: usize,
    sw: usize,
) {
    let phase_w = w.div_ceil(sw);
    if sw == 2 {
        // Every strided convolution of ResNet50 and MobileNetV2: pairs, which vectorize.
        let (even, odd) = phases.split_at_mut(h * phase_w);
        for (iy, src) in plane.chunks_exact(w).enumerate().take(h) {
            let at = iy * phase_w..(iy + 1) * phase_w;
            deinterleave(&mut even[at.clone()], &mut odd[at], src);
        }
        return;
    }
    for (iy, src) in plane.chunks_exact(w).enumerate().take(h) {
        for r in 0..sw.min(w) {
            let dst = &mut phases[(r * h + iy) * phase_w..(r * h + iy + 1) * phase_w];
            for (d, &v) in dst.iter_mut().zip(src[r..].iter().step_by(sw)) {
                *d = v;
            }
        }
    }
}

simd_dispatch!(fn col2im_accumulate<T>(dx_g: &mut [T], dcol: &[T], p: &Conv2dParams) => col2im_accumulate_body);

/// The adjoint of im2col: dx_g[c, iy, ix] += dcol[(c·kH + ki)·kW + kj, oy·W_out + ox].
/// With a column stride sw > 1 the plane is split into its phases (as im2col reads
/// them), every row of dcol is added at unit stride into one phase, and the phases are
/// merged back: each element receives the same additions in the same order as it would
/// in place, so the bits are those of the strided loop.
#[inline(always)]
fn col2im_accumulate_body<T: Float>(
    dx_g: &mut [T], // [Cg, H, W]
    dcol: &[T],     // [Cg·kH·kW, H_out·W_out]
    p: &Conv2dParams,
) {
    let (ho, wo) = (p.out_h(), p.out_w());
    let (sw, pw) = (p.stride_w, p.pad_w as isize);
    let phase_w = p.in_w.div_ceil(sw);
    let mut phases = vec![T::ZERO; if sw > 1 { sw * p.in_h * phase_w } else { 0 }]; // [sw, H, phase_w]
    let mut row = 0;
    for c in 0..p.in_per_group() {
        let plane = &mut dx_g[c * p.in_h * p.in_w..(c + 1) * p.in_h * p.in_w];
        if sw > 1 {
            split_phases(&mut phases, plane, p.in_h, p.in_w, sw);
        }
        for ki in 0..p.kernel_h {
            let (oy_lo, oy_hi) = valid_range(ho, p.in_h, p.stride_h, p.pad_h, ki * p.dilation_h);
            for kj in 0..p.kernel_w {
                let (ox_lo, ox_hi) = valid_range(wo, p.in_w, sw, p.pad_w, kj * p.dilation_w);
                let src = &dcol[row * ho * wo..(row + 1) * ho * wo];
                row += 1;
                if ox_lo >= ox_hi {
                    continue;
                }
                let o = (kj * p.dilation_w) as isize - pw;
                let (dst_plane, dst_w, shift): (&mut [T], usize, isize) = if sw == 1 {
                    (&mut *plane, p.in_w, o)
                } else {
                    let r = o.rem_euclid(sw as isize) as usize;
                    (&mut phases[r * p.in_h * phase_w..(r + 1) * p.in_h * phase_w], phase_w, o.div_euclid(sw as isize))
                };
                let (lo, hi) = ((ox_lo as isize + shift) as usize, (ox_hi as isize + shift) as usize);
                for oy in oy_lo..oy_hi {
                    let iy = oy * p.stride_h + ki * p.dilation_h - p.pad_h;
                    let d = &mut dst_plane[iy * dst_w + lo..iy * dst_w + hi];
                    for (o, &v) in d.iter_mut().zip(&src[oy * wo + ox_lo..oy * wo + ox_hi]) {
                        *o += v;
                    }
                }
            }
        }
        if sw > 1 {
            merge_phases(plane, &phases, p.in_h, p.in_w, sw);
        }
    }
}

/// The inverse of [`split_phases`]: plane[iy, j·sw + r] = phases[r, iy, j].
#[inline(always)]
fn merge_phases<T: Float>(
    plane: &mut [T], // [H, W]
    phases: &[T],    // [sw, H, ⌈W / sw⌉]
    h: usize,
    w: usize,
    sw: usize,
) {
    let phase_w = w.div_ceil(sw);
    if sw == 2 {
        let (even, odd) = phases.split_at(h * phase_w);
        for (iy, dst) in plane.chunks_exact_mut(w).enumerate().take(h) {
            let at = iy * phase_w..(iy + 1) * phase_w;
            interleave_with(dst, &even[at.clone()], &odd[at], |_, v| v);
        }
        return;
    }
    for (iy, dst) in plane.chunks_exact_mut(w).enumerate().take(h) {
        for r in 0..sw.min(w) {
            let src = &phases[(r * h + iy) * phase_w..(r * h + iy + 1) * phase_w];
            for (d, &v) in dst[r..].iter_mut().step_by(sw).zip(src) {
                *d = v;
            }
        }
    }
}
