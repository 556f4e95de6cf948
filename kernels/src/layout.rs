//! Moving data between layouts: the transpose of the last two axes.

use crate::Float;

/// Square tiles the transposes walk: reads and writes both stay within cache lines
/// already loaded (a plain row-by-row walk writes one element per line).
const TILE: usize = 16;

/// y[b, j, i] = x[b, i, j]
pub fn transpose_forward<T: Float>(
    y: &mut [T], // [batch, cols, rows]
    x: &[T],     // [batch, rows, cols]
    batch: usize,
    rows: usize,
    cols: usize,
) {
    assert_eq!(x.len(), batch * rows * cols, "transpose: x is not [batch, rows, cols]");
    assert_eq!(y.len(), x.len(), "transpose: y is not [batch, cols, rows]");
    for b in 0..batch {
        let (xb, yb) = (&x[b * rows * cols..][..rows * cols], &mut y[b * rows * cols..][..rows * cols]);
        #[cfg(target_arch = "x86_64")]
        if std::any::TypeId::of::<T>() == std::any::TypeId::of::<f32>()
            && crate::simd::level() != crate::simd::Level::Baseline
        {
            // SAFETY: T is f32 (same type, so same size and layout), and the CPU has AVX2
            // (`level` checked it).
            unsafe {
                let (yf, xf) = (
                    std::slice::from_raw_parts_mut(yb.as_mut_ptr().cast::<f32>(), yb.len()),
                    std::slice::from_raw_parts(xb.as_ptr().cast::<f32>(), xb.len()),
                );
                transpose_f32_avx(yf, xf, rows, cols);
            }
            continue;
        }
        for i0 in (0..rows).step_by(TILE) {
            for j0 in (0..cols).step_by(TILE) {
                for i in i0..(i0 + TILE).min(rows) {
                    for j in j0..(j0 + TILE).min(cols) {
                        yb[j * rows + i] = xb[i * cols + j];
                    }
                }
            }
        }
    }
}

/// One f32 matrix in 8 × 8 blocks transposed in registers (eight loads, the
/// unpack / shuffle / lane-swap network, eight stores), then the edges element by
/// element. The compiler makes nothing of an element-by-element loop but scalar moves,
/// and decoding transposes the decoder's weights at every sentence, so the blocks are
/// written out (docs/performance.md has the figures). A transpose moves values and
/// computes none: the bits are the same.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx")]
unsafe fn transpose_f32_avx(y: &mut [f32], x: &[f32], rows: usize, cols: usize) {
    use std::arch::x86_64::*;
    let (full_r, full_c) = (rows / 8 * 8, cols / 8 * 8);
    // Columns of blocks outer: each row of y is then written front to back.
    for j0 in (0..full_c).step_by(8) {
        for i0 in (0..full_r).step_by(8) {
            // r[i] = x[i0 + i, j0 .. j0 + 8]; each load reads 8 elements inside row i0 + i.
            let r: [__m256; 8] =
                std::array::from_fn(|i| unsafe { _mm256_loadu_ps(x[(i0 + i) * cols + j0..][..8].as_ptr()) });
            let t0 = _mm256_unpacklo_ps(r[0], r[1]);
            let t1 = _mm256_unpackhi_ps(r[0], r[1]);
            let t2 = _mm256_unpacklo_ps(r[2], r[3]);
            let t3 = _mm256_unpackhi_ps(r[2], r[3]);
            let t4 = _mm256_unpacklo_ps(r[4], r[5]);
            let t5 = _mm256_unpackhi_ps(r[4], r[5]);
            let t6 = _mm256_unpacklo_ps(r[6], r[7]);
            let t7 = _mm256_unpackhi_ps(r[6], r[7]);
            let u0 = _mm256_shuffle_ps::<0x44>(t0, t2);
            let u1 = _mm256_shuffle_ps::<0xEE>(t0, t2);
            let u2 = _mm256_shuffle_ps::<0x44>(t1, t3);
            let u3 = _mm256_shuffle_ps::<0xEE>(t1, t3);
            let u4 = _mm256_shuffle_ps::<0x44>(t4, t6);
            let u5 = _mm256_shuffle_ps::<0xEE>(t4, t6);
            let u6 = _mm256_shuffle_ps::<0x44>(t5, t7);
            let u7 = _mm256_shuffle_ps::<0xEE>(t5, t7);
            let out = [
                _mm256_permute2f128_ps::<0x20>(u0, u4),
                _mm256_permute2f128_ps::<0x20>(u1, u5),
                _mm256_permute2f128_ps::<0x20>(u2, u6),
                _mm256_permute2f128_ps::<0x20>(u3, u7),
                _mm256_permute2f128_ps::<0x31>(u0, u4),
                _mm256_permute2f128_ps::<0x31>(u1, u5),
                _mm256_permute2f128_ps::<0x31>(u2, u6),
                _mm256_permute2f128_ps::<0x31>(u3, u7),
            ];
            for (j, v) in out.into_iter().enumerate() {
                // y[j0 + j, i0 .. i0 + 8]: 8 elements inside row j0 + j of y.
                _mm256_storeu_ps(y[(j0 + j) * rows + i0..][..8].as_mut_ptr(), v);
            }
        }
    }
    for i in 0..rows {
        let from = if i < full_r { full_c } else { 0 };
        for j in from..cols {
            y[j * rows + i] = x[i * cols + j];
        }
    }
}

/// dx[b, i, j] += dy[b, j, i]
pub fn transpose_backward<T: Float>(
    dx: &mut [T], // [batch, rows, cols]
    dy: &[T],     // [batch, cols, rows]
    batch: usize,
    rows: usize,
    cols: usize,
) {
    for b in 0..batch {
        let (dxb, dyb) = (&mut dx[b * rows * cols..][..rows * cols], &dy[b * rows * cols..][..rows * cols]);
        for i0 in (0..rows).step_by(TILE) {
            for j0 in (0..cols).step_by(TILE) {
                for i in i0..(i0 + TILE).min(rows) {
                    for j in j0..(j0 + TILE).min(cols) {
                        dxb[i * cols + j] += dyb[j * rows + i];
                    }
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::simd::{with_level_cap, Level};
    use crate::testing::random_vec;
    use proptest::prelude::*;

    proptest! {
        /// Every element lands where the index map says, at every vector level (the f32
        /// blocks with AVX, the plain loop without), full blocks and edges alike.
        #[test]
        fn transpose_moves_every_element(batch in 1usize..3, rows in 1usize..40, cols in 1usize..40, seed: u64) {
            let x: Vec<f32> = random_vec(seed, batch * rows * cols);
            for cap in [Level::Baseline, Level::Avx2, Level::Avx512] {
                let mut y = vec![f32::NAN; x.len()];
                with_level_cap(cap, || transpose_forward(&mut y, &x, batch, rows, cols));
                for b in 0..batch {
                    for i in 0..rows {
                        for j in 0..cols {
                            let (got, want) = (y[(b * cols + j) * rows + i], x[(b * rows + i) * cols + j]);
                            prop_assert_eq!(got.to_bits(), want.to_bits());
                        }
                    }
                }
            }
        }
    }

    /// dx against central differences in f64, tiles cut at the edges (17 × 3).
    #[test]
    fn backward_matches_finite_differences() {
        use crate::testing::{check_gradients, random_f64};
        let (batch, rows, cols) = (2, 17, 3);
        let forward = |v: &[Vec<f64>]| {
            let mut y = vec![0.0; v[0].len()];
            transpose_forward(&mut y, &v[0], batch, rows, cols);
            y
        };
        check_gradients("transpose", &[random_f64(89, batch * rows * cols, -1.0, 1.0)], &[0], forward, |_, dy, g| {
            transpose_backward(&mut g[0], dy, batch, rows, cols)
        });
    }
}
