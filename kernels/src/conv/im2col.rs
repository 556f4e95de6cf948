//! The GEMM path of conv.rs: each sample and group lowered to one matrix product, via
//! im2col (a 1×1 stride-1 convolution needs none: the input plane already is the
//! column matrix), and its adjoint col2im for the input gradient.

use super::{deinterleave, interleave_merging, valid_range, Conv2dParams, Epilogue};
use crate::matmul::{gemm, gemm_then, MatView};
use crate::simd::simd_dispatch;
use crate::{Float, GradStore, Par};
use rayon::prelude::*;
use std::ops::Range;

/// y = conv(x, w) + bias: the samples in parallel, or (where a sample's column matrix
/// is larger than [`BAND_VALUES`]) bands of its output rows in parallel.
/// With an epilogue, each part of y gets it right after the product writes it.
pub(super) fn forward<T: Float>(
    y: &mut [T],
    x: &[T],
    w: &[T],
    bias: Option<&[T]>,
    p: &Conv2dParams,
    par: Par,
    epilogue: Option<&Epilogue<'_, T>>,
) {
    let rows = band_rows(p);
    if rows < p.out_h() {
        return forward_in_bands(y, x, w, bias, p, rows, epilogue);
    }
    let (x_per_n, y_per_n) = (x.len() / p.batch.max(1), y.len() / p.batch.max(1));
    // Samples in parallel with sequential GEMMs, or one sample with a parallel GEMM:
    // faer's product is bitwise the same either way, so results do not depend on threads.
    let inner_par = if p.batch > 1 { Par::Seq } else { par };
    // One column buffer per rayon job, reused across its samples (im2col overwrites it).
    let col_len = if p.is_pointwise() { 0 } else { p.col_rows() * p.out_h() * p.out_w() };
    y.par_chunks_mut(y_per_n.max(1)).zip(x.par_chunks(x_per_n.max(1))).enumerate().for_each_init(
        || vec![T::ZERO; col_len],
        |col, (n, (y_n, x_n))| forward_one_sample(y_n, x_n, w, (bias, epilogue), n, p, col, inner_par),
    );
}

/// Sample n's output; the bias, then the epilogue, on each band of rows `gemm_then`
/// hands back.
#[allow(clippy::too_many_arguments)]
fn forward_one_sample<T: Float>(
    y_n: &mut [T], // [C_out, H_out·W_out]
    x_n: &[T],     // [C_in, H·W]
    w: &[T],
    (bias, epilogue): (Option<&[T]>, Option<&Epilogue<'_, T>>),
    n: usize,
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
        let finish = |row: usize, first: usize, values: &mut [T]| {
            let oc = g * cog + row;
            if let Some(b) = bias {
                values.iter_mut().for_each(|v| *v += b[oc]);
            }
            if let Some(e) = epilogue {
                e.apply(values, n * p.out_channels + oc, first, hw_out, p.out_channels);
            }
        };
        let cols = columns(col, x_g, p, 0..p.out_h(), par);
        if bias.is_none() && epilogue.is_none() {
            gemm(y_g, false, w_g, cols, T::ONE, par);
        } else {
            gemm_then(y_g, w_g, cols, T::ONE, par, &finish);
        }
    }
}

/// Values of a band's column matrix: bands of this size stay in a core's L2 cache
/// between im2col writing them and the GEMM reading them (a whole ResNet50 stem's at
/// 180×320 is 8.5 MB, written to memory and read back). The size was measured on the
/// stem (docs/performance.md).
const BAND_VALUES: usize = 1 << 17;
/// Columns a band has at least, so that the GEMM's packing of w (C_out × K) is spread
/// over enough work (measured on the stem: docs/performance.md).
const MIN_BAND_COLUMNS: usize = 768;

/// Output rows per band of the forward (H_out when a sample goes through whole), the
/// bands as even as whole rows allow. They depend on the shape only.
pub(super) fn band_rows(p: &Conv2dParams) -> usize {
    let (k, ho, wo) = (p.col_rows(), p.out_h(), p.out_w().max(1));
    if p.is_pointwise() || k * ho * wo <= BAND_VALUES {
        return ho;
    }
    let rows = (BAND_VALUES / (k * wo)).max(MIN_BAND_COLUMNS.div_ceil(wo)).clamp(1, ho);
    ho.div_ceil(ho.div_ceil(rows))
}

/// The forward in bands of `rows` output rows: every (sample, band) is one job of
/// im2col into a column buffer that stays in cache, a sequential GEMM into a buffer
/// [C_out/groups, band] and a copy (+ bias) into y's rows. Each job's result depends on
/// its band alone, so the bits do not depend on the threads.
fn forward_in_bands<T: Float>(
    y: &mut [T],
    x: &[T],
    w: &[T],
    bias: Option<&[T]>,
    p: &Conv2dParams,
    rows: usize,
    epilogue: Option<&Epilogue<'_, T>>,
) {
    let (k, ho, wo) = (p.col_rows(), p.out_h(), p.out_w());
    let (cg, cog) = (p.in_per_group(), p.out_per_group());
    let (x_per_n, bands) = (p.in_channels * p.in_h * p.in_w, ho.div_ceil(rows));
    // Job (n, b) owns band b's columns of every output row of sample n.
    let mut jobs: Vec<Vec<&mut [T]>> = (0..p.batch * bands).map(|_| Vec::with_capacity(p.out_channels)).collect();
    for (row, plane) in y.chunks_exact_mut(ho * wo).enumerate() {
        let n = row / p.out_channels;
        for (b, part) in plane.chunks_mut(rows * wo).enumerate() {
            jobs[n * bands + b].push(part);
        }
    }
    let scratch = || (vec![T::ZERO; k * rows * wo], vec![T::ZERO; cog * rows * wo]);
    jobs.into_par_iter().enumerate().for_each_init(scratch, |(col, out), (job, mut y_band)| {
        let (n, b) = (job / bands, job % bands);
        let oys = b * rows..((b + 1) * rows).min(ho);
        let cols = oys.len() * wo;
        let (col, out) = (&mut col[..k * cols], &mut out[..cog * cols]);
        for g in 0..p.groups {
            let x_g = &x[n * x_per_n + g * cg * p.in_h * p.in_w..][..cg * p.in_h * p.in_w];
            im2col(col, x_g, p, oys.clone());
            let w_g = MatView::new(&w[g * cog * k..(g + 1) * cog * k], cog, k);
            gemm(out, false, w_g, MatView::new(col, k, cols), T::ONE, Par::Seq);
            for (oc, (dst, src)) in y_band[g * cog..(g + 1) * cog].iter_mut().zip(out.chunks_exact(cols)).enumerate() {
                match bias {
                    Some(bias) => dst.iter_mut().zip(src).for_each(|(d, &s)| *d = s + bias[g * cog + oc]),
                    None => dst.copy_from_slice(src),
                }
                if let Some(e) = epilogue {
                    e.apply(dst, n * p.out_channels + g * cog + oc, b * rows * wo, ho * wo, p.out_channels);
                }
            }
        }
    });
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
        weight_gradient(dw, dy, x, p, par);
    }
}

/// dw += Σ_n dy_n · im2col(x_n)ᵀ. Several samples, where dw has at least
/// [`ROW_BAND_VALUES`] values: the samples in order, each sample's product (band after
/// band where the forward goes in bands) as bands of dw's rows in parallel, each band a
/// sequential GEMM adding into dw. Several samples with a smaller dw: every sample's dw_n
/// in parallel, then dw += Σ_n dw_n with the samples in order (a large dw so made cost
/// a zeroed, a written and a read dw per sample). One sample: one parallel GEMM into dw, or where it goes in
/// bands, the bands' products in parallel and then their sum in order. Which way is
/// fixed by the shape, so the sums are the same for any thread count.
fn weight_gradient<T: Float>(dw: &mut [T], dy: &[T], x: &[T], p: &Conv2dParams, par: Par) {
    let (x_per_n, y_per_n) = (x.len() / p.batch.max(1), dy.len() / p.batch.max(1));
    let k = p.col_rows();
    let (rows, ho, wo, dw_len) = (band_rows(p), p.out_h(), p.out_w(), dw.len());
    let bands: Vec<Range<usize>> = (0..ho).step_by(rows.max(1)).map(|oy| oy..(oy + rows).min(ho)).collect();
    let band_len = if p.is_pointwise() { 0 } else { k * rows * wo };
    let dw_rows = weight_grad_row_band(p);
    if p.batch > 1 && dw_rows < p.out_per_group() {
        let mut col = vec![T::ZERO; band_len];
        for (x_n, dy_n) in x.chunks_exact(x_per_n).zip(dy.chunks_exact(y_per_n)) {
            for oys in &bands {
                weight_grad_band(dw, &mut col, dy_n, x_n, p, oys.clone(), dw_rows, true, par);
            }
        }
        return;
    }
    if p.batch == 1 && bands.len() <= 1 {
        let mut col = vec![T::ZERO; band_len];
        weight_grad_band(dw, &mut col, dy, x, p, 0..ho, dw_rows, true, par);
        return;
    }
    let partials: Vec<Vec<T>> = if p.batch == 1 {
        bands
            .par_iter()
            .map_init(
                || vec![T::ZERO; band_len],
                |col, oys| {
                    let mut part = vec![T::ZERO; dw_len];
                    weight_grad_band(&mut part, col, dy, x, p, oys.clone(), dw_rows, false, Par::Seq);
                    part
                },
            )
            .collect()
    } else {
        x.par_chunks_exact(x_per_n)
            .zip(dy.par_chunks_exact(y_per_n))
            .map_init(
                || vec![T::ZERO; band_len],
                |col, (x_n, dy_n)| {
                    let mut dw_n = vec![T::ZERO; dw_len];
                    for (i, oys) in bands.iter().enumerate() {
                        weight_grad_band(&mut dw_n, col, dy_n, x_n, p, oys.clone(), dw_rows, i > 0, Par::Seq);
                    }
                    dw_n
                },
            )
            .collect()
    };
    dw.par_chunks_mut(4096).enumerate().for_each(|(i, dst)| {
        for part in &partials {
            for (d, &v) in dst.iter_mut().zip(&part[i * 4096..]) {
                *d += v;
            }
        }
    });
}

/// dw at least this large, from maps of at most this many output positions, goes by
/// bands of its rows (`weight_gradient`): the per-sample dw_n cost three passes over dw
/// per sample against a product of H_out·W_out multiply-adds per value of dw: faster
/// on small maps, even at 240 positions, slower at 920 (measured on ResNet50's
/// convolutions: docs/performance.md).
const ROW_BAND_VALUES: usize = 1 << 16;
const ROW_BAND_MAX_POSITIONS: usize = 128;
/// Rows of dw per band: at least 64 (faer's micro-kernels are 96 and 64 rows tall), at
/// most 8 bands. All of a group's rows (no bands) where the per-sample dw_n go instead.
pub(super) fn weight_grad_row_band(p: &Conv2dParams) -> usize {
    let cog = p.out_per_group();
    if p.batch == 1 || p.w_len() < ROW_BAND_VALUES || p.out_h() * p.out_w() > ROW_BAND_MAX_POSITIONS {
        return cog;
    }
    cog.div_ceil((cog / 64).clamp(1, 8))
}

/// dw (+)= dy_n[:, band] · im2col(x_n)[:, band]ᵀ for the output rows `oys`, group by
/// group: one GEMM per group (parallel as `par` says) where `dw_rows` covers a group's
/// rows, else bands of `dw_rows` rows in parallel, each a sequential GEMM. The band's
/// im2col runs in parallel blocks of channels when `par` is parallel.
fn weight_grad_band<T: Float>(
    dw: &mut [T],  // [C_out, C_in/groups, kH, kW]
    col: &mut [T], // [Cg·kH·kW, |oys|·W_out] scratch
    dy_n: &[T],    // [C_out, H_out·W_out]
    x_n: &[T],     // [C_in, H·W]
    p: &Conv2dParams,
    oys: Range<usize>,
    dw_rows: usize,
    accumulate: bool,
    par: Par,
) {
    let (k, hw_out, wo) = (p.col_rows(), p.out_h() * p.out_w(), p.out_w());
    let (cg, cog, cols) = (p.in_per_group(), p.out_per_group(), oys.len() * wo);
    for g in 0..p.groups {
        let x_g = &x_n[g * cg * p.in_h * p.in_w..(g + 1) * cg * p.in_h * p.in_w];
        let col_g = columns(col, x_g, p, oys.clone(), par);
        let dw_g = &mut dw[g * cog * k..(g + 1) * cog * k];
        let band = |(j, dw_b): (usize, &mut [T]), par: Par| {
            let (first, count) = (g * cog + j * dw_rows, dw_b.len() / k);
            let dy_b =
                MatView::columns(&dy_n[first * hw_out..(first + count) * hw_out], count, hw_out, oys.start * wo, cols);
            gemm(dw_b, accumulate, dy_b, col_g.t(), T::ONE, par);
        };
        if dw_rows >= cog {
            band((0, dw_g), par);
            continue;
        }
        match par {
            Par::Rayon(_) => dw_g.par_chunks_mut(dw_rows * k).enumerate().for_each(|b| band(b, Par::Seq)),
            Par::Seq => dw_g.chunks_mut(dw_rows * k).enumerate().for_each(|b| band(b, Par::Seq)),
        }
    }
}

/// One group's column matrix for the output rows `oys`, [Cg·kH·kW, |oys|·W_out]: the
/// input plane itself for a 1×1 stride-1 convolution (all rows), else im2col written
/// into `col` (blocks of channels in parallel when `par` is: one sample's GEMM runs on
/// every thread, and its im2col should too).
fn columns<'a, T: Float>(
    col: &'a mut [T],
    x_g: &'a [T],
    p: &Conv2dParams,
    oys: Range<usize>,
    par: Par,
) -> MatView<'a, T> {
    let (k, cols) = (p.col_rows(), oys.len() * p.out_w());
    if p.is_pointwise() {
        debug_assert_eq!(oys, 0..p.out_h(), "a pointwise convolution goes whole");
        return MatView::new(x_g, k, cols);
    }
    let (cg, plane, taps) = (p.in_per_group(), p.in_h * p.in_w, p.kernel_h * p.kernel_w);
    let col = &mut col[..k * cols];
    if matches!(par, Par::Rayon(_)) && cg >= 2 * IM2COL_CHANNELS {
        col.par_chunks_mut(IM2COL_CHANNELS * taps * cols).zip(x_g.par_chunks(IM2COL_CHANNELS * plane)).for_each(
            |(col, x)| {
                let block = Conv2dParams { in_channels: x.len() / plane, groups: 1, ..*p };
                im2col(col, x, &block, oys.clone());
            },
        );
    } else {
        im2col(col, x_g, p, oys);
    }
    MatView::new(col, k, cols)
}

/// Input channels per parallel job of one sample's im2col.
const IM2COL_CHANNELS: usize = 16;

simd_dispatch!(fn im2col<T>(col: &mut [T], x_g: &[T], p: &Conv2dParams, oys: Range<usize>) => im2col_body);

/// col[(c·kH + ki)·kW + kj, (oy − oy₀)·W_out + ox] = x[c, oy·sh − ph + ki·dh, ox·sw − pw + kj·dw]
/// for the output rows oy in `oys` = oy₀…, 0 in the padding.
///
/// With a column stride sw > 1 each input row is first split into its sw phases
/// (columns r, r + sw, r + 2·sw, … for r < sw): tap kj then reads one phase at unit
/// stride, ix = ox·sw + o with o = kj·dw − pw is element ox + ⌊o / sw⌋ of phase
/// o mod sw, so every row of col is a contiguous copy (a strided gather per element
/// before: a quarter of a strided convolution's time).
#[inline(always)]
fn im2col_body<T: Float>(
    col: &mut [T], // [Cg·kH·kW, |oys|·W_out]
    x_g: &[T],     // [Cg, H, W]
    p: &Conv2dParams,
    oys: Range<usize>,
) {
    let (ho, wo, band) = (p.out_h(), p.out_w(), oys.len());
    // The input rows the band reads (the phases need only those).
    let iy_lo = (oys.start * p.stride_h).saturating_sub(p.pad_h).min(p.in_h);
    let iy_hi = ((oys.end.max(1) - 1) * p.stride_h + (p.kernel_h - 1) * p.dilation_h + 1).saturating_sub(p.pad_h);
    let iys = iy_lo..iy_hi.clamp(iy_lo, p.in_h);
    let (sw, pw) = (p.stride_w, p.pad_w as isize);
    let phase_w = p.in_w.div_ceil(sw); // the longest phase's length (phase 0)
    let nrows = iys.len();
    let mut phases = vec![T::ZERO; if sw > 1 { sw * nrows * phase_w } else { 0 }]; // [sw, |iys|, phase_w]
    let mut row = 0;
    for c in 0..p.in_per_group() {
        let plane = &x_g[c * p.in_h * p.in_w..(c + 1) * p.in_h * p.in_w];
        if sw > 1 {
            split_phases(&mut phases, plane, p.in_w, sw, iys.clone());
        }
        for ki in 0..p.kernel_h {
            let (oy_lo, oy_hi) = valid_range(ho, p.in_h, p.stride_h, p.pad_h, ki * p.dilation_h);
            for kj in 0..p.kernel_w {
                let (ox_lo, ox_hi) = valid_range(wo, p.in_w, sw, p.pad_w, kj * p.dilation_w);
                // The tap's source rows: the plane's (sw = 1) or one phase's (from row iys.start),
                // and where ox = 0 reads in them.
                let o = (kj * p.dilation_w) as isize - pw;
                let (src_plane, src_w, first, shift) = if sw == 1 {
                    (plane, p.in_w, 0, o)
                } else {
                    let r = o.rem_euclid(sw as isize) as usize;
                    let phase = &phases[r * nrows * phase_w..(r + 1) * nrows * phase_w];
                    (phase, phase_w, iys.start, o.div_euclid(sw as isize))
                };
                let dst = &mut col[row * band * wo..(row + 1) * band * wo];
                for oy in oys.clone() {
                    let dst_row = &mut dst[(oy - oys.start) * wo..(oy - oys.start + 1) * wo];
                    if oy < oy_lo || oy >= oy_hi || ox_lo >= ox_hi {
                        dst_row.fill(T::ZERO);
                        continue;
                    }
                    let iy = oy * p.stride_h + ki * p.dilation_h - p.pad_h - first;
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

/// phases[r, iy − iys.start, j] = plane[iy, j·sw + r] for j < ⌈(W − r) / sw⌉ and iy in
/// `iys` (the rest of each phase row is never read).
#[inline(always)]
fn split_phases<T: Float>(
    phases: &mut [T], // [sw, |iys|, ⌈W / sw⌉]
    plane: &[T],      // [H, W]
    w: usize,
    sw: usize,
    iys: Range<usize>,
) {
    let (phase_w, h) = (w.div_ceil(sw), iys.len());
    let first = iys.start;
    let rows = || plane.chunks_exact(w).enumerate().take(iys.end).skip(first).map(|(iy, src)| (iy - first, src));
    if sw == 2 {
        // Every strided convolution of ResNet50 and MobileNetV2: pairs, which vectorize.
        let (even, odd) = phases.split_at_mut(h * phase_w);
        for (iy, src) in rows() {
            let at = iy * phase_w..(iy + 1) * phase_w;
            deinterleave(&mut even[at.clone()], &mut odd[at], src);
        }
        return;
    }
    for (iy, src) in rows() {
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
            split_phases(&mut phases, plane, p.in_w, sw, 0..p.in_h);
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
            interleave_merging(dst, &even[at.clone()], &odd[at], |_, v| v);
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
