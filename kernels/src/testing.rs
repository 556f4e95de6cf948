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

/// `len` f64 values uniform in [lo, hi), a function of (seed, position).
pub fn random_f64(seed: u64, len: usize, lo: f64, hi: f64) -> Vec<f64> {
    (0..len).map(|i| lo + (hi - lo) * uniform(seed, i as u64)).collect()
}

/// The finite-difference step: truncation error O(h²) ≈ 1e-10 relative.
const STEP: f64 = 1e-5;
/// The bar: ‖analytic − numeric‖∞ over max(‖analytic‖∞, ‖numeric‖∞, 1e-3).
const TOLERANCE: f64 = 1e-6;

/// Checks a kernel pair's backward against central finite differences, in f64.
///
/// `forward(inputs)` returns every output the kernel writes, concatenated. `backward(inputs,
/// dy, grads)` must add to `grads[i]` (one buffer per input, its length) the gradient of
/// Σ dy ⊙ forward(inputs) with respect to each input listed in `wrt` (the others are
/// indices, masks or constants, and their buffers are ignored). With f = Σ r ⊙ y for a
/// fixed random r, every coordinate of every `wrt` input is estimated as
///   ∂f/∂θ ≈ (f(θ + h) − f(θ − h)) / 2h,   h = 1e-5,
/// and the largest difference from the analytic gradient, over the larger of the two
/// gradients' largest magnitudes (at least 1e-3), must be ≤ 1e-6. Inputs must lie off
/// every kink (relu at 0, max-pool ties) by more than h: the caller draws them so.
///
/// Backward is also run into buffers that already hold 0.25 everywhere: it must add (the
/// kernels' rule), giving 0.25 + the gradient.
pub fn check_gradients(
    what: &str,
    inputs: &[Vec<f64>],
    wrt: &[usize],
    forward: impl Fn(&[Vec<f64>]) -> Vec<f64>,
    backward: impl Fn(&[Vec<f64>], &[f64], &mut [Vec<f64>]),
) {
    let out = forward(inputs);
    let r = random_f64(0x5eed ^ out.len() as u64, out.len(), -1.0, 1.0);
    let f = |x: &[Vec<f64>]| forward(x).iter().zip(&r).map(|(y, r)| y * r).sum::<f64>();
    let mut grads: Vec<Vec<f64>> = inputs.iter().map(|x| vec![0.0; x.len()]).collect();
    backward(inputs, &r, &mut grads);
    let mut shifted: Vec<Vec<f64>> = inputs.iter().map(|x| vec![0.25; x.len()]).collect();
    backward(inputs, &r, &mut shifted);
    for &i in wrt {
        let mut numeric = vec![0.0; inputs[i].len()];
        let mut x = inputs.to_vec();
        for (k, n) in numeric.iter_mut().enumerate() {
            let v = inputs[i][k];
            x[i][k] = v + STEP;
            let up = f(&x);
            x[i][k] = v - STEP;
            let down = f(&x);
            x[i][k] = v;
            *n = (up - down) / (2.0 * STEP);
        }
        let scale = grads[i].iter().chain(&numeric).fold(1e-3f64, |m, g| m.max(g.abs()));
        let (k, diff) = grads[i]
            .iter()
            .zip(&numeric)
            .map(|(a, n)| (a - n).abs())
            .enumerate()
            .fold((0, 0.0), |best, (k, d)| if d > best.1 { (k, d) } else { best });
        assert!(
            diff / scale <= TOLERANCE,
            "{what}: input {i}'s gradient is off by {:.2e} relative (coordinate {k}: analytic {}, numeric {})",
            diff / scale,
            grads[i][k],
            numeric[k]
        );
        for (k, (s, g)) in shifted[i].iter().zip(&grads[i]).enumerate() {
            assert!(
                (s - (0.25 + g)).abs() <= 1e-12 * (1.0 + g.abs()),
                "{what}: input {i}'s gradient was not added to its buffer (coordinate {k}: {s}, expected 0.25 + {g})"
            );
        }
    }
}

/// `len` values uniform in ±[lo, hi): magnitudes at least lo, signs mixed (values a
/// kink at 0 cannot reach within the finite-difference step).
pub fn off_zero(seed: u64, len: usize, lo: f64, hi: f64) -> Vec<f64> {
    random_f64(seed, len, lo, hi)
        .into_iter()
        .enumerate()
        .map(|(i, v)| if uniform(seed ^ 0x51, i as u64) < 0.5 { -v } else { v })
        .collect()
}
