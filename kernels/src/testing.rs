//! Helpers for the kernels' own tests: seeded random buffers and a closeness check.

use crate::dropout::uniform;

/// `len` values uniform in [−1, 1), a function of (seed, position).
pub fn random_vec(seed: u64, len: usize) -> Vec<f32> {
    (0..len).map(|i| (2.0 * uniform(seed, i as u64) - 1.0) as f32).collect()
}

/// max |fast − reference| ≤ tol · max(1, max |reference|): f32 sums of a few hundred
/// terms in a different order differ by a few ulps of the largest partial sum.
pub fn assert_close(fast: &[f32], reference: &[f32], tol: f32, what: &str) {
    assert_eq!(fast.len(), reference.len(), "{what}: lengths differ");
    let scale = reference.iter().fold(1.0f32, |m, v| m.max(v.abs()));
    let diff = fast.iter().zip(reference).fold(0.0f32, |m, (a, b)| m.max((a - b).abs()));
    assert!(diff <= tol * scale, "{what}: max |Δ| = {diff:e} exceeds {tol:e} · {scale}");
}
