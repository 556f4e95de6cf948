//! Mean over one axis of a tensor viewed as [outer, axis, inner].

use crate::Float;
use rayon::prelude::*;

/// A tensor of shape [d0, …, dk, …] reduced over dk is [outer = d0·…·dk−1, axis = dk, inner = dk+1·…].
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct MeanAxisParams {
    pub outer: usize,
    pub axis: usize,
    pub inner: usize,
}

/// y[o, i] = (1 / axis) Σ_a x[o, a, i]   (the sum runs in order of a)
pub fn mean_axis_forward<T: Float>(
    y: &mut [T], // [outer, inner]
    x: &[T],     // [outer, axis, inner]
    p: &MeanAxisParams,
) {
    assert_eq!(x.len(), p.outer * p.axis * p.inner, "mean: x is not [outer, axis, inner]");
    assert_eq!(y.len(), p.outer * p.inner, "mean: y is not [outer, inner]");
    assert!(p.axis > 0, "mean over an empty axis");
    let scale = T::ONE / T::from_usize(p.axis);
    let inner = p.inner.max(1);
    y.par_chunks_mut(inner).zip(x.par_chunks((p.axis * p.inner).max(1))).for_each(|(y, x)| {
        y.fill(T::ZERO);
        for row in x.chunks_exact(inner) {
            for (o, &v) in y.iter_mut().zip(row) {
                *o += v;
            }
        }
        y.iter_mut().for_each(|o| *o *= scale);
    });
}

/// dx[o, a, i] += dy[o, i] / axis
pub fn mean_axis_backward<T: Float>(
    dx: &mut [T], // [outer, axis, inner]
    dy: &[T],     // [outer, inner]
    p: &MeanAxisParams,
) {
    let scale = T::ONE / T::from_usize(p.axis);
    let inner = p.inner.max(1);
    dx.par_chunks_mut((p.axis * p.inner).max(1)).zip(dy.par_chunks(inner)).for_each(|(dx, dy)| {
        for row in dx.chunks_exact_mut(inner) {
            for (g, &d) in row.iter_mut().zip(dy) {
                *g += d * scale;
            }
        }
    });
}

#[cfg(test)]
mod tests {
    use super::*;

    /// dx against central differences in f64.
    #[test]
    fn backward_matches_finite_differences() {
        use crate::testing::{check_gradients, random_f64};
        let p = MeanAxisParams { outer: 2, axis: 3, inner: 4 };
        let forward = |v: &[Vec<f64>]| {
            let mut y = vec![0.0; 8];
            mean_axis_forward(&mut y, &v[0], &p);
            y
        };
        check_gradients("mean (axis)", &[random_f64(81, 24, -1.0, 1.0)], &[0], forward, |_, dy, g| {
            mean_axis_backward(&mut g[0], dy, &p)
        });
    }
}
