//! F(4×4, 3×3): 4×4 output tiles from 6×6 input patches, with the interpolation points
//! 0, ±1, ±2 and ∞ (Lavin and Gray's matrices):
//!   Bᵀ = [4  0 −5  0 1 0;   G = [ 1/4    0     0  ;   Aᵀ = [1 1  1 1  1 0;
//!         0 −4 −4  1 1 0;         −1/6  −1/6  −1/6 ;         0 1 −1 2 −2 0;
//!         0  4 −4 −1 1 0;         −1/6   1/6  −1/6 ;         0 1  1 4  4 0;
//!         0 −2 −1  2 1 0;          1/24  1/12  1/6 ;         0 1 −1 8 −8 1]
//!         0  2 −1 −2 1 0;          1/24 −1/12  1/6 ;
//!         0  4  0 −5 0 1]           0     0     1  ]
//! Tile (ty, tx) reads input rows 4ty − 1 … 4ty + 4 and columns 4tx − 1 … 4tx + 4; its
//! 36 transformed positions make 36 products of K·C·P multiply-adds, against
//! 9·K·C·16·P for the direct convolution: 4× fewer. G's sixths are not exact in
//! binary, so the filter transform runs in f64 and rounds once; the input and output
//! transforms are adds and multiplications by 2, 4, 5 and 8.
//!
//! As in f2.rs, the input and output transforms run a tile row at a time as vectors
//! across its tiles. A row of the input is split into its four column phases, shifted by
//! one: p_r[m] = x[4m − 1 + r] (zero outside), so tile tx's six columns are p_0[tx],
//! p_1[tx], p_2[tx], p_3[tx], p_0[tx + 1], p_1[tx + 1].

use super::super::phases::{deinterleave4, interleave4_merging};
use crate::simd::simd_dispatch;
use crate::Float;
use rayon::prelude::*;
use std::ops::Range;

/// Output tile side.
pub(super) const M: usize = 4;
/// Positions of the transformed domain (6 × 6).
pub(super) const POSITIONS: usize = 36;
/// The transforms run in blocks of L tiles (one AVX-512 vector of f32): a tile row of a
/// ResNet50 map is 10–20 tiles, too short for the compiler's vector loops, which left
/// them in 4-wide and scalar remainders. A tile row's last block runs past its end: into
/// the next row's tiles (written after it) or into SLACK columns at the end of each of
/// V's position blocks (never read by the products), and reads as far past the end of M.
pub(super) const L: usize = 16;
/// Columns past the tiles in each position block of V, and values past the end of M.
pub(super) const SLACK: usize = L;

/// n rounded up to whole blocks.
pub(super) fn blocks(n: usize) -> usize {
    n.div_ceil(L) * L
}

/// G [6, 3], in f64 (its sixths are not exact in binary).
pub(super) const G: [[f64; 3]; 6] = [
    [1.0 / 4.0, 0.0, 0.0],
    [-1.0 / 6.0, -1.0 / 6.0, -1.0 / 6.0],
    [-1.0 / 6.0, 1.0 / 6.0, -1.0 / 6.0],
    [1.0 / 24.0, 1.0 / 12.0, 1.0 / 6.0],
    [1.0 / 24.0, -1.0 / 12.0, 1.0 / 6.0],
    [0.0, 0.0, 1.0],
];

/// U [K, 36·C]: row k holds G g Gᵀ of every filter g = w[k, c], position ξ of filter c
/// at column ξ·C + c. In f64, as vectors across the filters of row k (each position is a
/// contiguous run of C there): one filter at a time in scalar code took as long as the
/// convolution itself for ResNet50's 512-channel filters.
pub(super) fn filter_transform<T: Float>(w: &[T], k_out: usize, c_in: usize) -> Vec<T> {
    let mut u = vec![T::ZERO; POSITIONS * k_out * c_in];
    u.par_chunks_mut(POSITIONS * c_in).enumerate().for_each_init(
        || vec![0.0f64; 27 * c_in],
        |scratch, (k, row)| {
            // g[l·C + c] = w[k, c, l / 3, l % 3]; t[(3i + j)·C + c] = (G g_c)[i][j].
            let (g, t) = scratch.split_at_mut(9 * c_in);
            for (c, filter) in w[k * c_in * 9..(k + 1) * c_in * 9].chunks_exact(9).enumerate() {
                for (l, &v) in filter.iter().enumerate() {
                    g[l * c_in + c] = v.to_f64();
                }
            }
            let g = |l: usize| &g[l * c_in..(l + 1) * c_in];
            for (i, gi) in G.iter().enumerate() {
                for j in 0..3 {
                    let (g0, g1, g2) = (g(j), g(3 + j), g(6 + j));
                    let out = &mut t[(3 * i + j) * c_in..(3 * i + j + 1) * c_in];
                    for (((o, &a), &b), &c) in out.iter_mut().zip(g0).zip(g1).zip(g2) {
                        *o = gi[0] * a + gi[1] * b + gi[2] * c;
                    }
                }
            }
            for i in 0..6 {
                let ti = |l: usize| &t[(3 * i + l) * c_in..(3 * i + l + 1) * c_in];
                let (t0, t1, t2) = (ti(0), ti(1), ti(2));
                for (j, gj) in G.iter().enumerate() {
                    let out = &mut row[(6 * i + j) * c_in..(6 * i + j + 1) * c_in];
                    for (((o, &a), &b), &c) in out.iter_mut().zip(t0).zip(t1).zip(t2) {
                        *o = T::from_f64(a * gj[0] + b * gj[1] + c * gj[2]);
                    }
                }
            }
        },
    );
    u
}

/// (Bᵀ d)_k for k = 0…5 of six vectors d (rows or columns of the patches), element by
/// element: o_k[i] = Σ_j Bᵀ[k][j] d_j[i], each in the grouping below, for every block
/// of L of o's length (a multiple of L). Separate slices (not arrays of them), so that
/// the compiler knows they do not overlap.
#[inline(always)]
fn bt<T: Float>(
    o0: &mut [T],
    o1: &mut [T],
    o2: &mut [T],
    o3: &mut [T],
    o4: &mut [T],
    o5: &mut [T],
    [d0, d1, d2, d3, d4, d5]: [&[T]; 6],
) {
    let (four, five, two) = (T::from_f64(4.0), T::from_f64(5.0), T::from_f64(2.0));
    for b in (0..o0.len()).step_by(L) {
        // Loaded into registers, computed, then stored: the compiler cannot tell the
        // outputs from the inputs otherwise, and left every lane scalar.
        let (a0, a1, a2) = (*block(d0, b), *block(d1, b), *block(d2, b));
        let (a3, a4, a5) = (*block(d3, b), *block(d4, b), *block(d5, b));
        let r0 = lanes([&a0, &a2, &a4, &a4, &a4], |[a0, a2, a4, _, _]| four * a0 - five * a2 + a4);
        let r1 = lanes([&a1, &a2, &a3, &a4, &a4], |[a1, a2, a3, a4, _]| (a3 + a4) - four * (a1 + a2));
        let r2 = lanes([&a1, &a2, &a3, &a4, &a4], |[a1, a2, a3, a4, _]| (a4 - a3) + four * (a1 - a2));
        let r3 = lanes([&a1, &a2, &a3, &a4, &a4], |[a1, a2, a3, a4, _]| (a4 - a2) + two * (a3 - a1));
        let r4 = lanes([&a1, &a2, &a3, &a4, &a4], |[a1, a2, a3, a4, _]| (a4 - a2) - two * (a3 - a1));
        let r5 = lanes([&a1, &a3, &a5, &a5, &a5], |[a1, a3, a5, _, _]| four * a1 - five * a3 + a5);
        *block_mut(o0, b) = r0;
        *block_mut(o1, b) = r1;
        *block_mut(o2, b) = r2;
        *block_mut(o3, b) = r3;
        *block_mut(o4, b) = r4;
        *block_mut(o5, b) = r5;
    }
}

/// (Aᵀ s)_r for r = 0…3 of six vectors s, element by element (Aᵀ above), as `bt`.
#[inline(always)]
fn at<T: Float>(o0: &mut [T], o1: &mut [T], o2: &mut [T], o3: &mut [T], [s0, s1, s2, s3, s4, s5]: [&[T]; 6]) {
    let (two, four, eight) = (T::from_f64(2.0), T::from_f64(4.0), T::from_f64(8.0));
    for b in (0..o0.len()).step_by(L) {
        let (t0, t1, t2) = (*block(s0, b), *block(s1, b), *block(s2, b));
        let (t3, t4, t5) = (*block(s3, b), *block(s4, b), *block(s5, b));
        let r0 = lanes([&t0, &t1, &t2, &t3, &t4], |[s0, s1, s2, s3, s4]| s0 + (s1 + s2) + (s3 + s4));
        let r1 = lanes([&t1, &t2, &t3, &t4, &t4], |[s1, s2, s3, s4, _]| (s1 - s2) + two * (s3 - s4));
        let r2 = lanes([&t1, &t2, &t3, &t4, &t4], |[s1, s2, s3, s4, _]| (s1 + s2) + four * (s3 + s4));
        let r3 = lanes([&t1, &t2, &t3, &t4, &t5], |[s1, s2, s3, s4, s5]| (s1 - s2) + eight * (s3 - s4) + s5);
        *block_mut(o0, b) = r0;
        *block_mut(o1, b) = r1;
        *block_mut(o2, b) = r2;
        *block_mut(o3, b) = r3;
    }
}

/// f([a[i], b[i], c[i], d[i], e[i]]) for the L lanes of a block, as zipped iterators
/// (which the compiler turns into vector instructions; indexed lanes stayed scalar).
/// Formulas of fewer inputs repeat one.
#[inline(always)]
pub(super) fn lanes<T: Float>([a, b, c, d, e]: [&[T; L]; 5], f: impl Fn([T; 5]) -> T) -> [T; L] {
    let mut o = [T::ZERO; L];
    let ins = a.iter().zip(b).zip(c.iter().zip(d)).zip(e);
    for (o, (((&a, &b), (&c, &d)), &e)) in o.iter_mut().zip(ins) {
        *o = f([a, b, c, d, e]);
    }
    o
}

/// The block of L values at b (a fixed length, so the loop over it is vectors).
#[inline(always)]
pub(super) fn block<T>(s: &[T], b: usize) -> &[T; L] {
    s[b..b + L].try_into().expect("L values")
}

#[inline(always)]
pub(super) fn block_mut<T>(s: &mut [T], b: usize) -> &mut [T; L] {
    (&mut s[b..b + L]).try_into().expect("L values")
}

/// N disjoint runs of `len` values of s, the k-th at k · stride (stride ≥ len), by
/// splitting (an array built by a closure stayed an opaque call).
#[inline(always)]
pub(super) fn runs<T, const N: usize>(s: &mut [T], stride: usize, len: usize) -> [&mut [T]; N] {
    let mut rest = s;
    let mut out: [&mut [T]; N] = [(); N].map(|_| Default::default());
    for o in out.iter_mut() {
        let whole = std::mem::take(&mut rest);
        let (head, tail) = whole.split_at_mut(stride.min(whole.len()));
        rest = tail;
        *o = &mut head[..len];
    }
    out
}
/// Scratch per thread for `input_transform_plane` over `rows` tile rows.
pub(super) fn input_scratch(tw: usize, rows: usize) -> usize {
    (4 * (4 * rows + 3) + 24) * (blocks(tw) + L)
}

// V [C, 36·(N·P + SLACK)] of the batch x [N, C, H, W] (layout as f2.rs's, each
// position block SLACK columns longer).
simd_dispatch!(pub(super) fn input_transform_plane<T>(out: &mut [T], scratch: &mut [T], x_c: &[T], first_tile: usize, all: usize, h: usize, w: usize, rows: Range<usize>, tw: usize) => input_transform_plane_body);

/// The tiles of one input plane's tile rows `rows` into `out` [36, all] at columns
/// first_tile…: the input rows these tiles read split into phases (once: neighbouring
/// tile rows share two input rows), Bᵀ d across the rows (per phase), then d B across
/// the columns (per transformed row k), written to V.
#[inline(always)]
fn input_transform_plane_body<T: Float>(
    out: &mut [T],     // [36, all]: this channel's row of V
    scratch: &mut [T], // [(4 · (4 · rows + 3) + 24) · (blocks(tw) + L)]
    x_c: &[T],         // [H, W]
    first_tile: usize,
    all: usize,
    h: usize,
    w: usize,
    rows: Range<usize>,
    tw: usize,
) {
    // Each phase and row of t is `len` long: whole blocks of the tile row, and the one
    // more value that tile tw − 1 reads.
    let (n, len) = (blocks(tw), blocks(tw) + L);
    let start = rows.start;
    // Input rows 4·start − 1 … 4·end + 4 (those outside the input are zeros), each as its
    // four phases: split[(4·i + r)·len…] is phase r of row 4·start − 1 + i.
    let count = 4 * rows.len() + 2;
    let (split, rest) = scratch.split_at_mut(4 * (count + 1) * len);
    let t = &mut rest[..24 * len];
    split.fill(T::ZERO);
    for i in 0..count {
        let r = (4 * start + i) as isize - 1;
        if r >= 0 && r < h as isize {
            let ph = &mut split[4 * i * len..4 * (i + 1) * len];
            split_phases(ph, &x_c[r as usize * w..(r as usize + 1) * w], len);
        }
    }
    for ty in rows {
        let phases = &split[4 * 4 * (ty - start) * len..];
        for q in 0..4 {
            let d = |i: usize| &phases[(4 * i + q) * len..(4 * i + q + 1) * len];
            let [o0, o1, o2, o3, o4, o5] = runs(&mut t[6 * q * len..6 * (q + 1) * len], len, len);
            bt(o0, o1, o2, o3, o4, o5, [d(0), d(1), d(2), d(3), d(4), d(5)]);
        }
        let first = first_tile + (ty - start) * tw;
        for k in 0..6 {
            let ph = |r: usize| &t[(6 * r + k) * len..(6 * r + k + 1) * len];
            let cols = [&ph(0)[..n], &ph(1)[..n], &ph(2)[..n], &ph(3)[..n], &ph(0)[1..=n], &ph(1)[1..=n]];
            // Positions 6k … 6k + 5: runs of `out`, `all` apart (n ≥ tw long: see L).
            let [o0, o1, o2, o3, o4, o5] = runs(&mut out[6 * k * all + first..], all, n);
            bt(o0, o1, o2, o3, o4, o5, cols);
        }
    }
}

/// ph [4, len] = the phases p_r[m] = x[4m − 1 + r] of one input row (zeroed by the
/// caller): the unshifted phases x[4m + r] are p_1, p_2, p_3 and p_0 one further on.
#[inline(always)]
fn split_phases<T: Float>(ph: &mut [T], x: &[T], len: usize) {
    let (p0, rest) = ph.split_at_mut(len);
    let (p1, rest) = rest.split_at_mut(len);
    let (p2, p3) = rest.split_at_mut(len);
    deinterleave4([p1, p2, p3, &mut p0[1..]], x);
}
/// Scratch per thread for `output_transform_plane`.
pub(super) fn output_scratch(tw: usize) -> usize {
    28 * blocks(tw)
}

// y [N, K, H, W] (+)= Aᵀ m A of every tile, m from M [K, 36·N·P]; plus the bias.
simd_dispatch!(pub(super) fn output_transform_plane<T>(y_k: &mut [T], scratch: &mut [T], m: &[T], first: usize, xi_stride: usize, b: T, h: usize, w: usize, rows: Range<usize>, tw: usize, accumulate: bool) => output_transform_plane_body);

/// Aᵀ s across the rows of the 6×6 tiles (t [6, 4, tw]), then t A across their columns:
/// four output rows, each as its four column phases, interleaved into y.
#[inline(always)]
fn output_transform_plane_body<T: Float>(
    y_k: &mut [T],     // [H, W]: one output plane
    scratch: &mut [T], // [28 · blocks(tw)]
    m: &[T],           // [K, 36·N·P]: M_ξ in columns ξ·N·P…; and SLACK values more
    first: usize,      // where this plane's tiles start in M_0
    xi_stride: usize,  // N·P: from M_ξ to M_ξ+1
    b: T,
    h: usize,
    w: usize,
    rows: Range<usize>,
    tw: usize,
    accumulate: bool,
) {
    let n = blocks(tw);
    let (t, phases) = scratch.split_at_mut(24 * n);
    let start = rows.start;
    for ty in rows {
        let base = first + (ty - start) * tw;
        let s = |xi: usize| &m[xi * xi_stride + base..xi * xi_stride + base + n];
        // t[(4j + a)·n…] = (Aᵀ s)_a of column j.
        for j in 0..6 {
            let [o0, o1, o2, o3] = runs(&mut t[4 * j * n..4 * (j + 1) * n], n, n);
            at(o0, o1, o2, o3, [s(j), s(6 + j), s(12 + j), s(18 + j), s(24 + j), s(30 + j)]);
        }
        for a in 0..4 {
            let row = 4 * ty + a;
            if row >= h {
                continue;
            }
            let col = |j: usize| &t[(4 * j + a) * n..(4 * j + a + 1) * n];
            let [p0, p1, p2, p3] = runs(phases, n, n);
            at(p0, p1, p2, p3, [col(0), col(1), col(2), col(3), col(4), col(5)]);
            // Output column 4m + r is phase r at m.
            let ph = |r: usize| &phases[r * n..(r + 1) * n];
            let y_row = &mut y_k[row * w..(row + 1) * w];
            if accumulate {
                interleave4_merging(y_row, [ph(0), ph(1), ph(2), ph(3)], |y, v| y + v + b);
            } else {
                interleave4_merging(y_row, [ph(0), ph(1), ph(2), ph(3)], |_, v| v + b);
            }
        }
    }
}
