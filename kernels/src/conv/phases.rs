//! Rows split into their column phases and merged back: the stride-2 kernels and the
//! Winograd transforms work on the phases of a row (phase r of a split by s holds
//! columns s·m + r), so that their vector lanes run along m.
//!
//! A split or a merge only moves values, so every version below gives the same bits.
//! The compiler makes scalar moves of the loops over any length, and gathers and
//! scatters of the loops of fixed length (no faster). With f32 on an AVX-512 CPU the
//! phases go through `vpermt2ps` instead, 16 values of each phase at a time: two
//! permutes per 32 values for two phases, eight per 64 for four, with masked loads
//! and stores for a row's last, partial block.

use crate::simd::{level, Level};
use crate::Float;

/// Phase values per block: one AVX-512 vector of f32.
const L: usize = 16;

/// Whether the permute versions below run: T is f32 and the CPU (as capped) has AVX-512.
#[inline(always)]
fn permutes<T: Float>() -> bool {
    cfg!(target_arch = "x86_64")
        && std::any::TypeId::of::<T>() == std::any::TypeId::of::<f32>()
        && level() == Level::Avx512
}

/// even[m] = row[2m], odd[m] = row[2m + 1] for every pair of `row` (as many as even
/// and odd hold); with W odd the last element goes to even[W / 2].
#[inline(always)]
pub(crate) fn deinterleave<T: Float>(even: &mut [T], odd: &mut [T], row: &[T]) {
    if let &[last] = row.chunks_exact(2).remainder() {
        even[row.len() / 2] = last;
    }
    let pairs = (row.len() / 2).min(even.len()).min(odd.len());
    let (even, odd, row) = (&mut even[..pairs], &mut odd[..pairs], &row[..2 * pairs]);
    #[cfg(target_arch = "x86_64")]
    if permutes::<T>() {
        // SAFETY: T is f32 (`permutes`), and the CPU has AVX-512F.
        return unsafe { avx512::deinterleave(f32s_mut(even), f32s_mut(odd), f32s(row)) };
    }
    for ((e, o), pair) in even.iter_mut().zip(odd).zip(row.chunks_exact(2)) {
        *e = pair[0];
        *o = pair[1];
    }
}

/// The inverse of [`deinterleave`], combining with what `row` holds:
/// row[2m] = f(row[2m], even[m]), row[2m + 1] = f(row[2m + 1], odd[m]), and with W odd
/// row[W − 1] = f(row[W − 1], even[W / 2]).
#[inline(always)]
pub(crate) fn interleave_merging<T: Float>(row: &mut [T], even: &[T], odd: &[T], f: impl Fn(T, T) -> T) {
    let w = row.len();
    if w % 2 == 1 {
        row[w - 1] = f(row[w - 1], even[w / 2]);
    }
    let pairs = (w / 2).min(even.len()).min(odd.len());
    if permutes::<T>() {
        for b in (0..pairs).step_by(L) {
            let k = L.min(pairs - b);
            let merged = zip2([&even[b..b + k], &odd[b..b + k]]);
            for (r, &v) in row[2 * b..2 * (b + k)].iter_mut().zip(&merged) {
                *r = f(*r, v);
            }
        }
        return;
    }
    for ((pair, &e), &o) in row[..2 * pairs].chunks_exact_mut(2).zip(&even[..pairs]).zip(&odd[..pairs]) {
        pair[0] = f(pair[0], e);
        pair[1] = f(pair[1], o);
    }
}

/// q_r[m] = x[4m + r] for the values x has; each q_r holds ⌈len(x) / 4⌉ values at least
/// (those past x's end are left as they were).
#[inline(always)]
pub(crate) fn deinterleave4<T: Float>(q: [&mut [T]; 4], x: &[T]) {
    let w = x.len();
    #[cfg(target_arch = "x86_64")]
    if permutes::<T>() {
        // Phase r has ⌈(W − r) / 4⌉ values.
        let [q0, q1, q2, q3] = q;
        let len = |r: usize| w.saturating_sub(r).div_ceil(4);
        let (q0, q1, q2, q3) = (&mut q0[..len(0)], &mut q1[..len(1)], &mut q2[..len(2)], &mut q3[..len(3)]);
        // SAFETY: as in `deinterleave`.
        return unsafe { avx512::deinterleave4([f32s_mut(q0), f32s_mut(q1), f32s_mut(q2), f32s_mut(q3)], f32s(x)) };
    }
    let quads = x.chunks_exact(4);
    for (r, &v) in quads.remainder().iter().enumerate() {
        q[r][w / 4] = v;
    }
    let [q0, q1, q2, q3] = q;
    for ((((a, b), c), d), v) in q0.iter_mut().zip(q1.iter_mut()).zip(q2.iter_mut()).zip(q3.iter_mut()).zip(quads) {
        (*a, *b, *c, *d) = (v[0], v[1], v[2], v[3]);
    }
}

/// row[4m + r] = f(row[4m + r], p_r[m]) for every value of `row`: the inverse of
/// [`deinterleave4`], combining; each p_r holds ⌈len(row) / 4⌉ values at least.
#[inline(always)]
pub(crate) fn interleave4_merging<T: Float>(row: &mut [T], p: [&[T]; 4], f: impl Fn(T, T) -> T) {
    let w = row.len();
    if permutes::<T>() {
        let n = w.div_ceil(4);
        for b in (0..n).step_by(L) {
            let k = L.min(n - b);
            let merged = zip4([&p[0][b..b + k], &p[1][b..b + k], &p[2][b..b + k], &p[3][b..b + k]]);
            for (r, &v) in row[4 * b..w.min(4 * (b + L))].iter_mut().zip(&merged) {
                *r = f(*r, v);
            }
        }
        return;
    }
    let mut quads = row.chunks_exact_mut(4);
    for (m, v) in quads.by_ref().enumerate() {
        (v[0], v[1], v[2], v[3]) = (f(v[0], p[0][m]), f(v[1], p[1][m]), f(v[2], p[2][m]), f(v[3], p[3][m]));
    }
    for (r, v) in quads.into_remainder().iter_mut().enumerate() {
        *v = f(*v, p[r][w / 4]);
    }
}

/// out[2m + r] = p_r[m] for the (at most L) values of the p_r, zeros after.
#[inline(always)]
fn zip2<T: Float>(p: [&[T]; 2]) -> [T; 2 * L] {
    #[cfg(target_arch = "x86_64")]
    // SAFETY: T is f32 (the caller checked `permutes`): [f32; 2L] is [T; 2L].
    unsafe {
        std::mem::transmute_copy(&avx512::zip2([f32s(p[0]), f32s(p[1])]))
    }
    #[cfg(not(target_arch = "x86_64"))]
    unreachable!("the permutes are x86-64 only")
}

/// out[4m + r] = p_r[m] for the (at most L) values of the p_r, zeros after.
#[inline(always)]
fn zip4<T: Float>(p: [&[T]; 4]) -> [T; 4 * L] {
    #[cfg(target_arch = "x86_64")]
    // SAFETY: as in `zip2`.
    unsafe {
        std::mem::transmute_copy(&avx512::zip4([f32s(p[0]), f32s(p[1]), f32s(p[2]), f32s(p[3])]))
    }
    #[cfg(not(target_arch = "x86_64"))]
    unreachable!("the permutes are x86-64 only")
}

/// The slice as f32. Safety: T is f32.
#[inline(always)]
unsafe fn f32s<T>(s: &[T]) -> &[f32] {
    unsafe { std::slice::from_raw_parts(s.as_ptr().cast(), s.len()) }
}

/// The slice as f32. Safety: T is f32.
#[inline(always)]
unsafe fn f32s_mut<T>(s: &mut [T]) -> &mut [f32] {
    unsafe { std::slice::from_raw_parts_mut(s.as_mut_ptr().cast(), s.len()) }
}

#[cfg(target_arch = "x86_64")]
mod avx512 {
    use super::L;
    use std::arch::x86_64::*;

    /// Lanes 0, 2, …, 30 and 1, 3, …, 31 of the pair (a, b): `vpermt2ps` indexes a's
    /// lanes 0–15 and b's as 16–31.
    const EVEN: [i32; L] = [0, 2, 4, 6, 8, 10, 12, 14, 16, 18, 20, 22, 24, 26, 28, 30];
    const ODD: [i32; L] = [1, 3, 5, 7, 9, 11, 13, 15, 17, 19, 21, 23, 25, 27, 29, 31];
    /// a0 b0 a1 b1 … a7 b7, and a8 b8 … a15 b15.
    const ZIP_LO: [i32; L] = [0, 16, 1, 17, 2, 18, 3, 19, 4, 20, 5, 21, 6, 22, 7, 23];
    const ZIP_HI: [i32; L] = [8, 24, 9, 25, 10, 26, 11, 27, 12, 28, 13, 29, 14, 30, 15, 31];

    #[inline]
    #[target_feature(enable = "avx512f")]
    fn pick(a: __m512, idx: &[i32; L], b: __m512) -> __m512 {
        // SAFETY: reads the L values of idx.
        let idx = unsafe { _mm512_loadu_si512(idx.as_ptr().cast()) };
        _mm512_permutex2var_ps(a, idx, b)
    }

    /// The lanes for the first min(n, L) values.
    #[inline]
    fn mask(n: usize) -> __mmask16 {
        ((1u32 << n.min(L)) - 1) as __mmask16
    }

    /// s's values from `at` (as many as there are, up to L), zeros after. A whole block
    /// is a plain load: on the AVX-512 EPYC the masked one made the 3×3 convolution's
    /// forward and backward 7–8 % slower (docs/performance.md).
    #[inline]
    #[target_feature(enable = "avx512f")]
    fn load(s: &[f32], at: usize) -> __m512 {
        let n = s.len().saturating_sub(at);
        if n >= L {
            // SAFETY: s[at..at + L] is in s.
            return unsafe { _mm512_loadu_ps(s.as_ptr().add(at)) };
        }
        // SAFETY: the masked lanes read s[at..at + n] only, and no lane is read when n
        // is 0 (the load does not touch memory for masked-off lanes).
        unsafe { _mm512_maskz_loadu_ps(mask(n), s.as_ptr().wrapping_add(at.min(s.len()))) }
    }

    /// s[at…] = v's lanes, as many as s has from `at` (up to L).
    #[inline]
    #[target_feature(enable = "avx512f")]
    fn store(s: &mut [f32], at: usize, v: __m512) {
        let n = s.len().saturating_sub(at);
        // SAFETY: the masked lanes write s[at..at + min(n, L)] only.
        unsafe { _mm512_mask_storeu_ps(s.as_mut_ptr().wrapping_add(at.min(s.len())), mask(n), v) }
    }

    /// even[m] = x[2m], odd[m] = x[2m + 1]; x holds 2·len(even) = 2·len(odd) values.
    #[inline]
    #[target_feature(enable = "avx512f")]
    pub(super) fn deinterleave(even: &mut [f32], odd: &mut [f32], x: &[f32]) {
        for b in (0..even.len()).step_by(L) {
            let (a, c) = (load(x, 2 * b), load(x, 2 * b + L));
            store(even, b, pick(a, &EVEN, c));
            store(odd, b, pick(a, &ODD, c));
        }
    }

    /// q_r[m] = x[4m + r], each q_r as long as x has values of phase r: the even and odd
    /// lanes of each half of a block (u0 = x[0, 2, …, 30], u1 = x[1, 3, …, 31], u2 and
    /// u3 the same of x[32…63]), then of those.
    #[inline]
    #[target_feature(enable = "avx512f")]
    pub(super) fn deinterleave4([q0, q1, q2, q3]: [&mut [f32]; 4], x: &[f32]) {
        for b in (0..q0.len()).step_by(L) {
            let v: [__m512; 4] = std::array::from_fn(|i| load(x, 4 * b + i * L));
            let (u0, u1) = (pick(v[0], &EVEN, v[1]), pick(v[0], &ODD, v[1]));
            let (u2, u3) = (pick(v[2], &EVEN, v[3]), pick(v[2], &ODD, v[3]));
            store(q0, b, pick(u0, &EVEN, u2));
            store(q1, b, pick(u1, &EVEN, u3));
            store(q2, b, pick(u0, &ODD, u2));
            store(q3, b, pick(u1, &ODD, u3));
        }
    }

    /// out[2m + r] = p_r[m] for the (at most L) values of the p_r, zeros after.
    #[inline]
    #[target_feature(enable = "avx512f")]
    pub(super) fn zip2(p: [&[f32]; 2]) -> [f32; 2 * L] {
        let (a, b) = (load(p[0], 0), load(p[1], 0));
        let mut out = [0.0; 2 * L];
        store(&mut out, 0, pick(a, &ZIP_LO, b));
        store(&mut out, L, pick(a, &ZIP_HI, b));
        out
    }

    /// out[4m + r] = p_r[m] for the (at most L) values of the p_r, zeros after:
    /// `deinterleave4` backwards.
    #[inline]
    #[target_feature(enable = "avx512f")]
    pub(super) fn zip4(p: [&[f32]; 4]) -> [f32; 4 * L] {
        let q: [__m512; 4] = std::array::from_fn(|r| load(p[r], 0));
        let (u0, u2) = (pick(q[0], &ZIP_LO, q[2]), pick(q[0], &ZIP_HI, q[2]));
        let (u1, u3) = (pick(q[1], &ZIP_LO, q[3]), pick(q[1], &ZIP_HI, q[3]));
        let mut out = [0.0; 4 * L];
        store(&mut out, 0, pick(u0, &ZIP_LO, u1));
        store(&mut out, L, pick(u0, &ZIP_HI, u1));
        store(&mut out, 2 * L, pick(u2, &ZIP_LO, u3));
        store(&mut out, 3 * L, pick(u2, &ZIP_HI, u3));
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::simd::with_level_cap;

    /// Values that tell every position apart, including the signed zero's sign.
    fn ramp<T: Float>(n: usize) -> Vec<T> {
        (0..n).map(|i| if i == 0 { T::from_f64(-0.0) } else { T::from_f64(i as f64 + 0.25) }).collect()
    }

    fn same_bits<T: Float>(a: &[T], b: &[T]) -> bool {
        a.len() == b.len() && a.iter().zip(b).all(|(x, y)| x.to_f64().to_bits() == y.to_f64().to_bits())
    }

    /// Every width from 0 to 3 blocks and a half, against the definition, f32 at every
    /// level (the permutes at AVX-512) and f64.
    fn check_widths<T: Float>() {
        for w in 0..7 * L {
            let x = ramp::<T>(w);
            let sentinel = T::from_f64(-7.0);
            // Two phases.
            let half = w.div_ceil(2);
            let (mut e, mut o) = (vec![sentinel; half], vec![sentinel; half]);
            deinterleave(&mut e, &mut o, &x);
            let want_e: Vec<T> = (0..half).map(|m| x[2 * m]).collect();
            let want_o: Vec<T> = (0..half).map(|m| if 2 * m + 1 < w { x[2 * m + 1] } else { sentinel }).collect();
            assert!(same_bits(&e, &want_e) && same_bits(&o, &want_o), "deinterleave, W = {w}");
            let mut row = vec![T::ONE; w];
            interleave_merging(&mut row, &e, &o, |r, v| r + v);
            let want: Vec<T> = x.iter().map(|&v| T::ONE + v).collect();
            assert!(same_bits(&row, &want), "interleave_merging, W = {w}");
            // Four phases.
            let quarter = w.div_ceil(4);
            let mut q: [Vec<T>; 4] = std::array::from_fn(|_| vec![sentinel; quarter]);
            deinterleave4(q.each_mut().map(Vec::as_mut_slice), &x);
            for (r, q_r) in q.iter().enumerate() {
                let want: Vec<T> = (0..quarter).map(|m| if 4 * m + r < w { x[4 * m + r] } else { sentinel }).collect();
                assert!(same_bits(q_r, &want), "deinterleave4 phase {r}, W = {w}");
            }
            let mut row = vec![T::ONE; w];
            interleave4_merging(&mut row, [&q[0], &q[1], &q[2], &q[3]], |r, v| r + v);
            assert!(same_bits(&row, &want), "interleave4_merging, W = {w}");
        }
    }

    #[test]
    fn phases_split_and_merge_as_defined_at_every_level() {
        for cap in [Level::Baseline, Level::Avx2, Level::Avx512] {
            with_level_cap(cap, || {
                check_widths::<f32>();
                check_widths::<f64>();
            });
        }
    }
}
