//! The scalar type every kernel is generic over: `f32` for training, `f64` for
//! gradient checks.

use std::fmt::{Debug, Display};
use std::iter::Sum;
use std::ops::Neg;

/// A real floating-point scalar. The `faer` bound lets every kernel hand its
/// matrix products to faer; the methods below are the only math functions kernels use.
pub trait Float:
    faer::traits::RealField
    + Copy
    + Send
    + Sync
    + Default
    + Debug
    + Display
    + PartialOrd
    + Neg<Output = Self>
    + Sum
    + 'static
{
    const ZERO: Self;
    const ONE: Self;
    /// Name as PyTorch and safetensors spell it: "f32", "f64".
    const NAME: &'static str;

    fn from_f64(v: f64) -> Self;
    fn to_f64(self) -> f64;
    fn from_usize(v: usize) -> Self {
        Self::from_f64(v as f64)
    }
    fn exp(self) -> Self;
    fn ln(self) -> Self;
    fn sqrt(self) -> Self;
    /// tanh: f64 through libm; f32 through [`tanh_f32`], written so that loops over it
    /// vectorize.
    fn tanh(self) -> Self;
    /// e^{v} for v ≤ 0 (see the free function [`exp_nonpositive`]).
    fn exp_nonpositive(self) -> Self;
    fn abs(self) -> Self;
    fn is_finite(self) -> bool;
    /// The larger of two values; NaN in either propagates as NaN.
    fn max_of(self, other: Self) -> Self {
        if self.is_nan_value() || other > self {
            if self.is_nan_value() {
                self
            } else {
                other
            }
        } else {
            self
        }
    }
    fn is_nan_value(self) -> bool;
}

macro_rules! impl_float {
    ($t:ty, $name:literal, $exp_nonpositive:path, $tanh:path) => {
        impl Float for $t {
            const ZERO: Self = 0.0;
            const ONE: Self = 1.0;
            const NAME: &'static str = $name;
            #[inline(always)]
            fn from_f64(v: f64) -> Self {
                v as $t
            }
            #[inline(always)]
            fn to_f64(self) -> f64 {
                self as f64
            }
            #[inline(always)]
            fn exp(self) -> Self {
                <$t>::exp(self)
            }
            #[inline(always)]
            fn ln(self) -> Self {
                <$t>::ln(self)
            }
            #[inline(always)]
            fn sqrt(self) -> Self {
                <$t>::sqrt(self)
            }
            #[inline(always)]
            fn tanh(self) -> Self {
                $tanh(self)
            }
            #[inline(always)]
            fn exp_nonpositive(self) -> Self {
                $exp_nonpositive(self)
            }
            #[inline(always)]
            fn abs(self) -> Self {
                <$t>::abs(self)
            }
            #[inline(always)]
            fn is_finite(self) -> bool {
                <$t>::is_finite(self)
            }
            #[inline(always)]
            fn is_nan_value(self) -> bool {
                <$t>::is_nan(self)
            }
        }
    };
}

impl_float!(f32, "f32", exp_nonpositive_f32, tanh_f32);
impl_float!(f64, "f64", exp_nonpositive_f64, f64::tanh);

/// e^{v} for the v ≤ 0 of a softmax or a sigmoid (a value minus the maximum), with v
/// kept ≥ −80. e^{−80} ≈ 1.8·10⁻³⁵ is still a normal f32, so the result is exact to
/// rounding wherever it exceeds that and off by less than it elsewhere. f64 goes through
/// libm (gradient checks want its accuracy), f32 through [`exp_nonpositive_f32`].
#[inline(always)]
pub fn exp_nonpositive<T: Float>(v: T) -> T {
    v.exp_nonpositive()
}

#[inline(always)]
fn exp_nonpositive_f64(v: f64) -> f64 {
    // libm's exp takes a slow underflow path (it sets errno) far below −80.
    v.max(-80.0).exp()
}

/// e^{v} for v ≤ 0 in f32, as Cephes' expf computes it, written without branches or
/// calls so that a loop over it compiles to vector code (libm's expf is one scalar call
/// per element, which the LSTM's gates would pay at every step: docs/performance.md).
/// Only +, ·, comparisons and integer
/// conversions: the same bits at every vector width (no FMA contraction in Rust).
///   v = n·ln 2 + r,  n = round(v / ln 2),  |r| ≤ ln 2 / 2
///   e^{v} = 2ⁿ · e^{r},  e^{r} ≈ 1 + r + r²·P(r)  (P of degree 5, Cephes' coefficients)
/// ln 2 is split in two (C1 + C2, C1 exact in 9 bits) so that n·C1 is exact and r keeps
/// its low bits. Measured against f64's exp on 8·10⁶ points of [−80, 0]: largest relative
/// error 8.1·10⁻⁸ (libm's expf: 6.0·10⁻⁸); the test below holds it under 10⁻⁷.
#[inline(always)]
pub fn exp_nonpositive_f32(v: f32) -> f32 {
    const LOG2E: f32 = std::f32::consts::LOG2_E;
    const C1: f32 = 0.693_359_4; // 355/512
    const C2: f32 = -2.121_944_4e-4; // ln 2 − C1
                                     // 1.5·2²³: adding and subtracting it rounds to the nearest integer (|v/ln 2| < 2²²).
    const ROUND: f32 = 12_582_912.0;
    let v = v.clamp(-80.0, 0.0);
    let shifted = v * LOG2E + ROUND; // ROUND + n, exactly (its ulp is 1)
    let n = shifted - ROUND;
    let r = (v - n * C1) - n * C2;
    let p =
        ((((1.987_569_1e-4 * r + 1.398_2e-3) * r + 8.333_452e-3) * r + 4.166_579_6e-2) * r + 1.666_666_5e-1) * r + 0.5;
    let e_r = (p * (r * r) + r) + 1.0;
    // 2ⁿ from its exponent bits: n ∈ [−116, 0], so n + 127 is a normal exponent. n is
    // read off shifted's bits (ROUND + n lies in [2²³, 2²⁴), where consecutive integers
    // are consecutive bit patterns), not by `n as i32`: Rust's saturating float-to-int
    // cast does not vectorize, and made every vector exp sixteen scalar conversions.
    let n_int = shifted.to_bits().wrapping_sub(ROUND.to_bits()) as i32;
    let two_n = f32::from_bits(((n_int + 127) as u32) << 23);
    e_r * two_n
}

/// tanh in f32 without branches or calls (vectorizes as [`exp_nonpositive_f32`]):
///   |x| < 0.625:  x + x³·Q(x²)                      (Cephes' tanhf polynomial)
///   otherwise:    sign(x) · (1 − e) / (1 + e),  e = e^{−2|x|}  (no cancellation: e ≤ 0.29)
/// Measured against f64's tanh on 8·10⁶ points of [−10, 10]: largest relative error
/// 1.5·10⁻⁷ (libm's tanhf: 1.6·10⁻⁷); the test below holds it under 2·10⁻⁷.
#[inline(always)]
pub fn tanh_f32(x: f32) -> f32 {
    let a = x.abs();
    let z = x * x;
    let small =
        ((((-5.704_988_7e-3 * z + 2.063_909e-2) * z - 5.373_971_6e-2) * z + 1.333_144_2e-1) * z - 3.333_328e-1) * z * x
            + x;
    let e = exp_nonpositive_f32(-2.0 * a);
    let large = ((1.0 - e) / (1.0 + e)).copysign(x);
    if a < 0.625 {
        small
    } else {
        large
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Relative error of f against the f64 reference over n points of [lo, hi], with
    /// its worst point.
    fn worst(lo: f32, hi: f32, n: usize, f: impl Fn(f32) -> f32, reference: impl Fn(f64) -> f64) -> (f64, f32) {
        (0..=n)
            .map(|i| {
                let x = lo + (hi - lo) * (i as f32 / n as f32);
                let (got, want) = (f(x) as f64, reference(x as f64));
                ((got - want).abs() / want.abs().max(f64::MIN_POSITIVE), x)
            })
            .fold((0.0, 0.0), |a, b| if b.0 > a.0 { b } else { a })
    }

    #[test]
    fn exp_f32_matches_f64_exp() {
        let (err, at) = worst(-80.0, 0.0, 4_000_000, exp_nonpositive_f32, f64::exp);
        assert!(err < 1e-7, "exp_nonpositive_f32: relative error {err:e} at {at}");
        let (err, at) = worst(-1e-3, 0.0, 100_000, exp_nonpositive_f32, f64::exp);
        assert!(err < 1.2e-7, "exp_nonpositive_f32 near 0: relative error {err:e} at {at}");
        assert_eq!(exp_nonpositive_f32(0.0), 1.0);
        assert_eq!(exp_nonpositive_f32(-1000.0), exp_nonpositive_f32(-80.0));
        assert!(exp_nonpositive_f32(-80.0) > 0.0);
    }

    /// The exponent read off the bits is the one `n as i32` gives, at every n the clamp
    /// allows and at points between (so the vectorizable form has the cast's values).
    #[test]
    fn exponent_bits_are_the_cast() {
        const ROUND: f32 = 12_582_912.0;
        for i in 0..=1_000_000 {
            let v = -80.0 * (i as f32 / 1_000_000.0);
            let shifted = v * std::f32::consts::LOG2_E + ROUND;
            let n = shifted - ROUND;
            assert_eq!(shifted.to_bits().wrapping_sub(ROUND.to_bits()) as i32, n as i32, "at {v}");
        }
    }

    #[test]
    fn tanh_f32_matches_f64_tanh() {
        for (lo, hi) in [(-10.0, 10.0), (-0.7, 0.7), (-1e-3, 1e-3)] {
            let (err, at) = worst(lo, hi, 2_000_000, tanh_f32, f64::tanh);
            assert!(err < 2e-7, "tanh_f32 on [{lo}, {hi}]: relative error {err:e} at {at}");
        }
        assert_eq!(tanh_f32(0.0), 0.0);
        assert_eq!(tanh_f32(50.0), 1.0);
        assert_eq!(tanh_f32(-50.0), -1.0);
        assert_eq!(tanh_f32(f32::MIN_POSITIVE), f32::MIN_POSITIVE);
    }
}
