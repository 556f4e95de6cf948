//! Softmax over the last axis, computed stably (the row maximum is subtracted first).

use crate::float::exp_nonpositive;
use crate::Float;
use rayon::prelude::*;

/// y[r, :] = exp(x[r, :] − max) / Σ exp(x[r, :] − max)
pub fn softmax_forward<T: Float>(
    y: &mut [T], // [rows, len]
    x: &[T],     // [rows, len]
    len: usize,
) {
    assert_eq!(y.len(), x.len(), "softmax: x and y differ in length");
    y.par_chunks_mut(len.max(1)).zip(x.par_chunks(len.max(1))).for_each(|(y, x)| softmax_row(y, x));
}

/// One row of softmax; also used by the attention kernel (inlined into its vector
/// body). The exponentials in one loop, which vectorizes, the sum after it in order.
#[inline(always)]
pub fn softmax_row<T: Float>(y: &mut [T], x: &[T]) {
    let max = x.iter().fold(x[0], |m, &v| m.max_of(v));
    for (o, &v) in y.iter_mut().zip(x) {
        *o = exp_nonpositive(v - max);
    }
    let sum = y.iter().fold(T::ZERO, |s, &o| s + o);
    let inv = T::ONE / sum;
    y.iter_mut().for_each(|o| *o *= inv);
}

/// log Σ_i exp(x_i), computed stably: max + log Σ exp(x_i − max), the sum in order.
/// Cross-entropy's normalizer (loss.rs) and decoding's log-probabilities (log x_i −
/// log_sum_exp(x), src/models/decode.rs) both take it from here.
pub fn log_sum_exp<T: Float>(x: &[T]) -> T {
    let max = x.iter().fold(x[0], |m, &v| m.max_of(v));
    let sum: T = x.iter().map(|&v| exp_nonpositive(v - max)).sum();
    max + sum.ln()
}

/// dx += y ⊙ (dy − Σ dy ⊙ y)   (the Jacobian diag(y) − y yᵀ applied to dy)
pub fn softmax_backward<T: Float>(
    dx: &mut [T], // [rows, len]
    dy: &[T],     // [rows, len]
    y: &[T],      // [rows, len]
    len: usize,
) {
    dx.par_chunks_mut(len.max(1)).zip(dy.par_chunks(len.max(1))).zip(y.par_chunks(len.max(1))).for_each(
        |((dx, dy), y)| {
            let dot: T = dy.iter().zip(y).map(|(&d, &s)| d * s).sum();
            for ((g, &d), &s) in dx.iter_mut().zip(dy).zip(y) {
                *g += s * (d - dot);
            }
        },
    );
}

#[cfg(test)]
mod tests {
    use super::*;

    /// dx against central differences in f64.
    #[test]
    fn backward_matches_finite_differences() {
        use crate::testing::{check_gradients, random_f64};
        let len = 5;
        let forward = |v: &[Vec<f64>]| {
            let mut y = vec![0.0; v[0].len()];
            softmax_forward(&mut y, &v[0], len);
            y
        };
        check_gradients("softmax", &[random_f64(30, 3 * len, -2.0, 2.0)], &[0], forward, |v, dy, g| {
            softmax_backward(&mut g[0], dy, &forward(v), len)
        });
    }
}
