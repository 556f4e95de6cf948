//! `Tensor`: a contiguous, row-major block of numbers with a shape. Nothing else:
//! views, strides and broadcasting live in the kernels' params, where they are explicit.

use ria_kernels::Float;
use std::fmt;

/// The sizes of a tensor's dimensions, outermost first (`[N, C, H, W]`).
#[derive(Clone, PartialEq, Eq, Hash, Default)]
pub struct Shape(pub Vec<usize>);

impl Shape {
    pub fn new(dims: &[usize]) -> Self {
        Shape(dims.to_vec())
    }
    pub fn numel(&self) -> usize {
        self.0.iter().product()
    }
    pub fn rank(&self) -> usize {
        self.0.len()
    }
    pub fn dims(&self) -> &[usize] {
        &self.0
    }
    /// The size of dimension `i`; negative counts from the end (-1 is the last).
    pub fn dim(&self, i: isize) -> usize {
        let idx = if i < 0 { self.0.len() as isize + i } else { i };
        self.0[idx as usize]
    }
    /// The view [outer, dims[axis], inner] used to reduce or concatenate along `axis`.
    pub fn around(&self, axis: usize) -> (usize, usize, usize) {
        let outer = self.0[..axis].iter().product();
        let inner = self.0[axis + 1..].iter().product();
        (outer, self.0[axis], inner)
    }
}

impl fmt::Display for Shape {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "[")?;
        for (i, d) in self.0.iter().enumerate() {
            if i > 0 {
                write!(f, ", ")?;
            }
            write!(f, "{d}")?;
        }
        write!(f, "]")
    }
}

impl fmt::Debug for Shape {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        fmt::Display::fmt(self, f)
    }
}

impl From<&[usize]> for Shape {
    fn from(d: &[usize]) -> Self {
        Shape(d.to_vec())
    }
}

impl<const R: usize> From<[usize; R]> for Shape {
    fn from(d: [usize; R]) -> Self {
        Shape(d.to_vec())
    }
}

#[derive(Clone, PartialEq)]
pub struct Tensor<T> {
    pub shape: Shape,
    pub data: Vec<T>,
}

impl<T: Float> Tensor<T> {
    pub fn zeros(shape: impl Into<Shape>) -> Self {
        let shape = shape.into();
        Tensor { data: vec![T::ZERO; shape.numel()], shape }
    }
    pub fn full(shape: impl Into<Shape>, value: T) -> Self {
        let shape = shape.into();
        Tensor { data: vec![value; shape.numel()], shape }
    }
    /// Panics if the data does not fill the shape (an internal invariant: callers build both).
    pub fn from_vec(shape: impl Into<Shape>, data: Vec<T>) -> Self {
        let shape = shape.into();
        assert_eq!(shape.numel(), data.len(), "Tensor::from_vec: {} values do not fill {}", data.len(), shape);
        Tensor { shape, data }
    }
    pub fn scalar(v: T) -> Self {
        Tensor { shape: Shape(vec![]), data: vec![v] }
    }
    pub fn numel(&self) -> usize {
        self.data.len()
    }
    /// The same data under another shape with as many elements.
    pub fn reshape(mut self, shape: impl Into<Shape>) -> Self {
        let shape = shape.into();
        assert_eq!(shape.numel(), self.data.len(), "reshape: {} into {}", self.shape, shape);
        self.shape = shape;
        self
    }
    /// Converts between f32 and f64 (or to itself).
    pub fn cast<U: Float>(&self) -> Tensor<U> {
        Tensor { shape: self.shape.clone(), data: self.data.iter().map(|v| U::from_f64(v.to_f64())).collect() }
    }
    /// Summary statistics as an auditor reads them: mean, std (population), min, max.
    pub fn stats(&self) -> TensorStats {
        let n = self.data.len().max(1) as f64;
        let mean = self.data.iter().map(|v| v.to_f64()).sum::<f64>() / n;
        let var = self.data.iter().map(|v| (v.to_f64() - mean).powi(2)).sum::<f64>() / n;
        let min = self.data.iter().map(|v| v.to_f64()).fold(f64::INFINITY, f64::min);
        let max = self.data.iter().map(|v| v.to_f64()).fold(f64::NEG_INFINITY, f64::max);
        TensorStats { mean, std: var.sqrt(), min, max }
    }
}

#[derive(Clone, Copy, Debug, PartialEq)]
pub struct TensorStats {
    pub mean: f64,
    pub std: f64,
    pub min: f64,
    pub max: f64,
}

impl<T: fmt::Debug> fmt::Debug for Tensor<T> {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        const SHOWN: usize = 8;
        write!(f, "Tensor{} {:?}", self.shape, &self.data[..self.data.len().min(SHOWN)])?;
        if self.data.len() > SHOWN {
            write!(f, " … ({} values)", self.data.len())?;
        }
        Ok(())
    }
}
