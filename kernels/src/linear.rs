//! Linear layer, PyTorch's `nn.Linear`: y = x Wᵀ + b, with W stored `[out, in]`, or
//! (`weight_transposed`) a transposed copy Wᵀ stored `[in, out]`. The copy is for small
//! batches that use the same weight many times (decoding word by word): faer reads a
//! right-hand side with contiguous rows in place, and packs (copies) any other on every
//! call, which at a few rows costs as much as the product.

use crate::matmul::{gemm, MatView};
use crate::{Float, Par};

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct LinearParams {
    /// Rows of x: every leading dimension flattened.
    pub rows: usize,
    pub in_features: usize,
    pub out_features: usize,
    /// The weight is stored transposed, `[in, out]`.
    pub weight_transposed: bool,
}

impl LinearParams {
    /// PyTorch's layout: the weight stored `[out, in]`.
    pub fn new(rows: usize, in_features: usize, out_features: usize) -> Self {
        LinearParams { rows, in_features, out_features, weight_transposed: false }
    }
    /// Wᵀ as a `[in, out]` view, whichever way it is stored.
    fn weight_t<'a, T: Float>(&self, w: &'a [T]) -> MatView<'a, T> {
        let (i, o) = (self.in_features, self.out_features);
        if self.weight_transposed {
            MatView::new(w, i, o)
        } else {
            MatView::new(w, o, i).t()
        }
    }
}

/// y[r, o] = Σ_i x[r, i] · w[o, i] + b[o]
pub fn linear_forward<T: Float>(
    y: &mut [T],        // [rows, out]
    x: &[T],            // [rows, in]
    w: &[T],            // [out, in] (or [in, out] when p.weight_transposed)
    bias: Option<&[T]>, // [out]
    p: &LinearParams,
    par: Par,
) {
    let (r, i, o) = (p.rows, p.in_features, p.out_features);
    assert_eq!(y.len(), r * o, "linear: y is not [rows, out]");
    assert_eq!(x.len(), r * i, "linear: x is not [rows, in]");
    assert_eq!(w.len(), o * i, "linear: w is not [out, in]");
    match bias {
        Some(b) => {
            assert_eq!(b.len(), o, "linear: bias is not [out]");
            for row in y.chunks_exact_mut(o) {
                row.copy_from_slice(b);
            }
            gemm(y, true, MatView::new(x, r, i), p.weight_t(w), T::ONE, par);
        }
        None => gemm(y, false, MatView::new(x, r, i), p.weight_t(w), T::ONE, par),
    }
}

/// dx += dy W          ([rows, out] · [out, in])
/// dW += dyᵀ x         ([out, rows] · [rows, in]),  or dWᵀ += xᵀ dy when stored transposed
/// db += Σ_rows dy
pub fn linear_backward<T: Float>(
    dx: Option<&mut [T]>, // [rows, in]
    dw: Option<&mut [T]>, // [out, in] (or [in, out] when p.weight_transposed)
    db: Option<&mut [T]>, // [out]
    dy: &[T],             // [rows, out]
    x: &[T],              // [rows, in]
    w: &[T],              // [out, in]
    p: &LinearParams,
    par: Par,
) {
    let (r, i, o) = (p.rows, p.in_features, p.out_features);
    let dy_m = MatView::new(dy, r, o);
    if let Some(dx) = dx {
        gemm(dx, true, dy_m, p.weight_t(w).t(), T::ONE, par);
    }
    if let Some(dw) = dw {
        if p.weight_transposed {
            gemm(dw, true, MatView::new(x, r, i).t(), dy_m, T::ONE, par);
        } else {
            gemm(dw, true, dy_m.t(), MatView::new(x, r, i), T::ONE, par);
        }
    }
    if let Some(db) = db {
        // Rows in order, so the sum is the same for any thread count.
        for row in dy.chunks_exact(o) {
            for (g, &d) in db.iter_mut().zip(row) {
                *g += d;
            }
        }
    }
}

/// The reference: the formula above as loops.
pub fn linear_naive<T: Float>(y: &mut [T], x: &[T], w: &[T], bias: Option<&[T]>, p: &LinearParams) {
    let (r, i, o) = (p.rows, p.in_features, p.out_features);
    let weight = |out: usize, inp: usize| if p.weight_transposed { w[inp * o + out] } else { w[out * i + inp] };
    for row in 0..r {
        for out in 0..o {
            let mut acc = bias.map_or(T::ZERO, |b| b[out]);
            for inp in 0..i {
                acc += x[row * i + inp] * weight(out, inp);
            }
            y[row * o + out] = acc;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::testing::{assert_close, random_vec};
    use proptest::prelude::*;

    proptest! {
        #[test]
        fn fast_linear_matches_naive(rows in 1usize..40, i in 1usize..40, o in 1usize..40, bias: bool, transposed: bool, seed: u64) {
            let p = LinearParams { weight_transposed: transposed, ..LinearParams::new(rows, i, o) };
            let (x, w, b) = (random_vec(seed, rows * i), random_vec(seed ^ 1, o * i), random_vec(seed ^ 2, o));
            let (mut fast, mut naive) = (vec![0.0; rows * o], vec![0.0; rows * o]);
            linear_forward(&mut fast, &x, &w, bias.then_some(&b[..]), &p, Par::rayon(0));
            linear_naive(&mut naive, &x, &w, bias.then_some(&b[..]), &p);
            assert_close(&fast, &naive, 1e-5, "linear");
        }
    }

    /// dx, dW and db against central differences in f64, both weight layouts.
    #[test]
    fn backward_matches_finite_differences() {
        use crate::testing::{check_gradients, random_f64};
        for transposed in [false, true] {
            let p = LinearParams { weight_transposed: transposed, ..LinearParams::new(3, 4, 5) };
            let inputs = [random_f64(60, 12, -1.0, 1.0), random_f64(61, 20, -1.0, 1.0), random_f64(62, 5, -1.0, 1.0)];
            check_gradients(
                &format!("linear (weight transposed: {transposed})"),
                &inputs,
                &[0, 1, 2],
                |v| {
                    let mut y = vec![0.0; 15];
                    linear_forward(&mut y, &v[0], &v[1], Some(&v[2]), &p, Par::Seq);
                    y
                },
                |v, dy, g| {
                    let [dx, dw, db] = g else { unreachable!() };
                    linear_backward(Some(dx), Some(dw), Some(db), dy, &v[0], &v[1], &p, Par::Seq)
                },
            );
        }
    }
}
