//! The depthwise forward for MobileNetV2's shape: 3×3 taps, padding 1, stride 1 or 2,
//! no dilation. Same function and the same bits as depthwise.rs's general plane kernel
//! (each output is bias + Σ over the valid taps in (ki, kj) order, one product and one
//! add at a time), computed in one pass per output row instead of nine:
//!
//!   y[oy, ox] = b + Σ_{ki valid} ( w[ki,0]·x[iy, ix−1] + w[ki,1]·x[iy, ix] + w[ki,2]·x[iy, ix+1] ),
//!   iy = oy·s − 1 + ki,  ix = ox·s.
//!
//! The general kernel adds one tap to a whole plane at a time (a load and a store of
//! y per tap); here the nine products of one output stay in a register, and the loop
//! runs over the plane as one flat vector: at stride 1 (W_out = W) the tap (ki, kj) of
//! output j = oy·W + ox is x[j + (ki − 1)·W + (kj − 1)], one fixed offset for the whole
//! plane, so rows of 56 or 28 outputs do not each end in a scalar tail. Rows that share
//! their valid taps (the top row, the interior rows, the bottom row) run as one flat
//! loop; its values in the first and last columns wrap into the neighbouring row, so
//! those columns are then written again, tap by tap with only the taps inside the input.
//!
//! Stride 2 becomes the same loop over the input's four phases,
//!
//!   P[rp, cp][r, c] = x[2r + rp, 2c + cp]   (rows of W_out, zero past the input),
//!
//! where the taps of output (oy, ox) are ki = 0, 1, 2 → (rp, r) = (1, oy − 1), (0, oy),
//! (1, oy) and kj likewise for (cp, c): again one fixed offset per tap.
//!
//! The input gradient at stride 1 is the same loop with the offsets negated,
//! s[iy, ix] = Σ_{ki,kj} w[ki, kj]·dy[iy + 1 − ki, ix + 1 − kj], taps in (ki, kj) order,
//! then dx += s (the general kernel adds each tap to dx in turn: the same bits when dx
//! starts at zero, as the tape's gradient buffers do). At stride 2 each input row is
//! two flat loops over dy's rows, for its even and its odd columns, then interleaved. The weight gradient is nine dot products over the flat planes,
//! dw[ki, kj] += Σ_n Σ_j dy[j]·src_(ki,kj)[j], with dy's first (kj = 0) or last (kj = 2,
//! where that column's tap falls outside) column masked to zero where the flat run wraps:
//! those terms are added as exact zeros (an inf or NaN in x makes them NaN, as in any
//! dense convolution). Its sums run in a fixed lane order (dot_into), samples in order:
//! not the general kernel's bits, the same bits for any thread count and SIMD level.

use super::{deinterleave, interleave_merging, valid_range, Conv2dParams};
use crate::{Float, GradStore};

/// Whether `p` is a depthwise convolution this kernel computes.
pub(super) fn applies(p: &Conv2dParams) -> bool {
    p.kernel_h == 3
        && p.kernel_w == 3
        && p.pad_h == 1
        && p.pad_w == 1
        && p.dilation_h == 1
        && p.dilation_w == 1
        && p.stride_h == p.stride_w
        && (p.stride_h == 1 || p.stride_h == 2)
}

/// One output plane: y_plane [H_out, W_out] = bias + the taps w_oc [3, 3] over
/// x_plane [H, W]. `phases` is scratch for stride 2's four phases ([4, H_out + 1, W_out]).
#[inline(always)]
pub(super) fn forward_plane_body<T: Float>(
    y_plane: &mut [T],
    x_plane: &[T],
    w_oc: &[T],
    bias: T,
    p: &Conv2dParams,
    phases: &mut Vec<T>,
) {
    let (h, w, s) = (p.in_h, p.in_w, p.stride_w);
    let (ho, wo) = (p.out_h(), p.out_w());
    // The taps' rows inside the input for output row oy: ki in [k0, k1), iy = oy·s − 1 + ki.
    let ki_range = |oy: usize| (usize::from(oy == 0), (h + 1 - oy * s).min(3));
    // Columns whose three taps lie inside the row: 1 ≤ ox < ox_hi (ox·s + 1 ≤ W − 1).
    let ox_hi = if w >= 2 { ((w - 2) / s + 1).min(wo) } else { 0 };
    let weight = |ki: usize, kj: usize| w_oc[3 * ki + kj];
    let at = |oy: usize, ox: usize, ki: usize, kj: usize| {
        let ix = (ox * s + kj) as isize - 1;
        (ix >= 0 && (ix as usize) < w).then(|| x_plane[(oy * s + ki - 1) * w + ix as usize])
    };
    let geometry = Geometry { rows: ho, cols: wo, interior_hi: ox_hi };
    if s == 2 && ox_hi > 1 {
        split_phases(phases, x_plane, h, w, ho + 1, wo);
    }
    let (phases, plane) = (&phases[..], (ho + 1) * wo);
    let tap = |ki: usize, kj: usize| -> (&[T], isize) {
        if s == 1 {
            (x_plane, (ki as isize - 1) * w as isize + kj as isize - 1)
        } else {
            let (rp, cp) = (usize::from(ki != 1), usize::from(kj != 1));
            let off = -(wo as isize) * isize::from(ki == 0) - isize::from(kj == 0);
            (&phases[(2 * rp + cp) * plane..][..plane], off)
        }
    };
    geometry.flat_runs(y_plane, ki_range, tap, weight, bias);
    geometry.edge_columns(y_plane, ki_range, at, weight, bias);
}

/// Stride 1: dx_plane [H, W] += Σ_{ki,kj} w_oc[ki, kj] · dy_plane [H, W] shifted back by
/// (ki − 1, kj − 1): the sum is formed in `sum` (scratch), then added to dx_plane; or
/// (store Write) formed in dx_plane itself.
#[inline(always)]
pub(super) fn input_grad_plane_body<T: Float>(
    dx_plane: &mut [T],
    store: GradStore,
    dy_plane: &[T],
    w_oc: &[T],
    p: &Conv2dParams,
    sum: &mut Vec<T>,
) {
    assert_eq!(p.stride_h, 1, "depthwise 3×3 input gradient: stride 1 only");
    let (h, w) = (p.in_h, p.in_w);
    // dy rows oy = iy + 1 − ki inside [0, H): ki in [k0, k1).
    let ki_range = |iy: usize| ((iy + 2).saturating_sub(h), (iy + 2).min(3));
    let weight = |ki: usize, kj: usize| w_oc[3 * ki + kj];
    let at = |iy: usize, ix: usize, ki: usize, kj: usize| {
        let ox = (ix + 1) as isize - kj as isize;
        (ox >= 0 && (ox as usize) < w).then(|| dy_plane[(iy + 1 - ki) * w + ox as usize])
    };
    let geometry = Geometry { rows: h, cols: w, interior_hi: w.saturating_sub(1) };
    let tap = |ki: usize, kj: usize| (dy_plane, (1 - ki as isize) * w as isize + 1 - kj as isize);
    if store == GradStore::Write {
        geometry.flat_runs(dx_plane, ki_range, tap, weight, T::ZERO);
        geometry.edge_columns(dx_plane, ki_range, at, weight, T::ZERO);
        return;
    }
    sum.clear();
    sum.resize(h * w, T::ZERO);
    geometry.flat_runs(sum, ki_range, tap, weight, T::ZERO);
    geometry.edge_columns(sum, ki_range, at, weight, T::ZERO);
    for (d, &v) in dx_plane.iter_mut().zip(sum.iter()) {
        *d += v;
    }
}

/// Stride 2: dx_plane [H, W] += Σ_{ki,kj} w_oc[ki, kj] · dy_plane[oy, ox] over the
/// taps with iy = 2·oy − 1 + ki, ix = 2·ox − 1 + kj (or = …, store Write). An even
/// input row takes ki = 1 (oy = iy / 2), an odd one ki = 0 and 2 (oy = (iy + 1) / 2,
/// (iy − 1) / 2); likewise an even column takes kj = 1 (ox = ix / 2), an odd one
/// kj = 0 and 2. So each input row is two flat loops over dy's rows, one for its even
/// and one for its odd columns (into `split`, scratch), then interleaved into dx. The
/// terms are added in (ki, kj) order from zero: from a zero dx, the general kernel's bits.
#[inline(always)]
pub(super) fn input_grad_s2_plane_body<T: Float>(
    dx_plane: &mut [T],
    store: GradStore,
    dy_plane: &[T],
    w_oc: &[T],
    p: &Conv2dParams,
    split: &mut Vec<T>,
) {
    assert_eq!(p.stride_h, 2, "depthwise 3×3 stride-2 input gradient");
    let (h, w, ho, wo) = (p.in_h, p.in_w, p.out_h(), p.out_w());
    let (evens, odds) = (w.div_ceil(2), w / 2);
    split.clear();
    split.resize(evens + odds, T::ZERO);
    let wt = |ki: usize| [w_oc[3 * ki], w_oc[3 * ki + 1], w_oc[3 * ki + 2]];
    let dy_row = |oy: usize| &dy_plane[oy * wo..(oy + 1) * wo];
    for iy in 0..h {
        let (e, o) = split.split_at_mut(evens);
        if iy % 2 == 0 {
            spread_row::<T, 1>(e, o, [(dy_row(iy / 2), wt(1))], wo);
        } else if iy.div_ceil(2) < ho {
            spread_row::<T, 2>(e, o, [(dy_row(iy.div_ceil(2)), wt(0)), (dy_row((iy - 1) / 2), wt(2))], wo);
        } else {
            spread_row::<T, 1>(e, o, [(dy_row((iy - 1) / 2), wt(2))], wo);
        }
        let dx_row = &mut dx_plane[iy * w..(iy + 1) * w];
        match store {
            GradStore::Write => interleave_merging(dx_row, e, o, |_, v| v),
            GradStore::Add => interleave_merging(dx_row, e, o, |d, v| d + v),
        }
    }
}

/// One input row's even columns e[c] = Σ_r w_r[1]·d_r[c] and odd columns
/// o[c] = Σ_r (w_r[0]·d_r[c + 1] + w_r[2]·d_r[c]) (the first only where c + 1 < W_out),
/// over the R dy rows d_r with their taps w_r, in order.
#[inline(always)]
fn spread_row<T: Float, const R: usize>(e: &mut [T], o: &mut [T], rows: [(&[T], [T; 3]); R], wo: usize) {
    let n = e.len();
    for (c, v) in e.iter_mut().enumerate() {
        let mut acc = T::ZERO;
        for (d, w) in &rows {
            acc += w[1] * d[..n][c];
        }
        *v = acc;
    }
    let full = o.len().min(wo - 1);
    let (o_full, o_last) = o.split_at_mut(full);
    for (c, v) in o_full.iter_mut().enumerate() {
        let mut acc = T::ZERO;
        for (d, w) in &rows {
            let (right, here) = (&d[1..=full], &d[..full]);
            acc += w[0] * right[c];
            acc += w[2] * here[c];
        }
        *v = acc;
    }
    for (c, v) in o_last.iter_mut().enumerate() {
        let mut acc = T::ZERO;
        for (d, w) in &rows {
            acc += w[2] * d[full + c];
        }
        *v = acc;
    }
}

/// dw_oc [3, 3] += Σ_n Σ_{oy,ox} dy[n, oc, oy, ox] · x[n, ic, oy·s − 1 + ki, ox·s − 1 + kj]
/// for one output channel oc reading input channel ic. Scratch: `phases` (stride 2),
/// `masked` (dy with its first or last column zeroed).
#[inline(always)]
pub(super) fn weight_grad_body<T: Float>(
    dw_oc: &mut [T],
    x: &[T],  // [N, C_in, H, W]
    dy: &[T], // [N, C_out, H_out, W_out]
    oc: usize,
    ic: usize,
    p: &Conv2dParams,
    phases: &mut Vec<T>,
    masked: &mut Vec<T>,
) {
    let (h, w, s) = (p.in_h, p.in_w, p.stride_w);
    let (ho, wo) = (p.out_h(), p.out_w());
    let (mut lanes, mut rest) = ([[T::ZERO; 64]; 9], [T::ZERO; 9]);
    for n in 0..p.batch {
        let x_plane = &x[(n * p.in_channels + ic) * h * w..][..h * w];
        let dy_plane = &dy[(n * p.out_channels + oc) * ho * wo..][..ho * wo];
        if s == 2 {
            split_phases(phases, x_plane, h, w, ho + 1, wo);
        }
        // dy with column 0 zeroed, then dy with column W_out − 1 zeroed.
        masked.clear();
        masked.extend_from_slice(dy_plane);
        masked.extend_from_slice(dy_plane);
        for row in masked[..ho * wo].chunks_exact_mut(wo) {
            row[0] = T::ZERO;
        }
        for row in masked[ho * wo..].chunks_exact_mut(wo) {
            row[wo - 1] = T::ZERO;
        }
        let plane = (ho + 1) * wo;
        for ki in 0..3 {
            let (oy_lo, oy_hi) = valid_range(ho, h, s, 1, ki);
            for kj in 0..3 {
                let (ox_lo, ox_hi) = valid_range(wo, w, s, 1, kj);
                if oy_lo >= oy_hi || ox_lo >= ox_hi {
                    continue;
                }
                // Flat outputs [oy_lo·W_out + ox_lo, (oy_hi − 1)·W_out + ox_hi); the
                // columns outside [ox_lo, ox_hi) inside that run read masked zeros.
                let (j0, j1) = (oy_lo * wo + ox_lo, (oy_hi - 1) * wo + ox_hi);
                let d = match (ox_lo > 0, ox_hi < wo) {
                    (false, false) => dy_plane,
                    (true, false) => &masked[..ho * wo],
                    (false, true) => &masked[ho * wo..],
                    (true, true) => unreachable!("a 3×3 tap is cut off at one side only"),
                };
                let (src, off) = if s == 1 {
                    (x_plane, (ki as isize - 1) * w as isize + kj as isize - 1)
                } else {
                    let (rp, cp) = (usize::from(ki != 1), usize::from(kj != 1));
                    let off = -(wo as isize) * isize::from(ki == 0) - isize::from(kj == 0);
                    (&phases[(2 * rp + cp) * plane..][..plane], off)
                };
                let src = &src[(j0 as isize + off) as usize..][..j1 - j0];
                let t = 3 * ki + kj;
                dot_into(&mut lanes[t], &mut rest[t], &d[j0..j1], src);
            }
        }
    }
    for (t, d) in dw_oc.iter_mut().enumerate() {
        *d += fold_lanes(lanes[t], rest[t]);
    }
}

/// The output plane of one of the kernels above: `rows` × `cols`, the columns
/// [1, interior_hi) computed by the flat loop, the others tap by tap.
struct Geometry {
    rows: usize,
    cols: usize,
    interior_hi: usize,
}

impl Geometry {
    fn edge_cols(&self) -> impl Iterator<Item = usize> {
        std::iter::once(0).chain(self.interior_hi.max(1)..self.cols)
    }

    /// The edge columns of out ← bias + Σ over the taps that `at` finds inside the
    /// source, in (ki, kj) order. Run after flat_runs, whose reads have brought the
    /// source into cache.
    #[inline(always)]
    fn edge_columns<T: Float>(
        &self,
        out: &mut [T],
        ki_range: impl Fn(usize) -> (usize, usize),
        at: impl Fn(usize, usize, usize, usize) -> Option<T>,
        weight: impl Fn(usize, usize) -> T,
        bias: T,
    ) {
        for r in 0..self.rows {
            let (k0, k1) = ki_range(r);
            for c in self.edge_cols() {
                let mut acc = bias;
                for ki in k0..k1 {
                    for kj in 0..3 {
                        if let Some(v) = at(r, c, ki, kj) {
                            acc += weight(ki, kj) * v;
                        }
                    }
                }
                out[r * self.cols + c] = acc;
            }
        }
    }

    /// out[j] = init + Σ_{ki in ki_range(row), kj} weight(ki, kj) · src[j + off] for
    /// (src, off) = tap(ki, kj), over the flat outputs [row·cols + 1, row·cols + interior_hi)
    /// of every row, rows with the same taps in one loop (the edge columns in between
    /// get values that edge_columns replaces).
    #[inline(always)]
    fn flat_runs<'a, T: Float>(
        &self,
        out: &mut [T],
        ki_range: impl Fn(usize) -> (usize, usize),
        tap: impl Fn(usize, usize) -> (&'a [T], isize),
        weight: impl Fn(usize, usize) -> T,
        bias: T,
    ) {
        if self.interior_hi <= 1 {
            return;
        }
        let mut r = 0;
        while r < self.rows {
            let (k0, k1) = ki_range(r);
            let mut end = r + 1;
            while end < self.rows && ki_range(end) == (k0, k1) {
                end += 1;
            }
            let (j0, j1) = (r * self.cols + 1, (end - 1) * self.cols + self.interior_hi);
            let src = |t: usize| {
                let (base, off) = tap(k0 + t / 3, t % 3);
                &base[(j0 as isize + off) as usize..][..j1 - j0]
            };
            let wt = |t: usize| weight(k0 + t / 3, t % 3);
            let out = &mut out[j0..j1];
            use std::array::from_fn;
            match k1 - k0 {
                3 => taps_flat::<T, 9>(out, from_fn(src), from_fn(wt), bias),
                2 => taps_flat::<T, 6>(out, from_fn(src), from_fn(wt), bias),
                _ => taps_flat::<T, 3>(out, from_fn(src), from_fn(wt), bias),
            }
            r = end;
        }
    }
}

/// out[i] = init + w[0]·src[0][i] + … + w[K−1]·src[K−1][i], each product added in
/// turn; every source as long as `out`.
#[inline(always)]
fn taps_flat<T: Float, const K: usize>(out: &mut [T], src: [&[T]; K], w: [T; K], bias: T) {
    let n = out.len();
    assert!(src.iter().all(|s| s.len() == n));
    for (i, o) in out.iter_mut().enumerate() {
        let mut acc = bias;
        for k in 0..K {
            acc += w[k] * src[k][i];
        }
        *o = acc;
    }
}

/// lanes, rest += a·b: whole chunks of 64 into lanes[0..64] (four independent vector
/// sums, where one 16-lane sum waits on each add), then chunks of 16 of the remainder
/// into lanes[0..16], then the last elements into `rest`, in order. The order depends
/// on the lengths only: the same bits at every SIMD level and thread count.
#[inline(always)]
fn dot_into<T: Float>(lanes: &mut [T; 64], rest: &mut T, a: &[T], b: &[T]) {
    let n = a.len().min(b.len());
    let (a, b) = (&a[..n], &b[..n]);
    let mut l = *lanes;
    let (ac, bc) = (a.chunks_exact(64), b.chunks_exact(64));
    let (ar, br) = (ac.remainder(), bc.remainder());
    for (ca, cb) in ac.zip(bc) {
        for ((l, &x), &y) in l.iter_mut().zip(ca).zip(cb) {
            *l += x * y;
        }
    }
    let (ac, bc) = (ar.chunks_exact(16), br.chunks_exact(16));
    *rest = ac.remainder().iter().zip(bc.remainder()).fold(*rest, |acc, (&x, &y)| acc + x * y);
    for (ca, cb) in ac.zip(bc) {
        for ((l, &x), &y) in l[..16].iter_mut().zip(ca).zip(cb) {
            *l += x * y;
        }
    }
    *lanes = l;
}

/// Σ of 64 lanes and the rest: the lanes in order, then the rest.
#[inline(always)]
fn fold_lanes<T: Float>(lanes: [T; 64], rest: T) -> T {
    lanes.iter().fold(T::ZERO, |a, &l| a + l) + rest
}

/// phases [4, rows, W_out] = P[rp, cp][r, c] = x_plane[2r + rp, 2c + cp], zero where
/// that lies past the input [H, W]. Each input row is read once, into its even and odd
/// phase rows together.
#[inline(always)]
fn split_phases<T: Float>(phases: &mut Vec<T>, x_plane: &[T], h: usize, w: usize, rows: usize, wo: usize) {
    let plane = rows * wo;
    phases.resize(4 * plane, T::ZERO);
    for rp in 0..2 {
        let (even, odd) = phases[2 * rp * plane..(2 * rp + 2) * plane].split_at_mut(plane);
        for r in 0..rows {
            let (e, o) = (&mut even[r * wo..(r + 1) * wo], &mut odd[r * wo..(r + 1) * wo]);
            let iy = 2 * r + rp;
            if iy >= h {
                e.fill(T::ZERO);
                o.fill(T::ZERO);
                continue;
            }
            deinterleave(e, o, &x_plane[iy * w..(iy + 1) * w]);
            // W odd: the last even column has no odd one to pair with it.
            if w % 2 == 1 {
                o[w / 2..].fill(T::ZERO);
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::super::depthwise::{depthwise_forward_plane_body, depthwise_input_grad_plane_body};
    use super::super::naive::conv2d_naive_backward;
    use super::*;
    use crate::testing::{assert_close, random_vec};
    use proptest::prelude::*;

    proptest! {
        /// Every plane size from 1×1 up, both strides: the same bits as the general
        /// plane kernel (which the conv tests hold to the naive loops).
        #[test]
        fn same_bits_as_the_general_kernel(h in 1usize..20, w in 1usize..40, stride in 1usize..3, seed: u64, bias: bool) {
            let p = Conv2dParams { groups: 1, stride_h: stride, stride_w: stride, ..Conv2dParams::square(1, 1, h, w, 1, 3, 1, 1) };
            prop_assert!(applies(&p));
            let x = random_vec(seed, h * w);
            let taps = random_vec(seed ^ 1, 9);
            let b = if bias { 0.25 } else { 0.0 };
            let (mut fast, mut general) = (vec![f32::NAN; p.out_h() * p.out_w()], vec![0.0; p.out_h() * p.out_w()]);
            forward_plane_body(&mut fast, &x, &taps, b, &p, &mut Vec::new());
            depthwise_forward_plane_body(&mut general, &x, &taps, b, &p);
            let bits = |v: &[f32]| v.iter().map(|v| v.to_bits()).collect::<Vec<_>>();
            prop_assert_eq!(bits(&fast), bits(&general));
        }

        /// The input gradient at both strides: written over NaN, the general plane
        /// kernel's bits from a zero dx; accumulated onto a nonzero dx, close to it.
        #[test]
        fn input_grad_same_bits_as_the_general_kernel(h in 1usize..20, w in 1usize..40, stride in 1usize..3, seed: u64) {
            let p = Conv2dParams { groups: 1, stride_h: stride, stride_w: stride, ..Conv2dParams::square(1, 1, h, w, 1, 3, 1, 1) };
            let dy = random_vec(seed, p.out_h() * p.out_w());
            let taps = random_vec(seed ^ 1, 9);
            let fast = |dx: &mut [f32], store| match stride {
                1 => input_grad_plane_body(dx, store, &dy, &taps, &p, &mut Vec::new()),
                _ => input_grad_s2_plane_body(dx, store, &dy, &taps, &p, &mut Vec::new()),
            };
            let (mut written, mut general) = (vec![f32::NAN; h * w], vec![0.0; h * w]);
            fast(&mut written, GradStore::Write);
            depthwise_input_grad_plane_body(&mut general, &dy, &taps, &p);
            let bits = |v: &[f32]| v.iter().map(|v| v.to_bits()).collect::<Vec<_>>();
            prop_assert_eq!(bits(&written), bits(&general));
            let (mut added, mut general) = (random_vec(seed ^ 2, h * w), random_vec(seed ^ 2, h * w));
            fast(&mut added, GradStore::Add);
            depthwise_input_grad_plane_body(&mut general, &dy, &taps, &p);
            assert_close(&added, &general, 1e-6, "depthwise 3×3 dx onto a nonzero dx");
        }

        /// The weight gradient over a batch, both strides, two output channels per input
        /// channel, accumulated onto a nonzero dw: close to the naive loops.
        #[test]
        fn weight_grad_matches_naive(batch in 1usize..4, h in 1usize..20, w in 1usize..40, stride in 1usize..3, seed: u64) {
            let p = Conv2dParams { groups: 2, stride_h: stride, stride_w: stride, ..Conv2dParams::square(batch, 2, h, w, 4, 3, 1, 1) };
            let x = random_vec(seed, p.x_len());
            let dy = random_vec(seed ^ 1, p.y_len());
            let wt = random_vec(seed ^ 2, p.w_len());
            let start = random_vec(seed ^ 3, p.w_len());
            let (mut fast, mut naive) = (start.clone(), start);
            for (oc, dw_oc) in fast.chunks_exact_mut(9).enumerate() {
                weight_grad_body(dw_oc, &x, &dy, oc, oc / 2, &p, &mut Vec::new(), &mut Vec::new());
            }
            conv2d_naive_backward(None, Some(&mut naive), None, &dy, &x, &wt, &p);
            assert_close(&fast, &naive, 1e-5, "depthwise 3×3 dw");
        }
    }
}
