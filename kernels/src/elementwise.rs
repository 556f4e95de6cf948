//! Elementwise sum and product of two tensors of the same shape.

use crate::activation::POINTWISE_CHUNK;
use crate::simd::simd_dispatch;
use crate::Float;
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

/// y = a ⊙ b
pub fn mul_forward<T: Float>(y: &mut [T], a: &[T], b: &[T]) {
    zip_into(y, a, b, |u, v| u * v);
}

/// da += dy ⊙ b,  db += dy ⊙ a
pub fn mul_backward<T: Float>(da: Option<&mut [T]>, db: Option<&mut [T]>, dy: &[T], a: &[T], b: &[T]) {
    if let Some(da) = da {
        crate::activation::accumulate_with(da, dy, b, |d, v| d * v);
    }
    if let Some(db) = db {
        crate::activation::accumulate_with(db, dy, a, |d, v| d * v);
    }
}

/// y = c · x
pub fn scale_forward<T: Float>(y: &mut [T], x: &[T], c: T) {
    crate::activation::map_into(y, x, |v| c * v);
}

/// dx += c · dy
pub fn scale_backward<T: Float>(dx: &mut [T], dy: &[T], c: T) {
    crate::activation::accumulate_with(dx, dy, dy, |d, _| c * d);
}

/// dst += src
pub fn accumulate<T: Float>(dst: &mut [T], src: &[T]) {
    assert_eq!(dst.len(), src.len(), "accumulate: lengths differ");
    dst.par_chunks_mut(POINTWISE_CHUNK).zip(src.par_chunks(POINTWISE_CHUNK)).for_each(|(d, s)| add_into(d, s));
}

simd_dispatch!(fn add_into<T>(d: &mut [T], s: &[T]) => add_into_body);

#[inline(always)]
fn add_into_body<T: Float>(d: &mut [T], s: &[T]) {
    for (g, &v) in d.iter_mut().zip(s) {
        *g += v;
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
