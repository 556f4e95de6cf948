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
    fn tanh(self) -> Self;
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
    ($t:ty, $name:literal) => {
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
                <$t>::tanh(self)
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

impl_float!(f32, "f32");
impl_float!(f64, "f64");

/// e^{v} for the v ≤ 0 of a softmax or a sigmoid (a value minus the maximum), with v
/// kept ≥ −80. e^{−80} ≈ 1.8·10⁻³⁵ is still a normal f32, so the result is exact to
/// rounding wherever it exceeds that and off by less than it elsewhere; and libm's exp
/// never takes its underflow path, which sets errno and is slower than the exp itself
/// by an order of magnitude (it took a quarter of a decoder step on saturated gates).
#[inline(always)]
pub fn exp_nonpositive<T: Float>(v: T) -> T {
    v.max_of(T::from_f64(-80.0)).exp()
}
