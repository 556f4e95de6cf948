//! Pooling over NCHW planes: max pooling (PyTorch's `nn.MaxPool2d`, floor mode, padding
//! reads −∞) and global average pooling (`nn.AdaptiveAvgPool2d(1)` then flatten).

use crate::conv::out_len;
use crate::reduce::{mean_axis_backward, mean_axis_forward, MeanAxisParams};
use crate::simd::simd_dispatch;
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
///
/// Each output row in two passes, both over contiguous slices: down the columns, the
/// maximum of the window's rows and the first row that holds it (`col`, `col_row`);
/// then across, for every window column kj in order, a compare with the best so far
/// on the input row deinterleaved by the stride (`phase`: phase p, entry j holds column
/// j·stride + p), so that column kj of consecutive windows is consecutive. Across, a
/// column wins on a greater value, or on an equal one from an earlier row (a NaN beats
/// any number, and an earlier NaN a later one): that is the row-major first of the
/// window's maximum, the same value and argmax as `maxpool2d_forward_naive` (tested).
/// Windows cut by the padding (the first and last columns) are read one by one.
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
    assert_eq!(argmax.len(), y.len(), "maxpool2d: argmax is not [N, C, H_out, W_out]");
    assert!(hw <= u32::MAX as usize, "maxpool2d: plane too large for u32 indices");
    y.par_chunks_mut(ho * wo)
        .zip(argmax.par_chunks_mut(ho * wo))
        .zip(x.par_chunks(hw))
        .for_each_init(|| Rows::new(p), |rows, ((y, arg), x)| maxpool_plane(y, arg, x, p, rows));
}

/// One output row's scratch: the column pass [W], its stride phases [stride, ⌈W/stride⌉],
/// and the winning row and window column of each output [W_out].
struct Rows<T> {
    col: Vec<T>,
    col_row: Vec<u32>,
    phase: Vec<T>,
    phase_row: Vec<u32>,
    best_row: Vec<u32>,
    best_kj: Vec<u32>,
}

impl<T: Float> Rows<T> {
    fn new(p: &MaxPool2dParams) -> Self {
        let phases = p.stride * p.in_w.div_ceil(p.stride);
        Rows {
            col: vec![T::ZERO; p.in_w],
            col_row: vec![0; p.in_w],
            phase: vec![T::ZERO; phases],
            phase_row: vec![0; phases],
            best_row: vec![0; p.out_w()],
            best_kj: vec![0; p.out_w()],
        }
    }
}

/// Does (v, from row r) beat the best so far (b, from row rb)? A greater value, an equal
/// value from an earlier row, a NaN over a number, an earlier NaN over a later one.
#[inline(always)]
fn beats<T: Float>(v: T, r: u32, b: T, rb: u32) -> bool {
    (v > b) | ((v == b) & (r < rb)) | (v.is_nan_value() & (!b.is_nan_value() | (r < rb)))
}

/// phase[p·⌈W/s⌉ + j] = row[j·s + p]. Stride 2 (every stride-2 pooling here) as pairs,
/// which the compiler turns into vector shuffles.
#[inline(always)]
fn deinterleave<V: Copy>(phase: &mut [V], row: &[V], s: usize) {
    let wp = row.len().div_ceil(s);
    if s == 2 {
        let (even, odd) = phase.split_at_mut(wp);
        for ((e, o), pair) in even.iter_mut().zip(odd.iter_mut()).zip(row.chunks_exact(2)) {
            (*e, *o) = (pair[0], pair[1]);
        }
        if row.len() % 2 == 1 {
            even[wp - 1] = row[row.len() - 1];
        }
        return;
    }
    for (ph, v) in phase.chunks_exact_mut(wp).enumerate().take(row.len()) {
        for (j, v) in v.iter_mut().enumerate().take((row.len() - ph).div_ceil(s)) {
            *v = row[j * s + ph];
        }
    }
}

simd_dispatch!(fn maxpool_plane<T>(y: &mut [T], arg: &mut [u32], x: &[T], p: &MaxPool2dParams, rows: &mut Rows<T>) => maxpool_plane_body);

#[inline(always)]
fn maxpool_plane_body<T: Float>(y: &mut [T], arg: &mut [u32], x: &[T], p: &MaxPool2dParams, rows: &mut Rows<T>) {
    let (w, s, k, pad) = (p.in_w, p.stride, p.kernel, p.pad);
    let (wo, wp) = (p.out_w(), w.div_ceil(s));
    // Outputs lo..hi have every window column inside the row.
    let lo = pad.div_ceil(s).min(wo);
    let hi = if w + pad >= k { ((w + pad - k) / s + 1).clamp(lo, wo) } else { lo };
    let Rows { col, col_row, phase, phase_row, best_row, best_kj } = rows;
    for (oy, (y, arg)) in y.chunks_exact_mut(wo).zip(arg.chunks_exact_mut(wo)).enumerate() {
        // Down: the window's rows clipped to the plane (validate: at least one).
        let top = (oy * s) as isize - pad as isize;
        let (r0, r1) = (top.max(0) as usize, ((top + k as isize) as usize).min(p.in_h));
        col.copy_from_slice(&x[r0 * w..][..w]);
        col_row.fill(r0 as u32);
        for iy in r0 + 1..r1 {
            for ((b, rb), &v) in col.iter_mut().zip(col_row.iter_mut()).zip(&x[iy * w..][..w]) {
                let take = beats(v, iy as u32, *b, *rb);
                *b = if take { v } else { *b };
                *rb = if take { iy as u32 } else { *rb };
            }
        }
        // Across, inside the row: column kj of window ox is ox·s + kj − pad, entry
        // ox + ⌊(kj − pad)/s⌋ of phase (kj − pad) mod s.
        if hi > lo {
            deinterleave(phase, col, s);
            deinterleave(phase_row, col_row, s);
            let n = hi - lo;
            let (yv, br, bk) = (&mut y[lo..hi], &mut best_row[..n], &mut best_kj[..n]);
            for kj in 0..k {
                let d = kj as isize - pad as isize;
                let (ph, q) = (d.rem_euclid(s as isize) as usize, d.div_euclid(s as isize));
                let from = ph * wp + (lo as isize + q) as usize;
                let (pv, pr) = (&phase[from..][..n], &phase_row[from..][..n]);
                if kj == 0 {
                    yv.copy_from_slice(pv);
                    br.copy_from_slice(pr);
                    bk.fill(0);
                    continue;
                }
                for i in 0..n {
                    let take = beats(pv[i], pr[i], yv[i], br[i]);
                    yv[i] = if take { pv[i] } else { yv[i] };
                    br[i] = if take { pr[i] } else { br[i] };
                    bk[i] = if take { kj as u32 } else { bk[i] };
                }
            }
            for (i, a) in arg[lo..hi].iter_mut().enumerate() {
                *a = br[i] * w as u32 + ((lo + i) * s + bk[i] as usize - pad) as u32;
            }
        }
        // The windows the padding cuts, column by column.
        for ox in (0..lo).chain(hi..wo) {
            let left = (ox * s) as isize - pad as isize;
            let (c0, c1) = (left.max(0) as usize, ((left + k as isize) as usize).min(w));
            let (mut b, mut at) = (col[c0], c0);
            for c in c0 + 1..c1 {
                if beats(col[c], col_row[c], b, col_row[at]) {
                    (b, at) = (col[c], c);
                }
            }
            y[ox] = b;
            arg[ox] = col_row[at] * w as u32 + at as u32;
        }
    }
}

/// The reference for `maxpool2d_forward`: each window read in row-major order, the
/// first strictly greater value (or the first NaN) kept.
pub fn maxpool2d_forward_naive<T: Float>(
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

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    proptest! {
        /// Any window, stride and padding, values drawn from a few (ties everywhere, ±0,
        /// −∞ and NaN among them): the same bits and argmax as the row-major reference.
        #[test]
        fn same_values_and_argmax_as_the_reference(
            batch in 1usize..3, channels in 1usize..3, in_h in 1usize..12, in_w in 1usize..40,
            kernel in 1usize..5, stride in 1usize..4, pad in 0usize..3,
            picks in proptest::collection::vec(0usize..7, 2 * 2 * 12 * 40),
        ) {
            let p = MaxPool2dParams { batch, channels, in_h, in_w, kernel, stride, pad };
            prop_assume!(p.validate().is_ok());
            const VALUES: [f32; 7] = [0.0, -0.0, 1.0, -1.0, f32::NEG_INFINITY, f32::NAN, 0.5];
            let x: Vec<f32> = picks[..batch * channels * in_h * in_w].iter().map(|&i| VALUES[i]).collect();
            let n = batch * channels * p.out_h() * p.out_w();
            let (mut y, mut arg) = (vec![7.0f32; n], vec![u32::MAX; n]);
            let (mut y_ref, mut arg_ref) = (vec![0.0f32; n], vec![0; n]);
            maxpool2d_forward(&mut y, &mut arg, &x, &p);
            maxpool2d_forward_naive(&mut y_ref, &mut arg_ref, &x, &p);
            let bits = |v: &[f32]| v.iter().map(|v| v.to_bits()).collect::<Vec<_>>();
            prop_assert_eq!(bits(&y), bits(&y_ref));
            prop_assert_eq!(arg, arg_ref);
        }
    }

    /// Max pooling (padded, strided, a non-square output; values 0.05 apart so no step
    /// reaches a tie) and global average pooling against central differences in f64.
    #[test]
    fn backward_matches_finite_differences() {
        use crate::testing::{check_gradients, random_f64};
        // Output 3 × 5: a plane size taken from the wrong side fails.
        let p = MaxPool2dParams { batch: 2, channels: 2, in_h: 5, in_w: 9, kernel: 3, stride: 2, pad: 1 };
        assert_ne!(p.out_h(), p.out_w());
        let len = 2 * 2 * 5 * 9;
        let x: Vec<f64> = (0..len).map(|i| ((i * 37) % len) as f64 * 0.05 - 1.0).collect();
        let out = 2 * 2 * p.out_h() * p.out_w();
        let forward = |v: &[Vec<f64>]| {
            let (mut y, mut argmax) = (vec![0.0; out], vec![0u32; out]);
            maxpool2d_forward(&mut y, &mut argmax, &v[0], &p);
            (y, argmax)
        };
        check_gradients(
            "maxpool2d",
            &[x],
            &[0],
            |v| forward(v).0,
            |v, dy, g| maxpool2d_backward(&mut g[0], dy, &forward(v).1, &p),
        );
        let gap = |v: &[Vec<f64>]| {
            let mut y = vec![0.0; 4];
            global_avg_pool_forward(&mut y, &v[0], 4, 7);
            y
        };
        check_gradients("global_avg_pool", &[random_f64(80, 28, -1.0, 1.0)], &[0], gap, |_, dy, g| {
            global_avg_pool_backward(&mut g[0], dy, 4, 7)
        });
    }
}
