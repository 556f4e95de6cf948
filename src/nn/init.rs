//! Parameter initializers, as PyTorch defines them.

use crate::rng::Rng;
use crate::tensor::{Shape, Tensor};
use ria_kernels::Float;

/// U(−bound, bound), bound = 1/√fan_in: PyTorch's default for Linear and Conv2d weights
/// (kaiming_uniform with a = √5) and biases.
pub fn uniform_fan_in<T: Float>(shape: impl Into<Shape>, fan_in: usize, rng: &mut Rng) -> Tensor<T> {
    let bound = 1.0 / (fan_in.max(1) as f64).sqrt();
    uniform(shape, -bound, bound, rng)
}

pub fn uniform<T: Float>(shape: impl Into<Shape>, lo: f64, hi: f64, rng: &mut Rng) -> Tensor<T> {
    let shape = shape.into();
    let data = (0..shape.numel()).map(|_| T::from_f64(rng.uniform(lo, hi))).collect();
    Tensor::from_vec(shape, data)
}

/// N(0, std²)
pub fn normal<T: Float>(shape: impl Into<Shape>, std: f64, rng: &mut Rng) -> Tensor<T> {
    let shape = shape.into();
    let data = (0..shape.numel()).map(|_| T::from_f64(std * rng.normal())).collect();
    Tensor::from_vec(shape, data)
}

/// kaiming_normal_(mode="fan_out", nonlinearity="relu"): N(0, 2 / fan_out), as
/// torchvision initializes the convolutions of ResNet and MobileNetV2.
pub fn kaiming_normal_fan_out<T: Float>(shape: impl Into<Shape>, fan_out: usize, rng: &mut Rng) -> Tensor<T> {
    normal(shape, (2.0 / fan_out.max(1) as f64).sqrt(), rng)
}
