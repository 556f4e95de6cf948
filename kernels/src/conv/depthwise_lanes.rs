//! The depthwise 3×3 forward of depthwise3x3.rs for small planes, channels side by
//! side: LANES channels' planes are transposed into one buffer [H·W, LANES], each
//! output position is then one vector of LANES channels,
//!
//!   acc = b;  acc += w[ki, kj] · x[iy, ix]  for the valid taps in (ki, kj) order,
//!   iy = oy·s − 1 + ki,  ix = ox·s − 1 + kj,
//!
//! and the result is transposed back into the output planes. Each lane is one
//! channel's output computed with the same products and adds in the same order as the
//! plane kernel (bias, then one product and one add per valid tap): the same bits.
//!
//! Why: the plane kernel runs each plane as a few flat vector loops and writes its
//! first and last columns again tap by tap; on MobileNetV2's late maps (12×20 and
//! 6×10 at 180×320, up to 960 channels) those loops are a few vectors long and the
//! edge columns a fifth of the outputs, so a plane's setup and scalar edges cost more
//! than its products. Here every output is a vector, whatever the plane's width, and
//! a tap outside the input is a shorter loop for that position, not a scalar pass.

use super::Conv2dParams;
use crate::layout::transpose_forward;
use crate::simd::simd_dispatch;
use crate::Float;

/// Channels computed side by side: one AVX-512 vector of f32.
pub(super) const LANES: usize = 16;

/// Output positions a plane has at most for this kernel; a larger plane goes through the
/// plane kernel (measured with both kernels on MobileNetV2's shapes: docs/performance.md).
pub(super) const MAX_OUTPUTS: usize = 512;

/// Whether planes of this depthwise 3×3 layer (one that depthwise3x3.rs computes) are
/// small enough for this kernel.
pub(super) fn applies(p: &Conv2dParams) -> bool {
    p.out_h() * p.out_w() <= MAX_OUTPUTS
}

simd_dispatch!(pub(super) fn forward_lanes<T>(y: &mut [T], x: &[T], w: &[T], bias: Option<&[T]>, p: &Conv2dParams, scratch: &mut Vec<T>) => forward_lanes_body);

/// y [G, H_out, W_out] = b + the taps w [G, 3, 3] over x [G, H, W] for G ≤ LANES
/// channels (b zero without a bias); `scratch` holds the transposed planes.
#[inline(always)]
fn forward_lanes_body<T: Float>(
    y: &mut [T],
    x: &[T],
    w: &[T],
    bias: Option<&[T]>,
    p: &Conv2dParams,
    scratch: &mut Vec<T>,
) {
    const L: usize = LANES;
    let (h, wd, s) = (p.in_h, p.in_w, p.stride_w);
    let (ho, wo) = (p.out_h(), p.out_w());
    let (hw, hwo, g) = (h * wd, ho * wo, w.len() / 9);
    assert!(g <= L && w.len() == 9 * g, "depthwise lanes: w is not [G ≤ {L}, 3, 3]");
    assert!(x.len() == g * hw && y.len() == g * hwo, "depthwise lanes: x or y is not G planes");
    assert!(bias.is_none_or(|b| b.len() == g), "depthwise lanes: bias is not [G]");
    // Every value read for an output kept is written below; lanes past G hold what an
    // earlier call left and go nowhere.
    let need = (hw + hwo + 10) * L;
    if scratch.len() < need {
        scratch.resize(need, T::ZERO);
    }
    let (xt, rest) = scratch[..need].split_at_mut(hw * L);
    let (yt, rest) = rest.split_at_mut(hwo * L);
    let (wt, b) = rest.split_at_mut(9 * L);
    to_lanes(xt, x, g, hw);
    for c in 0..g {
        for t in 0..9 {
            wt[t * L + c] = w[9 * c + t];
        }
        b[c] = bias.map_or(T::ZERO, |b| b[c]);
    }
    let (xt, b): (&[T], [T; L]) = (xt, (&*b).try_into().expect("L values"));
    let taps: [[T; L]; 9] = std::array::from_fn(|t| wt[t * L..t * L + L].try_into().expect("L values"));
    // Columns whose three taps lie inside the row: 1 ≤ ox < ox_hi (ox·s + 1 ≤ W − 1).
    let ox_hi = if wd >= 2 { ((wd - 2) / s + 1).min(wo) } else { 0 };
    for (oy, yt_row) in yt.chunks_exact_mut(wo * L).enumerate() {
        // ki in [k0, k1): iy = oy·s − 1 + ki in [0, H).
        let (k0, k1) = (usize::from(oy == 0), (h + 1 - oy * s).min(3));
        let row = |ki: usize| &xt[(oy * s + ki - 1) * wd * L..][..wd * L];
        let interior = 1..ox_hi.max(1);
        let t = |ki: usize| [taps[3 * ki], taps[3 * ki + 1], taps[3 * ki + 2]];
        match k1 - k0 {
            3 => interior_row(yt_row, [row(0), row(1), row(2)], [t(0), t(1), t(2)], &b, s, interior),
            2 => interior_row(yt_row, [row(k0), row(k0 + 1)], [t(k0), t(k0 + 1)], &b, s, interior),
            _ => interior_row(yt_row, [row(k0)], [t(k0)], &b, s, interior),
        }
        // The edge columns, tap by tap with only the taps inside the input.
        for ox in std::iter::once(0).chain(ox_hi.max(1)..wo) {
            let (j0, j1) = (usize::from(ox == 0), (wd + 1 - ox * s).min(3));
            let mut acc = b;
            for ki in k0..k1 {
                for kj in j0..j1 {
                    let (wv, xv) = (&taps[3 * ki + kj], &row(ki)[(ox * s + kj - 1) * L..][..L]);
                    for l in 0..L {
                        acc[l] += wv[l] * xv[l];
                    }
                }
            }
            yt_row[ox * L..ox * L + L].copy_from_slice(&acc);
        }
    }
    from_lanes(y, yt, g, hwo);
}

/// xt [len, L] ← the g planes [g, len] side by side (lanes past g left as they were). A
/// whole group transposes in 8 × 8 register blocks (layout.rs); an element-by-element
/// loop became scattered stores, most of the kernel's time.
#[inline(always)]
fn to_lanes<T: Float>(xt: &mut [T], planes: &[T], g: usize, len: usize) {
    if g == LANES {
        transpose_forward(xt, planes, 1, LANES, len);
    } else {
        for (j, xt_j) in xt.chunks_exact_mut(LANES).enumerate() {
            for (c, v) in xt_j[..g].iter_mut().enumerate() {
                *v = planes[c * len + j];
            }
        }
    }
}

/// The g planes [g, len] ← the first g lanes of yt [len, L].
#[inline(always)]
fn from_lanes<T: Float>(planes: &mut [T], yt: &[T], g: usize, len: usize) {
    if g == LANES {
        transpose_forward(planes, yt, 1, len, LANES);
    } else {
        for (c, plane) in planes.chunks_exact_mut(len).enumerate() {
            for (o, yt_j) in plane.iter_mut().zip(yt.chunks_exact(LANES)) {
                *o = yt_j[c];
            }
        }
    }
}

/// The interior outputs `cols` of one output row ([W_out, L] in `out`): b + the K valid
/// input rows' three taps each, in order; `rows` are those input rows ([W, L] each),
/// `taps` their weights. The three taps of ox are the positions ox·s − 1 … ox·s + 1,
/// side by side in a row.
#[inline(always)]
fn interior_row<T: Float, const K: usize>(
    out: &mut [T],
    rows: [&[T]; K],
    taps: [[[T; LANES]; 3]; K],
    b: &[T; LANES],
    s: usize,
    cols: std::ops::Range<usize>,
) {
    const L: usize = LANES;
    for ox in cols {
        let mut acc = *b;
        for k in 0..K {
            let x: &[T; 3 * L] = rows[k][(ox * s - 1) * L..][..3 * L].try_into().expect("3 L values");
            for kj in 0..3 {
                for l in 0..L {
                    acc[l] += taps[k][kj][l] * x[kj * L + l];
                }
            }
        }
        out[ox * L..ox * L + L].copy_from_slice(&acc);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::conv::depthwise::depthwise3x3_forward_plane;
    use crate::simd::{with_level_cap, Level};
    use crate::testing::random_vec;

    /// Every lane is bit for bit the plane kernel's output of its channel: strides 1
    /// and 2, planes from 1×1 to MobileNetV2's 12×20 and 6×10, odd sizes, fewer
    /// channels than lanes, with and without a bias, at every SIMD level, in f32 and
    /// f64; one scratch for all the calls, so each finds what the one before left.
    #[test]
    fn each_lane_gives_the_bits_of_the_plane_kernel() {
        check::<f32>();
        check::<f64>();
    }

    fn check<T: Float>() {
        let shapes = [(12, 20), (6, 10), (23, 40), (1, 1), (1, 7), (5, 1), (2, 2), (3, 3), (7, 9), (13, 11), (4, 17)];
        let mut scratch = Vec::new();
        let bits = |v: &[T]| v.iter().map(|x| x.to_f64().to_bits()).collect::<Vec<_>>();
        for (seed, &(h, w)) in shapes.iter().enumerate() {
            for (s, g, with_bias) in [(1, 16, true), (2, 16, false), (1, 5, false), (2, 11, true)] {
                let p = Conv2dParams { groups: g, ..Conv2dParams::square(1, g, h, w, g, 3, s, 1) };
                let seed = seed as u64 * 10 + s as u64;
                let random = |seed, len| random_vec(seed, len).into_iter().map(|v| T::from_f64(v as f64)).collect();
                let (x, wt, b): (Vec<T>, Vec<T>, Vec<T>) =
                    (random(seed, p.x_len()), random(seed + 1, p.w_len()), random(seed + 2, g));
                let bias = with_bias.then_some(&b[..]);
                let hwo = p.out_h() * p.out_w();
                let mut want = vec![T::ZERO; g * hwo];
                let mut phases = Vec::new();
                for (c, plane) in want.chunks_exact_mut(hwo).enumerate() {
                    let b = bias.map_or(T::ZERO, |b| b[c]);
                    let x_c = &x[c * h * w..][..h * w];
                    depthwise3x3_forward_plane(plane, x_c, &wt[9 * c..9 * c + 9], b, &p, &mut phases);
                }
                for level in [Level::Avx512, Level::Avx2, Level::Baseline] {
                    let mut got = vec![T::from_f64(f64::NAN); g * hwo];
                    with_level_cap(level, || forward_lanes(&mut got, &x, &wt, bias, &p, &mut scratch));
                    assert_eq!(bits(&got), bits(&want), "{} {h}×{w} stride {s}, {g} channels, {level:?}", T::NAME);
                }
            }
        }
    }
}
