//! Elementwise sum and product of two tensors of the same shape, and the sum with its ReLU.

use crate::activation::POINTWISE_CHUNK;
use crate::simd::simd_dispatch;
use crate::{Float, GradStore};
use rayon::prelude::*;

/// y = a + b
pub fn add_forward<T: Float>(y: &mut [T], a: &[T], b: &[T]) {
    zip_into(y, a, b, |u, v| u + v);
}

/// da += dy,  db += dy
pub fn add_backward<T: Float>(da: Option<&mut [T]>, db: Option<&mut [T]>, dy: &[T]) {
    for d in [da, db].into_iter().flatten() {
        accumulate(d, dy);
    }
}

/// y = max(a + b, 0): a residual sum and its ReLU in one pass (ResNet's block output),
/// the bits of `add_forward` then `relu_forward`.
pub fn add_relu_forward<T: Float>(y: &mut [T], a: &[T], b: &[T]) {
    zip_into(y, a, b, |u, v| crate::activation::relu(u + v));
}

/// `add_relu_forward` over a itself: a ← max(a + b, 0), for an a nothing reads again.
pub fn add_relu_forward_inplace<T: Float>(a: &mut [T], b: &[T]) {
    update_from(a, b, |u, v| crate::activation::relu(u + v));
}

/// da (+)= dy · [y > 0],  db (+)= dy · [y > 0], from the output y (each written or added
/// as its store says): the bits of `relu_backward` into the sum's gradient, then
/// `add_backward`.
pub fn add_relu_backward<T: Float>(
    da: Option<(&mut [T], GradStore)>,
    db: Option<(&mut [T], GradStore)>,
    dy: &[T],
    y: &[T],
) {
    for (d, store) in [da, db].into_iter().flatten() {
        crate::activation::relu_backward(d, store, dy, y);
    }
}

/// y = a ⊙ b
pub fn mul_forward<T: Float>(y: &mut [T], a: &[T], b: &[T]) {
    zip_into(y, a, b, |u, v| u * v);
}

/// da += dy ⊙ b,  db += dy ⊙ a
pub fn mul_backward<T: Float>(da: Option<&mut [T]>, db: Option<&mut [T]>, dy: &[T], a: &[T], b: &[T]) {
    if let Some(da) = da {
        crate::activation::accumulate_mapped(da, dy, b, |d, v| d * v);
    }
    if let Some(db) = db {
        crate::activation::accumulate_mapped(db, dy, a, |d, v| d * v);
    }
}

/// y = c · x
pub fn scale_forward<T: Float>(y: &mut [T], x: &[T], c: T) {
    crate::activation::map_into(y, x, |v| c * v);
}

/// dx += c · dy
pub fn scale_backward<T: Float>(dx: &mut [T], dy: &[T], c: T) {
    crate::activation::accumulate_mapped(dx, dy, dy, |d, _| c * d);
}

/// dst += src
pub fn accumulate<T: Float>(dst: &mut [T], src: &[T]) {
    update_from(dst, src, |d, s| d + s);
}

/// dst[i] = f(dst[i], src[i]), in parallel chunks.
fn update_from<T: Float>(dst: &mut [T], src: &[T], f: impl Fn(T, T) -> T + Sync) {
    assert_eq!(dst.len(), src.len(), "elementwise update: lengths differ");
    dst.par_chunks_mut(POINTWISE_CHUNK).zip(src.par_chunks(POINTWISE_CHUNK)).for_each(|(d, s)| update_chunk(d, s, &f));
}

simd_dispatch!(fn update_chunk<T, F: Fn(T, T) -> T>(d: &mut [T], s: &[T], f: &F) => update_chunk_body);

#[inline(always)]
fn update_chunk_body<T: Float, F: Fn(T, T) -> T>(d: &mut [T], s: &[T], f: &F) {
    for (g, &v) in d.iter_mut().zip(s) {
        *g = f(*g, v);
    }
}

fn zip_into<T: Float>(y: &mut [T], a: &[T], b: &[T], f: impl Fn(T, T) -> T + Sync) {
    assert_eq!(y.len(), a.len(), "elementwise op: a has another length than y");
    assert_eq!(y.len(), b.len(), "elementwise op: b has another length than y");
    y.par_chunks_mut(POINTWISE_CHUNK)
        .zip(a.par_chunks(POINTWISE_CHUNK))
        .zip(b.par_chunks(POINTWISE_CHUNK))
        .for_each(|((y, a), b)| zip_chunk(y, a, b, &f));
}

simd_dispatch!(fn zip_chunk<T, F: Fn(T, T) -> T>(y: &mut [T], a: &[T], b: &[T], f: &F) => zip_chunk_body);

#[inline(always)]
fn zip_chunk_body<T: Float, F: Fn(T, T) -> T>(y: &mut [T], a: &[T], b: &[T], f: &F) {
    for ((o, &u), &v) in y.iter_mut().zip(a).zip(b) {
        *o = f(u, v);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::activation::{relu_backward, relu_forward};
    use crate::testing::random_vec;

    /// The fused sum and ReLU, both forms, give the bits of `add` then `relu` (NaN, ±0
    /// and a chunk boundary included), and its backward those of relu's then add's, into
    /// written and added gradients.
    #[test]
    fn add_relu_equals_add_then_relu() {
        let n = POINTWISE_CHUNK + 37;
        let (mut a, b): (Vec<f32>, Vec<f32>) = (random_vec(1, n), random_vec(2, n));
        a[..4].copy_from_slice(&[f32::NAN, -0.0, 0.5, -b[3]]);
        let bits = |v: &[f32]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
        let (mut sum, mut want) = (vec![0.0; n], vec![0.0; n]);
        add_forward(&mut sum, &a, &b);
        relu_forward(&mut want, &sum);
        let mut fused = vec![0.0; n];
        add_relu_forward(&mut fused, &a, &b);
        let mut inplace = a.clone();
        add_relu_forward_inplace(&mut inplace, &b);
        assert_eq!(bits(&fused), bits(&want));
        assert_eq!(bits(&inplace), bits(&want));

        let dy = random_vec(3, n);
        let start = random_vec(4, n);
        let mut dsum = vec![0.0; n];
        relu_backward(&mut dsum, GradStore::Write, &dy, &want);
        let (mut da_want, mut db_want) = (vec![0.0; n], start.clone());
        add_backward(Some(&mut da_want), Some(&mut db_want), &dsum);
        let (mut da, mut db) = (vec![f32::NAN; n], start);
        add_relu_backward(Some((&mut da, GradStore::Write)), Some((&mut db, GradStore::Add)), &dy, &fused);
        assert_eq!(bits(&da), bits(&da_want));
        assert_eq!(bits(&db), bits(&db_want));
    }

    /// add, the residual add + ReLU (from its output), mul and scale: every input's
    /// gradient against central differences in f64.
    #[test]
    fn backward_matches_finite_differences() {
        use crate::testing::{check_gradients, off_zero, random_f64};
        let (a, b) = (random_f64(50, 12, -1.0, 1.0), off_zero(51, 12, 0.1, 1.0));
        let sum: Vec<f64> = a.iter().zip(&b).map(|(a, b)| a + b).collect();
        assert!(sum.iter().all(|s| s.abs() > 1e-3), "the draw puts a + b on ReLU's kink");
        let inputs = [a, b];
        let binary = |f: fn(&mut [f64], &[f64], &[f64])| {
            move |v: &[Vec<f64>]| {
                let mut y = vec![0.0; v[0].len()];
                f(&mut y, &v[0], &v[1]);
                y
            }
        };
        check_gradients("add", &inputs, &[0, 1], binary(add_forward), |_, dy, g| {
            let [da, db] = g else { unreachable!() };
            add_backward(Some(da), Some(db), dy)
        });
        check_gradients("add_relu", &inputs, &[0, 1], binary(add_relu_forward), |v, dy, g| {
            let y = binary(add_relu_forward)(v);
            let [da, db] = g else { unreachable!() };
            add_relu_backward(Some((da, GradStore::Add)), Some((db, GradStore::Add)), dy, &y)
        });
        check_gradients("mul", &inputs, &[0, 1], binary(mul_forward), |v, dy, g| {
            let [da, db] = g else { unreachable!() };
            mul_backward(Some(da), Some(db), dy, &v[0], &v[1])
        });
        let scale = |v: &[Vec<f64>]| {
            let mut y = vec![0.0; v[0].len()];
            scale_forward(&mut y, &v[0], -0.7);
            y
        };
        check_gradients("scale", &inputs[..1], &[0], scale, |_, dy, g| scale_backward(&mut g[0], dy, -0.7));
    }
}
