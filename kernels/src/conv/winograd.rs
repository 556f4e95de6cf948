//! Winograd's minimal filtering F(2×2, 3×3) (Lavin and Gray, "Fast algorithms for
//! convolutional neural networks", CVPR 2016) for the stride-1, padding-1, 3×3
//! convolutions without groups or dilation (most of ResNet50's 3×3 convolutions).
//!
//! The output is cut into 2×2 tiles; tile (ty, tx) of channel k reads the 4×4 input
//! patch d_c at rows 2ty − 1 … 2ty + 2 and columns 2tx − 1 … 2tx + 2 of every input
//! channel c (zero outside the input). With
//!   Bᵀ = [1 0 −1 0; 0 1 1 0; 0 −1 1 0; 0 1 0 −1],  G = [1 0 0; ½ ½ ½; ½ −½ ½; 0 0 1],
//!   Aᵀ = [1 1 1 0; 0 1 −1 −1],
//! the tile is  Y = Aᵀ [ Σ_c (G g_kc Gᵀ) ⊙ (Bᵀ d_c B) ] A.  For each of the 16 positions
//! ξ of the 4×4 transformed domain the sum over c is one matrix product
//!   M_ξ [K, P] = U_ξ [K, C] · V_ξ [C, P],   U_ξ = (G g Gᵀ)_ξ,  V_ξ = (Bᵀ d B)_ξ,
//! P the number of tiles: 16 GEMMs with 4·K·C·P multiplications in all, against
//! 9·K·C·(2·2·P) for the direct convolution, 2.25× fewer. The transforms are adds (and
//! the halves of G, exact in binary), done per tile in parallel over channels.
//!
//! The input gradient of such a convolution is one too: dx = conv(dy, w′) with
//! w′[c, k, i, j] = w[k, c, 2 − i, 2 − j] (the filter flipped, its channels swapped) and
//! the same padding, so [`data_gradient`] runs the forward on dy.
//!
//! Every step is a fixed sequence of operations per element or a faer product, so the
//! result does not depend on the number of threads.

use super::{deinterleave, interleave_with, Conv2dParams};
use crate::matmul::{gemm, MatView};
use crate::simd::simd_dispatch;
use crate::{Float, GradStore, Par};
use rayon::prelude::*;
use std::ops::Range;

/// Whether F(2×2, 3×3) computes this convolution: 3×3, stride 1, padding 1, no
/// dilation, one group, and channels enough that the products dominate the transforms
/// (measured: docs/performance.md).
pub fn applies(p: &Conv2dParams) -> bool {
    let tiles = p.batch * p.in_h.div_ceil(2) * p.in_w.div_ceil(2);
    fits(p) && p.in_channels >= MIN_CHANNELS && p.out_channels >= MIN_CHANNELS && tiles >= MIN_TILES
}

/// The geometry F(2×2, 3×3) computes, whatever the channels.
pub fn fits(p: &Conv2dParams) -> bool {
    p.kernel_h == 3
        && p.kernel_w == 3
        && p.stride_h == 1
        && p.stride_w == 1
        && p.pad_h == 1
        && p.pad_w == 1
        && p.dilation_h == 1
        && p.dilation_w == 1
        && p.groups == 1
}

/// Below this many input or output channels the im2col path is faster (measured, 2
/// threads: 16 channels at 45×80 1.27×, 32 at 23×40 1.13× the im2col time).
pub const MIN_CHANNELS: usize = 64;
/// Below this many output tiles in the batch the filter transform and the thin products
/// cost more than they save (measured one sample at a time: 256 channels at 12×20, 60
/// tiles, 0.93× forward but 1.17× for the input gradient; 512 at 6×10, 15 tiles, 1.9×).
pub const MIN_TILES: usize = 128;

/// U [K, 16·C]: row k holds G g Gᵀ of every filter g = w[k, c] (3×3), position ξ of
/// filter c at column ξ·C + c, so that U_ξ is the column block ξ (read in place).
fn filter_transform<T: Float>(w: &[T], k_out: usize, c_in: usize) -> Vec<T> {
    let mut u = vec![T::ZERO; 16 * k_out * c_in];
    let half = T::from_f64(0.5);
    u.par_chunks_mut(16 * c_in).enumerate().for_each(|(k, row)| {
        for c in 0..c_in {
            let g = &w[(k * c_in + c) * 9..(k * c_in + c) * 9 + 9];
            // t = G g (4×3), then (G g) Gᵀ (4×4).
            let mut t = [T::ZERO; 12];
            for j in 0..3 {
                let (g0, g1, g2) = (g[j], g[3 + j], g[6 + j]);
                t[j] = g0;
                t[3 + j] = (g0 + g1 + g2) * half;
                t[6 + j] = (g0 - g1 + g2) * half;
                t[9 + j] = g2;
            }
            for i in 0..4 {
                let (t0, t1, t2) = (t[3 * i], t[3 * i + 1], t[3 * i + 2]);
                row[(4 * i) * c_in + c] = t0;
                row[(4 * i + 1) * c_in + c] = (t0 + t1 + t2) * half;
                row[(4 * i + 2) * c_in + c] = (t0 - t1 + t2) * half;
                row[(4 * i + 3) * c_in + c] = t2;
            }
        }
    });
    u
}

/// V [C, 16·N·P] of the batch x [N, C, H, W]: row c holds Bᵀ d B of every tile's 4×4
/// patch, position ξ of tile p of sample n at column ξ·N·P + n·P + p (V_ξ is the column
/// block ξ: all samples' tiles in one product).
///
/// A tile row at a time, as vectors across its tiles: tile tx reads columns 2tx − 1 …
/// 2tx + 2, that is, of the row split into its odd and even columns (e[m] = x[2m − 1],
/// o[m] = x[2m], zero outside the input), e[tx], o[tx], e[tx + 1], o[tx + 1]. So Bᵀ d
/// (across the four rows) is computed once on e and o, and d B (across the columns) is
/// one vector operation per position ξ, written to V's contiguous run of the tile row:
/// the same additions per tile as the 4×4 formula, in the same order.
fn input_transform<T: Float>(
    v: &mut [T],
    x: &[T],
    batch: usize,
    c_in: usize,
    h: usize,
    w: usize,
    rows: Range<usize>,
    tw: usize,
) {
    let all = batch * rows.len() * tw;
    v.par_chunks_mut(16 * all).enumerate().take(c_in).for_each_init(
        || vec![T::ZERO; 16 * (tw + 1)],
        |scratch, (c, out)| {
            for n in 0..batch {
                let x_c = &x[(n * c_in + c) * h * w..(n * c_in + c + 1) * h * w];
                input_transform_plane(out, scratch, x_c, n * rows.len() * tw, all, h, w, rows.clone(), tw);
            }
        },
    );
}

simd_dispatch!(fn input_transform_plane<T>(out: &mut [T], scratch: &mut [T], x_c: &[T], first_tile: usize, all: usize, h: usize, w: usize, rows: Range<usize>, tw: usize) => input_transform_plane_body);

/// The tiles of one input plane's tile rows `rows` into `out` [16, all] at columns
/// first_tile…, tile row by tile row.
#[inline(always)]
fn input_transform_plane_body<T: Float>(
    out: &mut [T],     // [16, all]: this channel's row of V
    scratch: &mut [T], // [16, tw + 1]
    x_c: &[T],         // [H, W]
    first_tile: usize,
    all: usize,
    h: usize,
    w: usize,
    rows: Range<usize>,
    tw: usize,
) {
    let len = tw + 1;
    let start = rows.start;
    for ty in rows {
        // The four input rows 2ty − 1 … 2ty + 2, split: rows[2i] = e, rows[2i + 1] = o.
        let (rows, t) = scratch.split_at_mut(8 * len);
        for i in 0..4 {
            let (e, o) = rows[2 * i * len..(2 * i + 2) * len].split_at_mut(len);
            let r = (2 * ty + i) as isize - 1;
            if r < 0 || r >= h as isize {
                e.fill(T::ZERO);
                o.fill(T::ZERO);
                continue;
            }
            split_shifted(e, o, &x_c[r as usize * w..(r as usize + 1) * w]);
        }
        // t = Bᵀ d on e and o: t[2k] = (Bᵀ d)_k on the e columns, t[2k + 1] on the o ones.
        let row = |i: usize, q: usize| &rows[(2 * i + q) * len..(2 * i + q + 1) * len];
        for q in 0..2 {
            let (d0, d1, d2, d3) = (row(0, q), row(1, q), row(2, q), row(3, q));
            let at = |k: usize| (2 * k + q) * len..(2 * k + q + 1) * len;
            combine(&mut t[at(0)], d0, d2, |a, b| a - b);
            combine(&mut t[at(1)], d1, d2, |a, b| a + b);
            combine(&mut t[at(2)], d2, d1, |a, b| a - b);
            combine(&mut t[at(3)], d1, d3, |a, b| a - b);
        }
        // d B across the columns: for tile tx, (t0, t1, t2, t3) = (e[tx], o[tx], e[tx + 1], o[tx + 1]).
        let first = first_tile + (ty - start) * tw;
        for k in 0..4 {
            let (e, o) = (&t[2 * k * len..(2 * k + 1) * len], &t[(2 * k + 1) * len..(2 * k + 2) * len]);
            let dst = |xi: usize| xi * all + first..xi * all + first + tw;
            combine(&mut out[dst(4 * k)], &e[..tw], &e[1..], |a, b| a - b);
            combine(&mut out[dst(4 * k + 1)], &o[..tw], &e[1..], |a, b| a + b);
            combine(&mut out[dst(4 * k + 2)], &e[1..], &o[..tw], |a, b| a - b);
            combine(&mut out[dst(4 * k + 3)], &o[..tw], &o[1..], |a, b| a - b);
        }
    }
}

/// e[m] = x[2m − 1], o[m] = x[2m] for m < e.len() = o.len() = ⌈W / 2⌉ + 1 (zero outside x).
#[inline(always)]
fn split_shifted<T: Float>(e: &mut [T], o: &mut [T], x: &[T]) {
    e.fill(T::ZERO);
    o.fill(T::ZERO);
    deinterleave(o, &mut e[1..], x); // x's even columns are o, its odd ones e shifted by one
}

/// dst[i] = f(a[i], b[i]).
#[inline(always)]
fn combine<T: Float>(dst: &mut [T], a: &[T], b: &[T], f: impl Fn(T, T) -> T) {
    for ((d, &a), &b) in dst.iter_mut().zip(a).zip(b) {
        *d = f(a, b);
    }
}

/// y [N, K, H, W] (+)= Aᵀ m A of every tile, m from M [16, K, N·P]; plus the bias.
/// A tile row at a time, as vectors across its tiles (as the input transform): Aᵀ s
/// across the rows of the 4×4 tiles, then s A across their columns, giving the even and
/// the odd output columns of two output rows, interleaved into y.
#[allow(clippy::too_many_arguments)]
fn output_transform<T: Float>(
    y: &mut [T],
    m: &[T],
    bias: Option<&[T]>,
    k_out: usize,
    h: usize,
    w: usize,
    rows: Range<usize>,
    tw: usize,
    accumulate: bool,
) {
    let tiles = rows.len() * tw;
    let all = y.len() / (k_out * h * w) * tiles;
    let plane = k_out * all;
    y.par_chunks_mut(h * w).enumerate().for_each_init(
        || vec![T::ZERO; 12 * tw],
        |scratch, (nk, y_k)| {
            let (n, k) = (nk / k_out, nk % k_out);
            let b = bias.map_or(T::ZERO, |b| b[k]);
            let first = k * all + n * tiles;
            output_transform_plane(y_k, scratch, m, first, plane, b, h, w, rows.clone(), tw, accumulate);
        },
    );
}

simd_dispatch!(fn output_transform_plane<T>(y_k: &mut [T], scratch: &mut [T], m: &[T], first: usize, plane: usize, b: T, h: usize, w: usize, rows: Range<usize>, tw: usize, accumulate: bool) => output_transform_plane_body);

#[inline(always)]
fn output_transform_plane_body<T: Float>(
    y_k: &mut [T],     // [H, W]: one output plane
    scratch: &mut [T], // [12, tw]
    m: &[T],           // [16, K, N·P]
    first: usize,      // where this plane's tiles start in each M_ξ
    plane: usize,      // K·N·P
    b: T,
    h: usize,
    w: usize,
    rows: Range<usize>,
    tw: usize,
    accumulate: bool,
) {
    let (t, out) = scratch.split_at_mut(8 * tw);
    let start = rows.start;
    for ty in rows {
        let at = first + (ty - start) * tw;
        let s = |xi: usize| &m[xi * plane + at..xi * plane + at + tw];
        // t = Aᵀ s: t[j] = s0j + s1j + s2j, t[4 + j] = s1j − s2j − s3j (s_ij at ξ = 4i + j).
        for j in 0..4 {
            let (s0, s1, s2, s3) = (s(j), s(4 + j), s(8 + j), s(12 + j));
            for ((d, &a), (&b, &c)) in t[j * tw..(j + 1) * tw].iter_mut().zip(s0).zip(s1.iter().zip(s2)) {
                *d = a + b + c;
            }
            for ((d, &a), (&b, &c)) in t[(4 + j) * tw..(5 + j) * tw].iter_mut().zip(s1).zip(s2.iter().zip(s3)) {
                *d = a - b - c;
            }
        }
        for i in 0..2 {
            let row = 2 * ty + i;
            if row >= h {
                continue;
            }
            let ti = |j: usize| &t[(4 * i + j) * tw..(4 * i + j + 1) * tw];
            let (t0, t1, t2, t3) = (ti(0), ti(1), ti(2), ti(3));
            // t A: the even output columns t0 + t1 + t2, the odd ones t1 − t2 − t3.
            let (even, odd) = out.split_at_mut(2 * tw);
            for ((d, &a), (&bb, &c)) in even[..tw].iter_mut().zip(t0).zip(t1.iter().zip(t2)) {
                *d = a + bb + c;
            }
            for ((d, &a), (&bb, &c)) in odd[..tw].iter_mut().zip(t1).zip(t2.iter().zip(t3)) {
                *d = a - bb - c;
            }
            let y_row = &mut y_k[row * w..(row + 1) * w];
            if accumulate {
                interleave_with(y_row, &even[..tw], &odd[..tw], |y, v| y + v + b);
            } else {
                interleave_with(y_row, &even[..tw], &odd[..tw], |_, v| v + b);
            }
        }
    }
}

/// y (+)= conv(x, w) + bias for a convolution `applies` accepts.
#[allow(clippy::too_many_arguments)]
fn run<T: Float>(
    y: &mut [T],
    x: &[T],
    u: &[T],
    bias: Option<&[T]>,
    batch: usize,
    c_in: usize,
    k_out: usize,
    h: usize,
    w: usize,
    accumulate: bool,
    par: Par,
) {
    let (th, tw) = (h.div_ceil(2), w.div_ceil(2));
    // Samples go through together in groups of about GROUP_TILES tiles: enough columns
    // for faer on small maps. A sample of more than MAX_TILES tiles goes through in bands
    // of tile rows instead, so that V and M stay in cache (a whole 180×320 map of 64
    // channels at once made them 59 MB each). Groups and bands depend on the shape only.
    let group = GROUP_TILES.div_ceil(th * tw).clamp(1, batch.max(1));
    let band = if th * tw > MAX_TILES { MAX_TILES.div_ceil(tw).min(th) } else { th };
    let all = group * band * tw;
    let mut v = vec![T::ZERO; 16 * c_in * all];
    let mut m = vec![T::ZERO; 16 * k_out * all];
    for first in (0..batch).step_by(group) {
        let n = group.min(batch - first);
        for ty0 in (0..th).step_by(band) {
            let rows = ty0..(ty0 + band).min(th);
            let cols = n * rows.len() * tw;
            let (v, m) = (&mut v[..16 * c_in * cols], &mut m[..16 * k_out * cols]);
            let x_group = &x[first * c_in * h * w..(first + n) * c_in * h * w];
            input_transform(v, x_group, n, c_in, h, w, rows.clone(), tw);
            // The 16 products side by side, each sequential inside (the bits do not depend
            // on the threads).
            let v = &*v;
            let product = |xi: usize, m_xi: &mut [T]| {
                let lhs = MatView::columns(u, k_out, 16 * c_in, xi * c_in, c_in);
                let rhs = MatView::columns(v, c_in, 16 * cols, xi * cols, cols);
                gemm(m_xi, false, lhs, rhs, T::ONE, Par::Seq);
            };
            match par {
                Par::Rayon(_) => m.par_chunks_mut(k_out * cols).enumerate().for_each(|(xi, m_xi)| product(xi, m_xi)),
                Par::Seq => m.chunks_mut(k_out * cols).enumerate().for_each(|(xi, m_xi)| product(xi, m_xi)),
            }
            let y_group = &mut y[first * k_out * h * w..(first + n) * k_out * h * w];
            output_transform(y_group, m, bias, k_out, h, w, rows, tw, accumulate);
        }
    }
}

/// Tiles a group of samples holds at least (one sample when it has more).
const GROUP_TILES: usize = 512;
/// Tiles one product takes at most (a larger sample goes through in bands of tile rows).
const MAX_TILES: usize = 1024;

/// y = conv(x, w) + bias.
pub fn forward<T: Float>(y: &mut [T], x: &[T], w: &[T], bias: Option<&[T]>, p: &Conv2dParams, par: Par) {
    assert!(fits(p), "winograd: not a 3×3 stride-1 padding-1 convolution");
    let u = filter_transform(w, p.out_channels, p.in_channels);
    run(y, x, &u, bias, p.batch, p.in_channels, p.out_channels, p.in_h, p.in_w, false, par);
}

/// dx += convᵀ(dy, w) = conv(dy, w′) (or dx = …, store Write), w′ the flipped filter
/// with its channels swapped.
pub fn data_gradient<T: Float>(dx: &mut [T], store: GradStore, dy: &[T], w: &[T], p: &Conv2dParams, par: Par) {
    assert!(fits(p), "winograd: not a 3×3 stride-1 padding-1 convolution");
    let (k_out, c_in) = (p.out_channels, p.in_channels);
    let mut flipped = vec![T::ZERO; w.len()];
    for k in 0..k_out {
        for c in 0..c_in {
            for i in 0..3 {
                for j in 0..3 {
                    flipped[((c * k_out + k) * 3 + i) * 3 + j] = w[((k * c_in + c) * 3 + 2 - i) * 3 + 2 - j];
                }
            }
        }
    }
    let u = filter_transform(&flipped, c_in, k_out);
    run(dx, dy, &u, None, p.batch, k_out, c_in, p.in_h, p.in_w, store == GradStore::Add, par);
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::conv::{conv2d_naive_backward, conv2d_naive_forward};
    use crate::testing::{assert_close, random_vec};
    use proptest::prelude::*;

    fn check(batch: usize, c: usize, k: usize, h: usize, w: usize, seed: u64) {
        let p = Conv2dParams::square(batch, c, h, w, k, 3, 1, 1);
        let x = random_vec(seed, p.x_len());
        let wt = random_vec(seed ^ 1, p.w_len());
        let b = random_vec(seed ^ 2, k);
        let (mut fast, mut naive) = (vec![0.0; p.y_len()], vec![0.0; p.y_len()]);
        forward(&mut fast, &x, &wt, Some(&b), &p, Par::rayon(0));
        conv2d_naive_forward(&mut naive, &x, &wt, Some(&b), &p);
        assert_close(&fast, &naive, 1e-5, "winograd forward");
        let dy = random_vec(seed ^ 3, p.y_len());
        let start = random_vec(seed ^ 4, p.x_len());
        let (mut dx_f, mut dx_n) = (start.clone(), start);
        data_gradient(&mut dx_f, GradStore::Add, &dy, &wt, &p, Par::rayon(0));
        conv2d_naive_backward(Some(&mut dx_n), None, None, &dy, &x, &wt, &p);
        assert_close(&dx_f, &dx_n, 1e-5, "winograd data gradient");
    }

    proptest! {
        /// Any sizes (odd ones leave partial tiles), against the seven loops.
        #[test]
        fn winograd_matches_naive(batch in 1usize..3, c in 1usize..6, k in 1usize..6, h in 1usize..9, w in 1usize..9, seed: u64) {
            check(batch, c, k, h, w, seed);
        }
    }

    #[test]
    fn resnet_like_shape_matches_naive() {
        check(2, 16, 24, 9, 14, 5);
    }

    /// A map of more than MAX_TILES tiles goes through in bands of tile rows (here 32
    /// and 4 of its 36; odd sizes, so the last tiles are partial), forward and back.
    #[test]
    fn a_large_map_goes_through_in_bands() {
        assert!(36 * 33 > MAX_TILES && MAX_TILES.div_ceil(33) == 32);
        check(2, 3, 4, 71, 66, 6);
    }

    /// Bitwise the same on one thread and on the pool.
    #[test]
    fn threads_do_not_change_the_bits() {
        let p = Conv2dParams::square(1, 32, 13, 17, 32, 3, 1, 1);
        let (x, w) = (random_vec(9, p.x_len()), random_vec(10, p.w_len()));
        let (mut a, mut b) = (vec![0.0f32; p.y_len()], vec![0.0f32; p.y_len()]);
        forward(&mut a, &x, &w, None, &p, Par::Seq);
        rayon::ThreadPoolBuilder::new()
            .num_threads(3)
            .build()
            .unwrap()
            .install(|| forward(&mut b, &x, &w, None, &p, Par::rayon(0)));
        assert_eq!(a, b);
    }
}

#[cfg(test)]
mod accuracy {
    use super::*;
    use crate::testing::random_vec;

    /// max |f32 − f64| / max |f64| of the output, for the given f32 kernel.
    fn error(p: &Conv2dParams, f: impl Fn(&mut [f32], &[f32], &[f32])) -> f64 {
        let (x, w) = (random_vec(11, p.x_len()), random_vec(12, p.w_len()));
        // ResNet-like scales: unit inputs, He-initialized filters.
        let scale = (2.0 / (9 * p.in_channels) as f64).sqrt() as f32;
        let w: Vec<f32> = w.iter().map(|v| v * scale).collect();
        let mut y32 = vec![0.0f32; p.y_len()];
        f(&mut y32, &x, &w);
        let (x64, w64): (Vec<f64>, Vec<f64>) =
            (x.iter().map(|&v| v as f64).collect(), w.iter().map(|&v| v as f64).collect());
        let mut y64 = vec![0.0f64; p.y_len()];
        crate::conv::conv2d_naive_forward(&mut y64, &x64, &w64, None, p);
        let max = y64.iter().fold(0.0f64, |m, v| m.max(v.abs()));
        y32.iter().zip(&y64).fold(0.0f64, |m, (a, b)| m.max((*a as f64 - b).abs())) / max
    }

    /// On ResNet50's layer1 and layer2 shapes at 180×320, F(2×2, 3×3) in f32 stays within 4× the
    /// im2col path's error against the f64 convolution (measured: docs/performance.md).
    #[test]
    fn winograd_error_on_resnet_shapes() {
        for (c, h, w) in [(64, 45, 80), (128, 23, 40)] {
            let p = Conv2dParams::square(1, c, h, w, c, 3, 1, 1);
            assert!(applies(&p));
            let wino = error(&p, |y, x, w| forward(y, x, w, None, &p, Par::rayon(0)));
            let im2col = error(&p, |y, x, w| super::super::im2col::forward(y, x, w, None, &p, Par::rayon(0)));
            println!("{c}×{h}×{w}: winograd {wino:.2e}, im2col {im2col:.2e}");
            assert!(
                wino <= 4.0 * im2col && wino < 1e-5,
                "{c}×{h}×{w}: winograd {wino:.2e} against im2col {im2col:.2e}"
            );
        }
    }
}
