//! Pointwise activations. Each backward reads what its derivative needs:
//! relu and relu6 the input, sigmoid and tanh the output.

use crate::float::exp_nonpositive;
use crate::simd::simd_dispatch;
use crate::{Float, GradStore};
use rayon::prelude::*;

/// An elementwise activation. Batch norm fuses Identity (none), ReLU and ReLU6 into
/// its passes (batchnorm.rs); the tape runs every one as an op of its own as well.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Activation {
    Identity,
    Relu,
    Relu6,
    Sigmoid,
    Tanh,
}

/// Elements per rayon task in pointwise loops.
pub(crate) const POINTWISE_CHUNK: usize = 1 << 14;

/// y = max(x, 0)
pub fn relu_forward<T: Float>(y: &mut [T], x: &[T]) {
    map_into(y, x, relu);
}

/// `relu_forward` over x itself: x ← max(x, 0), the same values, for an input nothing
/// reads again (a batch norm's output inside a layer: no second buffer to fill).
pub fn relu_forward_inplace<T: Float>(x: &mut [T]) {
    map_inplace(x, relu);
}

#[inline(always)]
pub(crate) fn relu<T: Float>(v: T) -> T {
    if v > T::ZERO {
        v
    } else {
        T::ZERO
    }
}

/// dx += dy · [x > 0]   (the derivative at exactly 0 is taken as 0, as PyTorch)
pub fn relu_backward<T: Float>(dx: &mut [T], store: GradStore, dy: &[T], x: &[T]) {
    pointwise_grad(dx, store, dy, x, |d, v| if v > T::ZERO { d } else { T::ZERO });
}

/// y = min(max(x, 0), 6)
pub fn relu6_forward<T: Float>(y: &mut [T], x: &[T]) {
    map_into(y, x, relu6);
}

/// `relu6_forward` over x itself (see `relu_forward_inplace`).
pub fn relu6_forward_inplace<T: Float>(x: &mut [T]) {
    map_inplace(x, relu6);
}

#[inline(always)]
pub(crate) fn relu6<T: Float>(v: T) -> T {
    let six = T::from_f64(6.0);
    if v <= T::ZERO {
        T::ZERO
    } else if v >= six {
        six
    } else {
        v
    }
}

/// dx += dy · [0 < x < 6]
pub fn relu6_backward<T: Float>(dx: &mut [T], store: GradStore, dy: &[T], x: &[T]) {
    let six = T::from_f64(6.0);
    pointwise_grad(dx, store, dy, x, |d, v| if v > T::ZERO && v < six { d } else { T::ZERO });
}

/// σ(x) = 1 / (1 + e^{−x}) for x ≥ 0 and e^{x} / (1 + e^{x}) below, so that e^{·}
/// never overflows (nor underflows: see `exp_nonpositive`).
#[inline(always)]
pub fn sigmoid<T: Float>(v: T) -> T {
    let e = exp_nonpositive(-v.abs());
    if v >= T::ZERO {
        T::ONE / (T::ONE + e)
    } else {
        e / (T::ONE + e)
    }
}

/// y = σ(x)
pub fn sigmoid_forward<T: Float>(y: &mut [T], x: &[T]) {
    map_into(y, x, sigmoid);
}

/// dx += dy · y (1 − y)
pub fn sigmoid_backward<T: Float>(dx: &mut [T], dy: &[T], y: &[T]) {
    accumulate_mapped(dx, dy, y, |d, s| d * s * (T::ONE - s));
}

/// y = tanh(x)
pub fn tanh_forward<T: Float>(y: &mut [T], x: &[T]) {
    map_into(y, x, |v| v.tanh());
}

/// dx += dy · (1 − y²)
pub fn tanh_backward<T: Float>(dx: &mut [T], dy: &[T], y: &[T]) {
    accumulate_mapped(dx, dy, y, |d, t| d * (T::ONE - t * t));
}

/// y[i] = f(x[i]), in parallel chunks (disjoint outputs), each chunk compiled for the
/// widest vector unit (simd.rs).
pub(crate) fn map_into<T: Float>(y: &mut [T], x: &[T], f: impl Fn(T) -> T + Sync) {
    assert_eq!(y.len(), x.len(), "pointwise op: input and output lengths differ");
    y.par_chunks_mut(POINTWISE_CHUNK).zip(x.par_chunks(POINTWISE_CHUNK)).for_each(|(y, x)| map_chunk(y, x, &f));
}

simd_dispatch!(pub(crate) fn map_chunk<T, F: Fn(T) -> T>(y: &mut [T], x: &[T], f: &F) => map_chunk_body);

#[inline(always)]
fn map_chunk_body<T: Float, F: Fn(T) -> T>(y: &mut [T], x: &[T], f: &F) {
    for (o, &v) in y.iter_mut().zip(x) {
        *o = f(v);
    }
}

/// x[i] ← f(x[i]), in parallel chunks, vectorized as map_into.
pub(crate) fn map_inplace<T: Float>(x: &mut [T], f: impl Fn(T) -> T + Sync) {
    x.par_chunks_mut(POINTWISE_CHUNK).for_each(|x| map_inplace_chunk(x, &f));
}

simd_dispatch!(pub(crate) fn map_inplace_chunk<T, F: Fn(T) -> T>(x: &mut [T], f: &F) => map_inplace_chunk_body);

#[inline(always)]
fn map_inplace_chunk_body<T: Float, F: Fn(T) -> T>(x: &mut [T], f: &F) {
    for v in x.iter_mut() {
        *v = f(*v);
    }
}

/// dx[i] += f(dy[i], s[i]), in parallel chunks (disjoint outputs), vectorized as map_into.
pub(crate) fn accumulate_mapped<T: Float>(dx: &mut [T], dy: &[T], saved: &[T], f: impl Fn(T, T) -> T + Sync) {
    pointwise_grad(dx, GradStore::Add, dy, saved, f);
}

simd_dispatch!(pub(crate) fn accumulate_chunk<T, F: Fn(T, T) -> T>(dx: &mut [T], dy: &[T], s: &[T], f: &F) => accumulate_chunk_body);

#[inline(always)]
fn accumulate_chunk_body<T: Float, F: Fn(T, T) -> T>(dx: &mut [T], dy: &[T], s: &[T], f: &F) {
    for ((g, &d), &v) in dx.iter_mut().zip(dy).zip(s) {
        *g += f(d, v);
    }
}

/// dx[i] = f(dy[i], s[i]) (Write) or dx[i] += f(dy[i], s[i]) (Add), in parallel chunks.
pub(crate) fn pointwise_grad<T: Float>(
    dx: &mut [T],
    store: GradStore,
    dy: &[T],
    saved: &[T],
    f: impl Fn(T, T) -> T + Sync,
) {
    assert_eq!(dx.len(), dy.len(), "pointwise backward: dx and dy lengths differ");
    assert_eq!(dx.len(), saved.len(), "pointwise backward: dx and saved lengths differ");
    dx.par_chunks_mut(POINTWISE_CHUNK)
        .zip(dy.par_chunks(POINTWISE_CHUNK))
        .zip(saved.par_chunks(POINTWISE_CHUNK))
        .for_each(|((dx, dy), s)| match store {
            GradStore::Add => accumulate_chunk(dx, dy, s, &f),
            GradStore::Write => write_chunk(dx, dy, s, &f),
        });
}

simd_dispatch!(pub(crate) fn write_chunk<T, F: Fn(T, T) -> T>(dx: &mut [T], dy: &[T], s: &[T], f: &F) => write_chunk_body);

#[inline(always)]
fn write_chunk_body<T: Float, F: Fn(T, T) -> T>(dx: &mut [T], dy: &[T], s: &[T], f: &F) {
    for ((g, &d), &v) in dx.iter_mut().zip(dy).zip(s) {
        *g = f(d, v);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::testing::random_vec;

    /// The in-place forms give the bits of the two-buffer ones (NaN, ±0 and the clamps
    /// included), across the chunk boundary of the parallel loop.
    #[test]
    fn in_place_relus_equal_the_two_buffer_ones() {
        let mut x: Vec<f32> = random_vec(7, POINTWISE_CHUNK + 37).iter().map(|v| 9.0 * v).collect();
        x[..5].copy_from_slice(&[f32::NAN, -0.0, 0.0, 6.0, -f32::INFINITY]);
        type Pair = (fn(&mut [f32]), fn(&mut [f32], &[f32]));
        let pairs: [Pair; 2] = [(relu_forward_inplace, relu_forward), (relu6_forward_inplace, relu6_forward)];
        for (inplace, two) in pairs {
            let mut y = vec![0.0f32; x.len()];
            two(&mut y, &x);
            let mut z = x.clone();
            inplace(&mut z);
            assert_eq!(
                y.iter().map(|v| v.to_bits()).collect::<Vec<_>>(),
                z.iter().map(|v| v.to_bits()).collect::<Vec<_>>()
            );
        }
    }

    /// Each activation's backward (ReLU's and ReLU6's from x, sigmoid's and tanh's from
    /// their output) against central differences in f64, inputs off the kinks.
    #[test]
    fn backward_matches_finite_differences() {
        use crate::testing::{check_gradients, off_zero};
        let x = off_zero(40, 24, 0.05, 3.2).iter().map(|v| v * 2.5).collect::<Vec<_>>();
        assert!(x.iter().all(|v| (v - 6.0).abs() > 1e-3) && x.iter().any(|&v| v > 6.0));
        type Pair = (&'static str, fn(&mut [f64], &[f64]), fn(&mut [f64], &[f64], &[f64], &[f64]));
        let pairs: [Pair; 4] = [
            ("relu", relu_forward, |dx, dy, x, _| relu_backward(dx, GradStore::Add, dy, x)),
            ("relu6", relu6_forward, |dx, dy, x, _| relu6_backward(dx, GradStore::Add, dy, x)),
            ("sigmoid", sigmoid_forward, |dx, dy, _, y| sigmoid_backward(dx, dy, y)),
            ("tanh", tanh_forward, |dx, dy, _, y| tanh_backward(dx, dy, y)),
        ];
        for (what, forward, backward) in pairs {
            let run = |v: &[Vec<f64>]| {
                let mut y = vec![0.0; v[0].len()];
                forward(&mut y, &v[0]);
                y
            };
            check_gradients(what, std::slice::from_ref(&x), &[0], run, |v, dy, g| {
                backward(&mut g[0], dy, &v[0], &run(v))
            });
        }
    }
}
