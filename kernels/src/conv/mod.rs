//! 2-D convolution, PyTorch's `nn.Conv2d` (cross-correlation), NCHW.
//!
//! Three kernels compute the same function:
//! - [`conv2d_forward`] / [`conv2d_backward`]: the fast path. Depthwise convolutions
//!   (groups == in_channels) use a direct kernel; all others lower each sample and
//!   group to one GEMM, via im2col (a 1×1 stride-1 convolution needs no im2col: the
//!   input plane already is the column matrix), in bands of output rows where a
//!   sample's column matrix would not stay in cache (im2col.rs).
//! - [`conv2d_naive_forward`] / [`conv2d_naive_backward`]: seven plain loops, the
//!   reference the tests hold the fast path to.
//!
//!   Stride-1 3×3 convolutions with padding 1 (no groups, no dilation, ≥ 64 channels
//!   each way) use Winograd's F(2×2, 3×3) or F(4×4, 3×3) instead for the output and the
//!   input gradient (winograd/: 2.25× or 4× fewer multiplications), and for the weight
//!   gradient where the tile is F(4×4, 3×3) (im2col otherwise). Where the weights stay
//!   the same over many forwards, [`winograd::Filters`] holds their transform, made once,
//!   for [`winograd::forward_transformed`] (the tile by `tile_for_reused_filters`).
//!
//! Files: im2col.rs (the GEMM path), winograd/, depthwise.rs (the direct depthwise
//! kernels), depthwise3x3.rs (MobileNetV2's 3×3 depthwise shape as flat loops over the
//! plane), naive.rs (the reference); this one holds the parameters, the dispatch and
//! the bias.
//!
//! Index map (shared by all three): output (n, oc, oy, ox) reads input
//! (n, g·Cg + c, oy·sh − ph + ki·dh, ox·sw − pw + kj·dw) with weight (oc, c, ki, kj),
//! g = oc / Cog, where Cg = C_in / groups and Cog = C_out / groups. Taps that fall
//! in the padding read zero.

mod depthwise;
mod depthwise3x3;
mod depthwise_lanes;
mod epilogue;
pub mod expand_depthwise;
mod im2col;
mod naive;
mod phases;
pub mod winograd;

pub use epilogue::Epilogue;
pub use naive::{conv2d_naive_backward, conv2d_naive_forward};

use crate::{Float, GradStore, Par};
use depthwise::{depthwise_backward, depthwise_forward};
pub(crate) use phases::{deinterleave, interleave_merging};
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
    conv2d_forward_fused(y, x, w, bias, p, par, None)
}

/// y = `epilogue`(conv(x, w) + bias): [`conv2d_forward`] with inference batch norm, its
/// activation and a residual sum applied as each part of y is written (epilogue.rs),
/// the bits of the separate passes.
pub fn conv2d_forward_fused<T: Float>(
    y: &mut [T],        // [N, C_out, H_out, W_out]
    x: &[T],            // [N, C_in, H, W]
    w: &[T],            // [C_out, C_in/groups, kH, kW]
    bias: Option<&[T]>, // [C_out]
    p: &Conv2dParams,
    par: Par,
    epilogue: Option<&Epilogue<'_, T>>,
) {
    p.check_lengths(y.len(), x.len(), w.len());
    if let Some(e) = epilogue {
        e.check(p.out_channels, y.len());
    }
    if p.is_depthwise() {
        return depthwise_forward(y, x, w, bias, p, epilogue);
    }
    if winograd::applies(p) {
        return winograd::forward(y, x, w, bias, p, par, epilogue);
    }
    im2col::forward(y, x, w, bias, p, par, epilogue);
}

/// dx += convᵀ(dy, w) (or dx = …, dx_store Write);  dw += Σ_n dy_n · im2col(x_n)ᵀ;
/// dbias += Σ_{n,y,x} dy
pub fn conv2d_backward<T: Float>(
    dx: Option<&mut [T]>, // [N, C_in, H, W]
    dx_store: GradStore,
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
        return depthwise_backward(dx, dx_store, dw, dy, x, w, p);
    }
    if winograd::applies(p) {
        if let Some(dx) = dx {
            winograd::data_gradient(dx, dx_store, dy, w, p, par);
        }
        return match dw {
            Some(dw) if winograd::weight_gradient_applies(p) => winograd::weight_gradient(dw, dy, x, p, par),
            dw => im2col::backward(None, dx_store, dw, dy, x, w, p, par),
        };
    }
    im2col::backward(dx, dx_store, dw, dy, x, w, p, par);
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
        conv2d_backward(
            Some(&mut dx_f),
            GradStore::Add,
            Some(&mut dw_f),
            Some(&mut db_f),
            &dy,
            &x,
            &w,
            &p,
            Par::rayon(0),
        );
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

    /// GradStore::Write over a buffer of NaNs gives the bits of Add onto zeros, on every
    /// path of the dispatch (depthwise general and 3×3 at both strides, 1×1, im2col,
    /// Winograd) and in the ReLUs' and batch norm's backward.
    #[test]
    fn write_over_garbage_equals_add_onto_zeros() {
        let dw = |c: usize, k: usize, s: usize, pad: usize, mult: usize| Conv2dParams {
            groups: c,
            ..Conv2dParams::square(2, c, 9, 13, c * mult, k, s, pad)
        };
        let shapes = [
            dw(3, 3, 1, 1, 1),
            dw(3, 3, 2, 1, 1),
            dw(3, 3, 1, 1, 2),
            dw(3, 5, 1, 2, 1),
            Conv2dParams::square(2, 5, 9, 13, 4, 1, 1, 0),
            Conv2dParams::square(2, 5, 9, 13, 4, 3, 2, 1),
            Conv2dParams::square(2, 16, 9, 13, 16, 3, 1, 1),
        ];
        let bits = |v: &[f32]| v.iter().map(|v| v.to_bits()).collect::<Vec<_>>();
        for p in shapes {
            let (x, w, dy) = (random_vec(1, p.x_len()), random_vec(2, p.w_len()), random_vec(3, p.y_len()));
            let (mut added, mut written) = (vec![0.0f32; p.x_len()], vec![f32::NAN; p.x_len()]);
            conv2d_backward(Some(&mut added), GradStore::Add, None, None, &dy, &x, &w, &p, Par::rayon(0));
            conv2d_backward(Some(&mut written), GradStore::Write, None, None, &dy, &x, &w, &p, Par::rayon(0));
            assert_eq!(bits(&added), bits(&written), "{p:?}");
        }
        let (dy, y) = (random_vec(4, 5000), random_vec(5, 5000).iter().map(|v| 7.0 * v).collect::<Vec<f32>>());
        for backward in [crate::activation::relu_backward::<f32>, crate::activation::relu6_backward::<f32>] {
            let (mut added, mut written) = (vec![0.0f32; 5000], vec![f32::NAN; 5000]);
            backward(&mut added, GradStore::Add, &dy, &y);
            backward(&mut written, GradStore::Write, &dy, &y);
            assert_eq!(bits(&added), bits(&written));
        }
        let bn = crate::batchnorm::BatchNormParams::new(2, 5, 500);
        let (mean, invstd, gamma) = (random_vec(6, 5), vec![1.5f32; 5], random_vec(7, 5));
        let (mut added, mut written) = (vec![0.0f32; 5000], vec![f32::NAN; 5000]);
        for (dx, store) in [(&mut added, GradStore::Add), (&mut written, GradStore::Write)] {
            crate::batchnorm::batchnorm2d_train_backward(
                Some(dx),
                store,
                None,
                None,
                &dy,
                &y,
                &mean,
                &invstd,
                &gamma,
                &gamma,
                crate::activation::Activation::Identity,
                &bn,
            );
        }
        assert_eq!(bits(&added), bits(&written));
    }

    /// A 3×3 stride-1 shape the dispatch sends to Winograd (forward and input gradient;
    /// the weight gradient through im2col), against the loops.
    #[test]
    fn winograd_dispatch_matches_naive() {
        let p = Conv2dParams::square(2, 64, 16, 32, 64, 3, 1, 1);
        assert!(winograd::applies(&p) && winograd::tile_for(&p) == winograd::Tile::F2);
        check_against_naive(p, 13, true);
        let p = Conv2dParams::square(2, 64, 45, 37, 64, 3, 1, 1);
        assert!(winograd::applies(&p) && winograd::tile_for(&p) == winograd::Tile::F4);
        check_against_naive(p, 14, true);
    }

    /// Shapes whose forward and weight gradient go through im2col in bands of output
    /// rows (a stem-like 7×7/2 with bias at batch 2, a grouped dilated 5×5 at batch 1),
    /// against the loops, and with the same bits on one thread and on three.
    #[test]
    fn banded_im2col_matches_naive_and_ignores_threads() {
        let stem = Conv2dParams::square(2, 3, 80, 96, 8, 7, 2, 3);
        let grouped =
            Conv2dParams { groups: 2, dilation_h: 2, dilation_w: 2, ..Conv2dParams::square(1, 8, 40, 41, 6, 5, 1, 4) };
        for (i, p) in [stem, grouped].into_iter().enumerate() {
            assert!(im2col::band_rows(&p) < p.out_h(), "{p:?} goes through whole");
            check_against_naive(p, 21 + i as u64, true);
            let (x, w, b) = (random_vec(1, p.x_len()), random_vec(2, p.w_len()), random_vec(3, p.out_channels));
            let dy = random_vec(4, p.y_len());
            let run = |threads: usize| {
                let pool = rayon::ThreadPoolBuilder::new().num_threads(threads).build().unwrap();
                let (mut y, mut dx, mut dw) =
                    (vec![0.0f32; p.y_len()], vec![0.0f32; p.x_len()], vec![0.0f32; p.w_len()]);
                pool.install(|| {
                    conv2d_forward(&mut y, &x, &w, Some(&b), &p, Par::rayon(0));
                    let (dx, dw) = (Some(&mut dx[..]), Some(&mut dw[..]));
                    conv2d_backward(dx, GradStore::Add, dw, None, &dy, &x, &w, &p, Par::rayon(0));
                });
                [y, dx, dw].concat()
            };
            assert!(run(1) == run(3), "{p:?}: the bits depend on the threads");
        }
    }

    /// Shapes whose weight gradient goes by bands of dw's rows, the samples in order (a
    /// 1×1 of 256 channels, a grouped 1×1, a 3×3/2 of 128 channels, all on small maps):
    /// against the loops onto a nonzero dw, and with the same bits on one thread and on
    /// three.
    #[test]
    fn weight_gradient_in_row_bands_matches_naive_and_ignores_threads() {
        let pointwise = Conv2dParams::square(3, 256, 4, 5, 256, 1, 1, 0);
        let grouped = Conv2dParams { groups: 2, ..Conv2dParams::square(2, 512, 3, 3, 256, 1, 1, 0) };
        let strided = Conv2dParams::square(2, 128, 9, 9, 128, 3, 2, 1);
        for (i, p) in [pointwise, grouped, strided].into_iter().enumerate() {
            assert!(im2col::weight_grad_row_band(&p) < p.out_per_group(), "{p:?} goes by per-sample dw");
            check_against_naive(p, 31 + i as u64, false);
            let (x, w, dy) = (random_vec(1, p.x_len()), random_vec(2, p.w_len()), random_vec(4, p.y_len()));
            let run = |threads: usize| {
                let pool = rayon::ThreadPoolBuilder::new().num_threads(threads).build().unwrap();
                let mut dw = random_vec(5, p.w_len());
                pool.install(|| {
                    conv2d_backward(None, GradStore::Add, Some(&mut dw), None, &dy, &x, &w, &p, Par::rayon(0))
                });
                dw
            };
            assert!(run(1) == run(3), "{p:?}: the bits depend on the threads");
        }
    }

    /// A real ResNet shape (layer2's strided 3×3) through the fast path, batch 1 and 2.
    #[test]
    fn resnet_like_shape_matches_naive() {
        for batch in [1, 2] {
            check_against_naive(Conv2dParams::square(batch, 16, 12, 10, 8, 3, 2, 1), 7, false);
        }
    }

    /// One convolution's x, w and bias gradients against central differences in f64,
    /// through `forward` and `backward` (which add into their buffers).
    fn check_conv(
        what: &str,
        p: &Conv2dParams,
        forward: impl Fn(&mut [f64], &[f64], &[f64], &[f64]),
        backward: impl Fn(&mut [f64], &mut [f64], &mut [f64], &[f64], &[f64], &[f64]),
    ) {
        use crate::testing::{check_gradients, random_f64};
        let inputs = [
            random_f64(90, p.x_len(), -1.0, 1.0),
            random_f64(91, p.w_len(), -1.0, 1.0),
            random_f64(92, p.out_channels, -1.0, 1.0),
        ];
        check_gradients(
            what,
            &inputs,
            &[0, 1, 2],
            |v| {
                let mut y = vec![0.0; p.y_len()];
                forward(&mut y, &v[0], &v[1], &v[2]);
                y
            },
            |v, dy, g| {
                let [dx, dw, db] = g else { unreachable!() };
                backward(dx, dw, db, dy, &v[0], &v[1])
            },
        );
    }

    /// Every path the dispatch takes (im2col with groups, dilation, strides and padding;
    /// pointwise; depthwise, general and MobileNetV2's 3×3 at strides 1 and 2), Winograd's
    /// F(2×2) and F(4×4) forward and data gradient and its weight gradient called
    /// directly (the dispatch takes them only from 64 channels), and the naive pair.
    #[test]
    fn backward_matches_finite_differences() {
        let square = Conv2dParams::square;
        let general = Conv2dParams {
            kernel_w: 2,
            stride_w: 1,
            pad_w: 0,
            dilation_h: 2,
            groups: 2,
            ..square(2, 4, 7, 6, 6, 3, 2, 1)
        };
        let depthwise = Conv2dParams { kernel_h: 2, groups: 3, ..square(2, 3, 6, 5, 6, 3, 1, 1) };
        let cases = [
            ("conv2d (im2col: groups 2, dilation 2, stride 2×1)", general),
            ("conv2d (pointwise)", square(2, 3, 4, 5, 4, 1, 1, 0)),
            ("conv2d (depthwise 2×3, 2 outputs per channel)", depthwise),
            ("conv2d (depthwise 3×3, stride 1)", Conv2dParams { groups: 3, ..square(2, 3, 6, 7, 3, 3, 1, 1) }),
            ("conv2d (depthwise 3×3, stride 2)", Conv2dParams { groups: 3, ..square(2, 3, 7, 6, 3, 3, 2, 1) }),
        ];
        for (what, p) in cases {
            p.validate().unwrap();
            assert!(!winograd::applies(&p));
            check_conv(
                what,
                &p,
                |y, x, w, b| conv2d_forward(y, x, w, Some(b), &p, Par::Seq),
                |dx, dw, db, dy, x, w| {
                    conv2d_backward(Some(dx), GradStore::Add, Some(dw), Some(db), dy, x, w, &p, Par::Seq)
                },
            );
            check_conv(
                &format!("{what}, naive"),
                &p,
                |y, x, w, b| conv2d_naive_forward(y, x, w, Some(b), &p),
                |dx, dw, db, dy, x, w| conv2d_naive_backward(Some(dx), Some(dw), Some(db), dy, x, w, &p),
            );
        }
        let p = square(2, 2, 7, 9, 3, 3, 1, 1);
        for tile in [winograd::Tile::F2, winograd::Tile::F4] {
            check_conv(
                &format!("winograd {tile:?}"),
                &p,
                |y, x, w, b| winograd::forward_tiled(tile, y, x, w, Some(b), &p, Par::Seq),
                |dx, dw, db, dy, x, w| {
                    winograd::data_gradient_tiled(tile, dx, GradStore::Add, dy, w, &p, Par::Seq);
                    winograd::weight_gradient(dw, dy, x, &p, Par::Seq);
                    bias_backward(db, dy, &p);
                },
            );
        }
    }
}
