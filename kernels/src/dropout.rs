//! Inverted dropout with a seeded, counter-based mask: element i is kept when
//! u(seed, i) ≥ p, with u uniform in [0, 1) from SplitMix64 of (seed, i). The mask
//! depends only on the seed and the position, never on threads or call order.

use crate::Float;
use rayon::prelude::*;

/// SplitMix64's finalizer: a bijective mix of 64 bits.
#[inline]
pub fn splitmix64(mut z: u64) -> u64 {
    z = z.wrapping_add(0x9E37_79B9_7F4A_7C15);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// u(seed, i) in [0, 1), 53 random bits.
#[inline]
pub fn uniform(seed: u64, i: u64) -> f64 {
    let bits = splitmix64(splitmix64(seed) ^ i.wrapping_mul(0xD1B5_4A32_D192_ED03));
    (bits >> 11) as f64 / (1u64 << 53) as f64
}

/// mask[i] = 1/(1−p) if kept else 0;  y = x ⊙ mask.  p = 1 drops everything (y = 0).
pub fn dropout_forward<T: Float>(
    y: &mut [T],    // [L]
    mask: &mut [T], // [L] (saved)
    x: &[T],        // [L]
    p: f64,
    seed: u64,
) {
    assert!((0.0..=1.0).contains(&p), "dropout: p = {p} outside [0, 1]");
    let keep_scale = if p < 1.0 { T::from_f64(1.0 / (1.0 - p)) } else { T::ZERO };
    mask.par_iter_mut().enumerate().for_each(|(i, m)| {
        *m = if uniform(seed, i as u64) >= p { keep_scale } else { T::ZERO };
    });
    crate::elementwise::mul_forward(y, x, mask);
}

/// dx += dy ⊙ mask
pub fn dropout_backward<T: Float>(dx: &mut [T], dy: &[T], mask: &[T]) {
    crate::activation::accumulate_mapped(dx, dy, mask, |d, m| d * m);
}

#[cfg(test)]
mod tests {
    use super::*;

    /// dx against central differences in f64 (the mask is a function of the seed, so
    /// every evaluation draws the same one).
    #[test]
    fn backward_matches_finite_differences() {
        use crate::testing::{check_gradients, random_f64};
        let forward = |v: &[Vec<f64>]| {
            let (mut y, mut mask) = (vec![0.0; v[0].len()], vec![0.0; v[0].len()]);
            dropout_forward(&mut y, &mut mask, &v[0], 0.4, 9);
            (y, mask)
        };
        let x = random_f64(87, 20, -1.0, 1.0);
        assert!(forward(std::slice::from_ref(&x)).1.contains(&0.0), "the draw drops nothing");
        check_gradients(
            "dropout",
            &[x],
            &[0],
            |v| forward(v).0,
            |v, dy, g| dropout_backward(&mut g[0], dy, &forward(v).1),
        );
    }
}
