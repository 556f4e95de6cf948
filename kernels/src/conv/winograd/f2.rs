//! F(2×2, 3×3): 2×2 output tiles from 4×4 input patches (the matrices in mod.rs).

use super::super::{deinterleave, interleave_merging};
use crate::simd::simd_dispatch;
use crate::Float;
use rayon::prelude::*;
use std::ops::Range;

/// Output tile side.
pub(super) const M: usize = 2;
/// Positions of the transformed domain (4 × 4).
pub(super) const POSITIONS: usize = 16;

/// U [K, 16·C]: row k holds G g Gᵀ of every filter g = w[k, c] (3×3), position ξ of
/// filter c at column ξ·C + c, so that U_ξ is the column block ξ (read in place).
pub(super) fn filter_transform<T: Float>(w: &[T], k_out: usize, c_in: usize) -> Vec<T> {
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
/// Scratch per thread for `input_transform_plane`.
pub(super) fn input_scratch(tw: usize) -> usize {
    16 * (tw + 1)
}

// V [C, 16·N·P] of the batch x [N, C, H, W]: row c holds Bᵀ d B of every tile's 4×4
// patch, position ξ of tile p of sample n at column ξ·N·P + n·P + p (V_ξ is the column
// block ξ: all samples' tiles in one product).
//
// A tile row at a time, as vectors across its tiles: tile tx reads columns 2tx − 1 …
// 2tx + 2, that is, of the row split into its odd and even columns (e[m] = x[2m − 1],
// o[m] = x[2m], zero outside the input), e[tx], o[tx], e[tx + 1], o[tx + 1]. So Bᵀ d
// (across the four rows) is computed once on e and o, and d B (across the columns) is
// one vector operation per position ξ, written to V's contiguous run of the tile row:
// the same additions per tile as the 4×4 formula, in the same order.
simd_dispatch!(pub(super) fn input_transform_plane<T>(out: &mut [T], scratch: &mut [T], x_c: &[T], first_tile: usize, all: usize, h: usize, w: usize, rows: Range<usize>, tw: usize) => input_transform_plane_body);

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
/// Scratch per thread for `output_transform_plane`.
pub(super) fn output_scratch(tw: usize) -> usize {
    12 * tw
}

// y [N, K, H, W] (+)= Aᵀ m A of every tile, m from M [K, 16·N·P]; plus the bias.
// A tile row at a time, as vectors across its tiles (as the input transform): Aᵀ s
// across the rows of the 4×4 tiles, then s A across their columns, giving the even and
// the odd output columns of two output rows, interleaved into y.
simd_dispatch!(pub(super) fn output_transform_plane<T>(y_k: &mut [T], scratch: &mut [T], m: &[T], first: usize, xi_stride: usize, b: T, h: usize, w: usize, rows: Range<usize>, tw: usize, accumulate: bool) => output_transform_plane_body);

#[inline(always)]
fn output_transform_plane_body<T: Float>(
    y_k: &mut [T],     // [H, W]: one output plane
    scratch: &mut [T], // [12, tw]
    m: &[T],           // [K, 16·N·P]: M_ξ in columns ξ·N·P…
    first: usize,      // where this plane's tiles start in M_0
    xi_stride: usize,  // N·P: from M_ξ to M_ξ+1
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
        let s = |xi: usize| &m[xi * xi_stride + at..xi * xi_stride + at + tw];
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
                interleave_merging(y_row, &even[..tw], &odd[..tw], |y, v| y + v + b);
            } else {
                interleave_merging(y_row, &even[..tw], &odd[..tw], |_, v| v + b);
            }
        }
    }
}
