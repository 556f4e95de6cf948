//! The weight gradient of a convolution through F(4×4, 3×3) (f4.rs's matrices).
//!
//! The forward is, per tile, Y = Aᵀ M A with M = Σ_c U_c ⊙ V_c and U = G g Gᵀ. Its
//! adjoint, for an output gradient dY [4, 4] per tile (zero past the output's edge):
//!   dM = A dY Aᵀ [6, 6],   dU_ξ [K, C] = Σ_tiles dM_ξ [K, P] · V_ξᵀ [P, C],
//!   dg = Gᵀ dU G [3, 3],
//! so the 9·K·C·16·P multiply-adds of im2col's product become 36·K·C·P in 36 products
//! (4× fewer), besides the transforms: V as the forward's, dM as vectors across a tile
//! row (dy's rows split into their four column phases, q_r[m] = dy[4m + r]), and dg per
//! filter in f64.

use super::super::phases::deinterleave4;
use super::f4::{block, block_mut, blocks, lanes, runs, G, L, POSITIONS, SLACK};
use super::{over_channels, Tile};
use crate::matmul::{gemm, MatView};
use crate::simd::simd_dispatch;
use crate::{Float, Par};
use rayon::prelude::*;
use std::ops::Range;

/// (A d)_i for i = 0…5 of four vectors d (rows or column phases of dY), in blocks of L:
///   A = [1 0 0 0; 1 1 1 1; 1 −1 1 −1; 1 2 4 8; 1 −2 4 −8; 0 0 0 1].
#[inline(always)]
fn a6<T: Float>(
    o0: &mut [T],
    o1: &mut [T],
    o2: &mut [T],
    o3: &mut [T],
    o4: &mut [T],
    o5: &mut [T],
    [d0, d1, d2, d3]: [&[T]; 4],
) {
    let (two, four) = (T::from_f64(2.0), T::from_f64(4.0));
    for b in (0..o0.len()).step_by(L) {
        let (a0, a1, a2, a3) = (*block(d0, b), *block(d1, b), *block(d2, b), *block(d3, b));
        let r1 = lanes([&a0, &a1, &a2, &a3, &a3], |[a0, a1, a2, a3, _]| (a0 + a2) + (a1 + a3));
        let r2 = lanes([&a0, &a1, &a2, &a3, &a3], |[a0, a1, a2, a3, _]| (a0 + a2) - (a1 + a3));
        let r3 = lanes([&a0, &a1, &a2, &a3, &a3], |[a0, a1, a2, a3, _]| (a0 + four * a2) + two * (a1 + four * a3));
        let r4 = lanes([&a0, &a1, &a2, &a3, &a3], |[a0, a1, a2, a3, _]| (a0 + four * a2) - two * (a1 + four * a3));
        *block_mut(o0, b) = a0;
        *block_mut(o1, b) = r1;
        *block_mut(o2, b) = r2;
        *block_mut(o3, b) = r3;
        *block_mut(o4, b) = r4;
        *block_mut(o5, b) = a3;
    }
}

/// dM [K, 36·(N·P + SLACK)] of dy [N, K, H, W] (the layout of V, with K for C): row k
/// holds A dY Aᵀ of every tile of the tile rows `rows`.
fn output_adjoint<T: Float>(
    dm: &mut [T],
    dy: &[T],
    batch: usize,
    k_out: usize,
    (h, w): (usize, usize),
    rows: Range<usize>,
    tw: usize,
) {
    let (tiles, all) = (rows.len() * tw, batch * rows.len() * tw + SLACK);
    let sizes = ((batch, k_out, h * w), (POSITIONS, all, tiles));
    over_channels(dm, dy, sizes.0, sizes.1, 40 * blocks(tw), |out, scratch, dy_k, first| {
        output_adjoint_plane(out, scratch, dy_k, first, all, h, w, rows.clone(), tw)
    });
}

simd_dispatch!(fn output_adjoint_plane<T>(out: &mut [T], scratch: &mut [T], dy_k: &[T], first_tile: usize, all: usize, h: usize, w: usize, rows: Range<usize>, tw: usize) => output_adjoint_plane_body);

/// One output plane's tiles: its four rows per tile row split into phases, A d across
/// the rows (per phase), then A across the columns (per transformed row i), into dM.
#[inline(always)]
fn output_adjoint_plane_body<T: Float>(
    out: &mut [T],     // [36, all]: this channel's row of dM
    scratch: &mut [T], // [40 · blocks(tw)]
    dy_k: &[T],        // [H, W]
    first_tile: usize,
    all: usize,
    h: usize,
    w: usize,
    rows: Range<usize>,
    tw: usize,
) {
    let n = blocks(tw);
    // phases[(4a + r)·n…]: phase r of dY row a; t[(6r + i)·n…]: (A d)_i of phase r.
    let (phases, rest) = scratch.split_at_mut(16 * n);
    let t = &mut rest[..24 * n];
    let start = rows.start;
    for ty in rows {
        phases.fill(T::ZERO);
        for a in 0..4 {
            let row = 4 * ty + a;
            if row < h {
                let ph = &mut phases[4 * a * n..4 * (a + 1) * n];
                let (q0, rest) = ph.split_at_mut(n);
                let (q1, rest) = rest.split_at_mut(n);
                let (q2, q3) = rest.split_at_mut(n);
                deinterleave4([q0, q1, q2, q3], &dy_k[row * w..(row + 1) * w]);
            }
        }
        for r in 0..4 {
            let d = |a: usize| &phases[(4 * a + r) * n..(4 * a + r + 1) * n];
            let [o0, o1, o2, o3, o4, o5] = runs(&mut t[6 * r * n..6 * (r + 1) * n], n, n);
            a6(o0, o1, o2, o3, o4, o5, [d(0), d(1), d(2), d(3)]);
        }
        let first = first_tile + (ty - start) * tw;
        for i in 0..6 {
            let ph = |r: usize| &t[(6 * r + i) * n..(6 * r + i + 1) * n];
            // Positions 6i … 6i + 5: runs of `out`, `all` apart (n ≥ tw long: f4.rs's L).
            let [o0, o1, o2, o3, o4, o5] = runs(&mut out[6 * i * all + first..], all, n);
            a6(o0, o1, o2, o3, o4, o5, [ph(0), ph(1), ph(2), ph(3)]);
        }
    }
}

/// dw [K, C, 3, 3] += the weight gradient of the stride-1, padding-1 3×3 convolution of
/// x [N, C, H, W] with output gradient dy [N, K, H, W]. Groups of samples and bands of
/// tile rows as the forward's (`group` samples, `band` tile rows); dU accumulates over
/// them in order, so the bits depend on the shape only.
pub(super) fn weight_gradient<T: Float>(
    dw: &mut [T],
    dy: &[T],
    x: &[T],
    batch: usize,
    c_in: usize,
    k_out: usize,
    (h, w): (usize, usize),
    (group, band): (usize, usize),
    par: Par,
) {
    let (th, tw) = (h.div_ceil(4), w.div_ceil(4));
    let all = group * band * tw;
    let mut v = vec![T::ZERO; POSITIONS * c_in * (all + SLACK)];
    let mut dm = vec![T::ZERO; POSITIONS * k_out * (all + SLACK)];
    let mut du = vec![T::ZERO; POSITIONS * k_out * c_in];
    let mut started = false;
    for first in (0..batch).step_by(group) {
        let n = group.min(batch - first);
        for ty0 in (0..th).step_by(band) {
            let rows = ty0..(ty0 + band).min(th);
            let cols = n * rows.len() * tw;
            let stride = cols + SLACK;
            let (v, dm) = (&mut v[..POSITIONS * c_in * stride], &mut dm[..POSITIONS * k_out * stride]);
            Tile::F4.input_transform(
                v,
                &x[first * c_in * h * w..(first + n) * c_in * h * w],
                n,
                c_in,
                (h, w),
                rows.clone(),
                tw,
            );
            output_adjoint(dm, &dy[first * k_out * h * w..(first + n) * k_out * h * w], n, k_out, (h, w), rows, tw);
            let (v, dm) = (&*v, &*dm);
            let product = |xi: usize, du_xi: &mut [T]| {
                let lhs = MatView::columns(dm, k_out, POSITIONS * stride, xi * stride, cols);
                let rhs = MatView::columns(v, c_in, POSITIONS * stride, xi * stride, cols).t();
                gemm(du_xi, started, lhs, rhs, T::ONE, Par::Seq);
            };
            match par {
                Par::Rayon(_) => du.par_chunks_mut(k_out * c_in).enumerate().for_each(|(xi, d)| product(xi, d)),
                Par::Seq => du.chunks_mut(k_out * c_in).enumerate().for_each(|(xi, d)| product(xi, d)),
            }
            started = true;
        }
    }
    filter_gradient(dw, &du, k_out, c_in);
}

/// dw[k, c] += Gᵀ dU_kc G (3×3 from 6×6) for every filter, in f64; dU [36, K, C]. As
/// vectors across the filters of row k (each position of dU is a run of C there), as
/// f4.rs's filter transform.
fn filter_gradient<T: Float>(dw: &mut [T], du: &[T], k_out: usize, c_in: usize) {
    let plane = k_out * c_in;
    dw.par_chunks_mut(9 * c_in).enumerate().for_each_init(
        || vec![0.0f64; 27 * c_in],
        |scratch, (k, dw_k)| {
            // s[(6a + j)·C + c] = (Gᵀ dU_kc)[a][j]; g[(3a + b)·C + c] = (s G)[a][b].
            let (s, g) = scratch.split_at_mut(18 * c_in);
            let d = |xi: usize| &du[xi * plane + k * c_in..xi * plane + (k + 1) * c_in];
            for a in 0..3 {
                for j in 0..6 {
                    let out = &mut s[(6 * a + j) * c_in..(6 * a + j + 1) * c_in];
                    out.fill(0.0);
                    for (i, gi) in G.iter().enumerate() {
                        for (o, &v) in out.iter_mut().zip(d(6 * i + j)) {
                            *o += gi[a] * v.to_f64();
                        }
                    }
                }
            }
            for a in 0..3 {
                for b in 0..3 {
                    let out = &mut g[(3 * a + b) * c_in..(3 * a + b + 1) * c_in];
                    out.fill(0.0);
                    for (j, gj) in G.iter().enumerate() {
                        for (o, &v) in out.iter_mut().zip(&s[(6 * a + j) * c_in..(6 * a + j + 1) * c_in]) {
                            *o += v * gj[b];
                        }
                    }
                }
            }
            for (c, dst) in dw_k.chunks_exact_mut(9).enumerate() {
                for (l, d) in dst.iter_mut().enumerate() {
                    *d = T::from_f64(d.to_f64() + g[l * c_in + c]);
                }
            }
        },
    );
}
