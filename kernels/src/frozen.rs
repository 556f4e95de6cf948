//! Kinks held fixed. ReLU, ReLU6 and max-pool are piecewise linear: which piece an
//! element takes (its *side*: below 0, between, at or above 6; a window's *winner*) is
//! decided by the forward. Finite differences across a decision measure neither piece,
//! while a backward differentiates the piece the forward chose. These kernels read the
//! decisions off one forward and apply them in the next, so that a perturbed forward
//! stays on the same pieces: its differences then converge to exactly what a correct
//! backward computes (the gradient of the function with the decisions held), however
//! close an element sits to a kink.
//!
//! - side(y) for ReLU: 1 where y > 0 (y = x), else 0 (y = 0);
//!   for ReLU6: 0 where y ≤ 0 (y = 0), 2 where y ≥ 6 (y = 6), else 1 (y = x).
//!   These are the sets on which `relu_backward` and `relu6_backward` pass dy or not.
//! - frozen forward: y = x on side 1, the side's constant elsewhere;
//!   max-pool: y = x[winner] per window (winner as `maxpool2d_forward`'s argmax).
//!
//! At the recorded input itself the frozen forwards give the plain forwards' bits.

use crate::activation::Activation;
use crate::pool::MaxPool2dParams;
use crate::Float;

/// An element's piece: below the lower kink (y = 0), between (y = x), above the upper
/// (y = 6, ReLU6 only).
pub const LOW: u8 = 0;
pub const LINEAR: u8 = 1;
pub const HIGH: u8 = 2;

/// Appends the side of every element of `y`, a ReLU's or ReLU6's output.
pub fn record_sides<T: Float>(sides: &mut Vec<u8>, y: &[T], kind: Activation) {
    let six = T::from_f64(6.0);
    sides.extend(y.iter().map(|&v| match kind {
        Activation::Relu if v > T::ZERO => LINEAR,
        Activation::Relu => LOW,
        Activation::Relu6 if v <= T::ZERO => LOW,
        Activation::Relu6 if v >= six => HIGH,
        Activation::Relu6 => LINEAR,
        _ => panic!("record_sides: {kind:?} has no kink"),
    }));
}

/// y = x on side LINEAR, 0 on LOW, 6 on HIGH: the activation with every element held on
/// the piece `sides` recorded.
pub fn activation_forward_frozen<T: Float>(y: &mut [T], x: &[T], sides: &[u8]) {
    assert!(y.len() == x.len() && x.len() == sides.len(), "activation_forward_frozen: lengths differ");
    let six = T::from_f64(6.0);
    for ((y, &x), &side) in y.iter_mut().zip(x).zip(sides) {
        *y = match side {
            LINEAR => x,
            LOW => T::ZERO,
            _ => six,
        };
    }
}

/// y[n, c, o] = x[n, c, winner[n, c, o]]: max-pool with each window's winner held.
pub fn maxpool2d_forward_frozen<T: Float>(
    y: &mut [T],    // [N, C, H_out, W_out]
    x: &[T],        // [N, C, H, W]
    winner: &[u32], // [N, C, H_out, W_out], indices within a plane
    p: &MaxPool2dParams,
) {
    let (hw_out, hw) = (p.out_h() * p.out_w(), p.in_h * p.in_w);
    assert!(y.len() == winner.len() && y.len() == p.batch * p.channels * hw_out, "maxpool2d_forward_frozen: y");
    assert_eq!(x.len(), p.batch * p.channels * hw, "maxpool2d_forward_frozen: x");
    for ((y, w), x) in y.chunks_mut(hw_out).zip(winner.chunks(hw_out)).zip(x.chunks(hw)) {
        for (y, &at) in y.iter_mut().zip(w) {
            *y = x[at as usize];
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::activation::{relu6_forward, relu_forward};
    use crate::pool::maxpool2d_forward;
    use crate::testing::random_vec;

    fn bits(v: &[f64]) -> Vec<u64> {
        v.iter().map(|x| x.to_bits()).collect()
    }

    /// At the recorded input the frozen forward gives the plain one's bits (the kinks
    /// themselves, ±0 and 6 included); moved across a kink it stays on the recorded
    /// piece where the plain one changes piece.
    #[test]
    fn frozen_activations_are_the_plain_ones_at_the_record_and_linear_across_kinks() {
        let mut x: Vec<f64> = random_vec(3, 61).iter().map(|&v| 9.0 * v as f64).collect();
        x[..4].copy_from_slice(&[-0.0, 0.0, 6.0, 1e-300]);
        type Forward = fn(&mut [f64], &[f64]);
        for (kind, plain) in [(Activation::Relu, relu_forward as Forward), (Activation::Relu6, relu6_forward)] {
            let mut y = vec![0.0; x.len()];
            plain(&mut y, &x);
            let mut sides = Vec::new();
            record_sides(&mut sides, &y, kind);
            let mut frozen = vec![f64::NAN; x.len()];
            activation_forward_frozen(&mut frozen, &x, &sides);
            assert_eq!(bits(&frozen), bits(&y), "{kind:?}");
            // Every element moved by ±0.5 towards and past its nearest kink.
            let moved: Vec<f64> =
                x.iter().map(|&v| if (v - 6.0).abs() < v.abs() { v - 6.5 * v.signum() } else { -v }).collect();
            activation_forward_frozen(&mut frozen, &moved, &sides);
            for i in 0..x.len() {
                let expected = match sides[i] {
                    LINEAR => moved[i],
                    LOW => 0.0,
                    _ => 6.0,
                };
                assert_eq!(frozen[i], expected, "{kind:?} at {i}: x {} moved to {}", x[i], moved[i]);
            }
            assert!(sides.contains(&LINEAR) && sides.contains(&LOW));
        }
    }

    /// With its own argmax the frozen max-pool gives the plain one's bits (non-square
    /// planes, padding, overlapping windows); with a perturbed input it reads the
    /// recorded winners, not the new maxima.
    #[test]
    fn frozen_maxpool_reads_the_recorded_winners() {
        let p = MaxPool2dParams { batch: 2, channels: 3, in_h: 7, in_w: 5, kernel: 3, stride: 2, pad: 1 };
        let x: Vec<f64> = random_vec(5, 2 * 3 * 7 * 5).iter().map(|&v| v as f64).collect();
        let n = p.batch * p.channels * p.out_h() * p.out_w();
        let (mut y, mut arg) = (vec![0.0; n], vec![0u32; n]);
        maxpool2d_forward(&mut y, &mut arg, &x, &p);
        let mut frozen = vec![f64::NAN; n];
        maxpool2d_forward_frozen(&mut frozen, &x, &arg, &p);
        assert_eq!(bits(&frozen), bits(&y));
        let flipped: Vec<f64> = x.iter().map(|v| -v).collect();
        maxpool2d_forward_frozen(&mut frozen, &flipped, &arg, &p);
        assert!(frozen.iter().zip(&y).all(|(f, y)| *f == -y));
        let mut fresh = vec![0.0; n];
        maxpool2d_forward(&mut fresh, &mut arg.clone(), &flipped, &p);
        assert_ne!(bits(&fresh), bits(&frozen), "the flipped input's own maxima are other elements");
    }
}
