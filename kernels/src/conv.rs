//! 2-D convolution, PyTorch's `nn.Conv2d` (cross-correlation), NCHW.
//!
//! Three kernels compute the same function:
//! - [`conv2d_forward`] / [`conv2d_backward`]: the fast path. Depthwise convolutions
//!   (groups == in_channels) use a direct kernel; all others lower each sample and
//!   group to one GEMM, via im2col (a 1×1 stride-1 convolution needs no im2col: the
//!   input plane already is the column matrix).
//! - [`conv2d_naive_forward`] / [`conv2d_naive_backward`]: seven plain loops, the
//!   reference the tests hold the fast path to.
//!
//! Index map (shared by all three): output (n, oc, oy, ox) reads input
//! (n, g·Cg + c, oy·sh − ph + ki·dh, ox·sw − pw + kj·dw) with weight (oc, c, ki, kj),
//! g = oc / Cog, where Cg = C_in / groups and Cog = C_out / groups. Taps that fall
//! in the padding read zero.

use crate::matmul::{gemm, MatView};
use crate::simd::simd_dispatch;
use crate::{Float, Par};
use rayon::prelude::*;

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Conv2dParams {
    pub batch: usize,
    pub in_channels: usize,
    pub in_h: usize,
    pub in_w: usize,
    pub out_channels: usize,
    pub kernel_h: usize,
    pub kernel_w: usize,
    pub stride_h: usize,
    pub stride_w: usize,
    pub pad_h: usize,
    pub pad_w: usize,
    pub dilation_h: usize,
    pub dilation_w: usize,
    pub groups: usize,
}

impl Conv2dParams {
    /// A square convolution: kernel k, stride s, padding pad, no dilation, one group.
    pub fn square(
        batch: usize,
        in_channels: usize,
        in_h: usize,
        in_w: usize,
        out_channels: usize,
        k: usize,
        s: usize,
        pad: usize,
    ) -> Self {
        Conv2dParams {
            batch,
            in_channels,
            in_h,
            in_w,
            out_channels,
            kernel_h: k,
            kernel_w: k,
            stride_h: s,
            stride_w: s,
            pad_h: pad,
            pad_w: pad,
            dilation_h: 1,
            dilation_w: 1,
            groups: 1,
        }
    }
    pub fn out_h(&self) -> usize {
        out_len(self.in_h, self.kernel_h, self.stride_h, self.pad_h, self.dilation_h)
    }
    pub fn out_w(&self) -> usize {
        out_len(self.in_w, self.kernel_w, self.stride_w, self.pad_w, self.dilation_w)
    }
    pub fn in_per_group(&self) -> usize {
        self.in_channels / self.groups
    }
    pub fn out_per_group(&self) -> usize {
        self.out_channels / self.groups
    }
    /// Rows of the im2col matrix: Cg · kh · kw.
    pub fn col_rows(&self) -> usize {
        self.in_per_group() * self.kernel_h * self.kernel_w
    }
    pub fn x_len(&self) -> usize {
        self.batch * self.in_channels * self.in_h * self.in_w
    }
    pub fn y_len(&self) -> usize {
        self.batch * self.out_channels * self.out_h() * self.out_w()
    }
    pub fn w_len(&self) -> usize {
        self.out_channels * self.col_rows()
    }
    /// Depthwise: one input channel per group (each output channel sees one input channel).
    pub fn is_depthwise(&self) -> bool {
        self.groups == self.in_channels && self.groups > 1
    }
    /// 1×1, stride 1, no padding: the input plane is its own im2col matrix.
    pub fn is_pointwise(&self) -> bool {
        self.kernel_h == 1
            && self.kernel_w == 1
            && self.stride_h == 1
            && self.stride_w == 1
            && self.pad_h == 0
            && self.pad_w == 0
    }
    /// Why these sizes do not describe a convolution, if they do not.
    pub fn validate(&self) -> Result<(), String> {
        let positive = [
            ("in_channels", self.in_channels),
            ("out_channels", self.out_channels),
            ("kernel_h", self.kernel_h),
            ("kernel_w", self.kernel_w),
            ("stride_h", self.stride_h),
            ("stride_w", self.stride_w),
            ("dilation_h", self.dilation_h),
            ("dilation_w", self.dilation_w),
            ("groups", self.groups),
        ];
        for (name, v) in positive {
            if v == 0 {
                return Err(format!("conv2d: {name} must be positive"));
            }
        }
        if !self.in_channels.is_multiple_of(self.groups) || !self.out_channels.is_multiple_of(self.groups) {
            return Err(format!(
                "conv2d: groups {} must divide in_channels {} and out_channels {}",
                self.groups, self.in_channels, self.out_channels
            ));
        }
        let span_h = self.dilation_h * (self.kernel_h - 1) + 1;
        let span_w = self.dilation_w * (self.kernel_w - 1) + 1;
        if self.in_h + 2 * self.pad_h < span_h || self.in_w + 2 * self.pad_w < span_w {
            return Err(format!(
                "conv2d: the padded input {}×{} is smaller than the dilated kernel {}×{}",
                self.in_h + 2 * self.pad_h,
                self.in_w + 2 * self.pad_w,
                span_h,
                span_w
            ));
        }
        Ok(())
    }
    fn check_lengths(&self, y: usize, x: usize, w: usize) {
        if let Err(e) = self.validate() {
            panic!("{e}");
        }
        assert_eq!(x, self.x_len(), "conv2d: x is not [N, C_in, H, W]");
        assert_eq!(y, self.y_len(), "conv2d: y is not [N, C_out, H_out, W_out]");
        assert_eq!(w, self.w_len(), "conv2d: w is not [C_out, C_in/groups, kH, kW]");
    }
}

/// Output length of a convolution or pooling window along one axis.
pub fn out_len(input: usize, kernel: usize, stride: usize, pad: usize, dilation: usize) -> usize {
    (input + 2 * pad - dilation * (kernel - 1) - 1) / stride + 1
}

/// The outputs o in [lo, hi) whose tap `o·stride − pad + offset` lands inside [0, input).
#[inline]
pub(crate) fn valid_range(out: usize, input: usize, stride: usize, pad: usize, offset: usize) -> (usize, usize) {
    // o·stride + offset ≥ pad  ⇔  o ≥ ceil((pad − offset) / stride)
    let lo = if offset >= pad { 0 } else { (pad - offset).div_ceil(stride) };
    // o·stride + offset − pad ≤ input − 1  ⇔  o ≤ floor((input − 1 + pad − offset) / stride)
    let hi = if input + pad < offset + 1 { 0 } else { (input - 1 + pad - offset) / stride + 1 };
    (lo.min(out), hi.min(out).max(lo.min(out)))
}

/// y = conv(x, w) + bias
pub fn conv2d_forward<T: Float>(
    y: &mut [T],        // [N, C_out, H_out, W_out]
    x: &[T],            // [N, C_in, H, W]
    w: &[T],            // [C_out, C_in/groups, kH, kW]
    bias: Option<&[T]>, // [C_out]
    p: &Conv2dParams,
    par: Par,
) {
    p.check_lengths(y.len(), x.len(), w.len());
    if p.is_depthwise() {
        return depthwise_forward(y, x, w, bias, p);
    }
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

/// dx += convᵀ(dy, w);  dw += Σ_n dy_n · im2col(x_n)ᵀ;  dbias += Σ_{n,y,x} dy
pub fn conv2d_backward<T: Float>(
    dx: Option<&mut [T]>, // [N, C_in, H, W]
    dw: Option<&mut [T]>, // [C_out, C_in/groups, kH, kW]
    db: Option<&mut [T]>, // [C_out]
    dy: &[T],             // [N, C_out, H_out, W_out]
    x: &[T],              // [N, C_in, H, W]
    w: &[T],              // [C_out, C_in/groups, kH, kW]
    p: &Conv2dParams,
    par: Par,
) {
    p.check_lengths(dy.len(), x.len(), w.len());
    if let Some(db) = db {
        bias_backward(db, dy, p);
    }
    if p.is_depthwise() {
        return depthwise_backward(dx, dw, dy, x, w, p);
    }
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
                for g in 0..p.groups {
                    let dx_g = &mut dx_n[g * cg * p.in_h * p.in_w..(g + 1) * cg * p.in_h * p.in_w];
                    let w_g = MatView::new(&w[g * cog * k..(g + 1) * cog * k], cog, k);
                    let dy_g = MatView::new(&dy_n[g * cog * hw_out..(g + 1) * cog * hw_out], cog, hw_out);
                    if p.is_pointwise() {
                        gemm(dx_g, true, w_g.t(), dy_g, T::ONE, inner_par);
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

/// dbias[oc] += Σ_n Σ_{oy,ox} dy[n, oc, oy, ox], channels in parallel, samples in order.
fn bias_backward<T: Float>(db: &mut [T], dy: &[T], p: &Conv2dParams) {
    let hw_out = p.out_h() * p.out_w();
    db.par_iter_mut().enumerate().for_each(|(oc, g)| {
        for n in 0..p.batch {
            let start = (n * p.out_channels + oc) * hw_out;
            let mut s = T::ZERO;
            for &v in &dy[start..start + hw_out] {
                s += v;
            }
            *g += s;
        }
    });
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

/// col[(c·kH + ki)·kW + kj, oy·W_out + ox] = x[c, oy·sh − ph + ki·dh, ox·sw − pw + kj·dw], 0 in the padding.
fn im2col<T: Float>(
    col: &mut [T], // [Cg·kH·kW, H_out·W_out]
    x_g: &[T],     // [Cg, H, W]
    p: &Conv2dParams,
) {
    let (ho, wo) = (p.out_h(), p.out_w());
    let mut row = 0;
    for c in 0..p.in_per_group() {
        let plane = &x_g[c * p.in_h * p.in_w..(c + 1) * p.in_h * p.in_w];
        for ki in 0..p.kernel_h {
            let (oy_lo, oy_hi) = valid_range(ho, p.in_h, p.stride_h, p.pad_h, ki * p.dilation_h);
            for kj in 0..p.kernel_w {
                let (ox_lo, ox_hi) = valid_range(wo, p.in_w, p.stride_w, p.pad_w, kj * p.dilation_w);
                let dst = &mut col[row * ho * wo..(row + 1) * ho * wo];
                for oy in 0..ho {
                    let dst_row = &mut dst[oy * wo..(oy + 1) * wo];
                    if oy < oy_lo || oy >= oy_hi {
                        dst_row.fill(T::ZERO);
                        continue;
                    }
                    let iy = oy * p.stride_h + ki * p.dilation_h - p.pad_h;
                    let src = &plane[iy * p.in_w..(iy + 1) * p.in_w];
                    dst_row[..ox_lo].fill(T::ZERO);
                    dst_row[ox_hi..].fill(T::ZERO);
                    let base = kj * p.dilation_w; // ix = ox·sw + base − pw
                    if ox_lo >= ox_hi {
                        continue;
                    }
                    if p.stride_w == 1 {
                        dst_row[ox_lo..ox_hi].copy_from_slice(&src[ox_lo + base - p.pad_w..ox_hi + base - p.pad_w]);
                    } else {
                        for ox in ox_lo..ox_hi {
                            dst_row[ox] = src[ox * p.stride_w + base - p.pad_w];
                        }
                    }
                }
                row += 1;
            }
        }
    }
}

simd_dispatch!(fn col2im_accumulate<T>(dx_g: &mut [T], dcol: &[T], p: &Conv2dParams) => col2im_accumulate_body);

/// The adjoint of im2col: dx_g[c, iy, ix] += dcol[(c·kH + ki)·kW + kj, oy·W_out + ox].
#[inline(always)]
fn col2im_accumulate_body<T: Float>(
    dx_g: &mut [T], // [Cg, H, W]
    dcol: &[T],     // [Cg·kH·kW, H_out·W_out]
    p: &Conv2dParams,
) {
    let (ho, wo) = (p.out_h(), p.out_w());
    let mut row = 0;
    for c in 0..p.in_per_group() {
        let plane = &mut dx_g[c * p.in_h * p.in_w..(c + 1) * p.in_h * p.in_w];
        for ki in 0..p.kernel_h {
            let (oy_lo, oy_hi) = valid_range(ho, p.in_h, p.stride_h, p.pad_h, ki * p.dilation_h);
            for kj in 0..p.kernel_w {
                let (ox_lo, ox_hi) = valid_range(wo, p.in_w, p.stride_w, p.pad_w, kj * p.dilation_w);
                let src = &dcol[row * ho * wo..(row + 1) * ho * wo];
                for oy in oy_lo..oy_hi {
                    let iy = oy * p.stride_h + ki * p.dilation_h - p.pad_h;
                    let dst = &mut plane[iy * p.in_w..(iy + 1) * p.in_w];
                    let base = kj * p.dilation_w;
                    if ox_lo >= ox_hi {
                        continue;
                    }
                    if p.stride_w == 1 {
                        let (d, s) = (
                            &mut dst[ox_lo + base - p.pad_w..ox_hi + base - p.pad_w],
                            &src[oy * wo + ox_lo..oy * wo + ox_hi],
                        );
                        for (o, &v) in d.iter_mut().zip(s) {
                            *o += v;
                        }
                    } else {
                        for ox in ox_lo..ox_hi {
                            dst[ox * p.stride_w + base - p.pad_w] += src[oy * wo + ox];
                        }
                    }
                }
                row += 1;
            }
        }
    }
}

/// Depthwise forward, direct: y[n, oc] = b[oc] + Σ_{ki,kj} w[oc, 0, ki, kj] · x[n, oc / mult] shifted,
/// where mult = C_out / C_in. Output planes in parallel; the inner loop runs over a row
/// of valid outputs with no bounds tests.
fn depthwise_forward<T: Float>(
    y: &mut [T],        // [N, C_out, H_out, W_out]
    x: &[T],            // [N, C_in, H, W]
    w: &[T],            // [C_out, 1, kH, kW]
    bias: Option<&[T]>, // [C_out]
    p: &Conv2dParams,
) {
    let (ho, wo) = (p.out_h(), p.out_w());
    let (hw_in, taps) = (p.in_h * p.in_w, p.kernel_h * p.kernel_w);
    let mult = p.out_per_group();
    y.par_chunks_mut(ho * wo).enumerate().for_each(|(plane_idx, y_plane)| {
        let (n, oc) = (plane_idx / p.out_channels, plane_idx % p.out_channels);
        let ic = oc / mult;
        let x_plane = &x[(n * p.in_channels + ic) * hw_in..][..hw_in];
        let w_oc = &w[oc * taps..(oc + 1) * taps];
        depthwise_forward_plane(y_plane, x_plane, w_oc, bias.map_or(T::ZERO, |b| b[oc]), p);
    });
}

simd_dispatch!(fn depthwise_forward_plane<T>(y_plane: &mut [T], x_plane: &[T], w_oc: &[T], bias: T, p: &Conv2dParams) => depthwise_forward_plane_body);

/// One output plane: y_plane [H_out, W_out] from x_plane [H, W] and w_oc [kH, kW].
///
/// This and the two backward plane kernels below walk the same taps and rows, each
/// written out: one walker taking a closure was measured 2× slower (the row loops inside
/// the closure no longer vectorized).
#[inline(always)]
fn depthwise_forward_plane_body<T: Float>(y_plane: &mut [T], x_plane: &[T], w_oc: &[T], bias: T, p: &Conv2dParams) {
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
fn depthwise_backward<T: Float>(
    dx: Option<&mut [T]>, // [N, C_in, H, W]
    dw: Option<&mut [T]>, // [C_out, 1, kH, kW]
    dy: &[T],             // [N, C_out, H_out, W_out]
    x: &[T],              // [N, C_in, H, W]
    w: &[T],              // [C_out, 1, kH, kW]
    p: &Conv2dParams,
) {
    let (ho, wo) = (p.out_h(), p.out_w());
    let (hw_in, taps) = (p.in_h * p.in_w, p.kernel_h * p.kernel_w);
    let mult = p.out_per_group();
    if let Some(dx) = dx {
        dx.par_chunks_mut(hw_in).enumerate().for_each(|(plane_idx, dx_plane)| {
            let (n, ic) = (plane_idx / p.in_channels, plane_idx % p.in_channels);
            for oc in ic * mult..(ic + 1) * mult {
                let dy_plane = &dy[(n * p.out_channels + oc) * ho * wo..][..ho * wo];
                depthwise_input_grad_plane(dx_plane, dy_plane, &w[oc * taps..(oc + 1) * taps], p);
            }
        });
    }
    if let Some(dw) = dw {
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
fn depthwise_input_grad_plane_body<T: Float>(dx_plane: &mut [T], dy_plane: &[T], w_oc: &[T], p: &Conv2dParams) {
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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::testing::{assert_close, random_vec};
    use proptest::prelude::*;

    /// Random convolutions: groups, dilation, stride, padding, batch; the input made
    /// large enough for the dilated kernel.
    fn conv_params(depthwise: bool) -> impl Strategy<Value = Conv2dParams> {
        (
            (1usize..4, 1usize..4, 1usize..3, 1usize..4, 1usize..4, 1usize..4),
            (0usize..3, 0usize..3, 1usize..3, 1usize..3, 0usize..8, 0usize..8, 1usize..4),
        )
            .prop_map(
                move |(
                    (groups, per_group, batch, kh, kw, stride),
                    (pad_h, pad_w, dh, dw, extra_h, extra_w, out_per_group),
                )| {
                    let groups = if depthwise { groups + 1 } else { groups };
                    let in_channels = if depthwise { groups } else { groups * per_group };
                    let span_h = dh * (kh - 1) + 1;
                    let span_w = dw * (kw - 1) + 1;
                    Conv2dParams {
                        batch,
                        in_channels,
                        in_h: span_h.saturating_sub(2 * pad_h).max(1) + extra_h,
                        in_w: span_w.saturating_sub(2 * pad_w).max(1) + extra_w,
                        out_channels: groups * out_per_group,
                        kernel_h: kh,
                        kernel_w: kw,
                        stride_h: stride,
                        stride_w: 1 + (stride + extra_w) % 3,
                        pad_h,
                        pad_w,
                        dilation_h: dh,
                        dilation_w: dw,
                        groups,
                    }
                },
            )
    }

    fn check_against_naive(p: Conv2dParams, seed: u64, bias: bool) {
        let x = random_vec(seed, p.x_len());
        let w = random_vec(seed ^ 1, p.w_len());
        let b = random_vec(seed ^ 2, p.out_channels);
        let dy = random_vec(seed ^ 3, p.y_len());
        let bias = bias.then_some(&b[..]);
        let (mut fast, mut naive) = (vec![0.0; p.y_len()], vec![0.0; p.y_len()]);
        conv2d_forward(&mut fast, &x, &w, bias, &p, Par::rayon(0));
        conv2d_naive_forward(&mut naive, &x, &w, bias, &p);
        assert_close(&fast, &naive, 1e-5, "conv2d forward");

        // Backward accumulates: start both from the same nonzero buffers.
        let start_dx = random_vec(seed ^ 4, p.x_len());
        let start_dw = random_vec(seed ^ 5, p.w_len());
        let (mut dx_f, mut dw_f, mut db_f) = (start_dx.clone(), start_dw.clone(), vec![0.5; p.out_channels]);
        let (mut dx_n, mut dw_n, mut db_n) = (start_dx, start_dw, vec![0.5; p.out_channels]);
        conv2d_backward(Some(&mut dx_f), Some(&mut dw_f), Some(&mut db_f), &dy, &x, &w, &p, Par::rayon(0));
        conv2d_naive_backward(Some(&mut dx_n), Some(&mut dw_n), Some(&mut db_n), &dy, &x, &w, &p);
        assert_close(&dx_f, &dx_n, 1e-5, "conv2d dx");
        assert_close(&dw_f, &dw_n, 1e-4, "conv2d dw");
        assert_close(&db_f, &db_n, 1e-5, "conv2d dbias");
    }

    proptest! {
        #[test]
        fn im2col_conv_matches_naive(p in conv_params(false), seed: u64, bias: bool) {
            check_against_naive(p, seed, bias);
        }

        #[test]
        fn depthwise_conv_matches_naive(p in conv_params(true), seed: u64, bias: bool) {
            prop_assert!(p.is_depthwise());
            check_against_naive(p, seed, bias);
        }

        /// The GEMM-only 1×1 path (no im2col) against the loops.
        #[test]
        fn pointwise_conv_matches_naive(batch in 1usize..3, cin in 1usize..9, cout in 1usize..9, h in 1usize..7, w in 1usize..7, seed: u64) {
            let p = Conv2dParams::square(batch, cin, h, w, cout, 1, 1, 0);
            prop_assert!(p.is_pointwise());
            check_against_naive(p, seed, true);
        }

        /// valid_range returns exactly the outputs whose tap lies inside the input.
        #[test]
        fn valid_range_is_exact(out in 0usize..12, input in 1usize..12, stride in 1usize..4, pad in 0usize..4, offset in 0usize..7) {
            let (lo, hi) = valid_range(out, input, stride, pad, offset);
            for o in 0..out {
                let pos = (o * stride + offset) as isize - pad as isize;
                let inside = pos >= 0 && (pos as usize) < input;
                prop_assert_eq!(inside, o >= lo && o < hi, "o {}", o);
            }
        }
    }

    /// A real ResNet shape (layer2's strided 3×3) through the fast path, batch 1 and 2.
    #[test]
    fn resnet_like_shape_matches_naive() {
        for batch in [1, 2] {
            check_against_naive(Conv2dParams::square(batch, 16, 12, 10, 8, 3, 2, 1), 7, false);
        }
    }
}
