//! The ops of the tape, one file per op family: each file holds the forward method on
//! [`Tape`](crate::tape::Tape) and, beside it, the [`Op`](crate::tape::Op) that saves what
//! the backward needs and calls the kernel's backward. Shapes are checked here; the
//! kernels in `ria-kernels` only compute.

pub mod activation;
pub mod attention;
pub mod batchnorm;
pub mod concat;
pub mod conv;
pub mod decoder;
pub mod dropout;
pub mod elementwise;
pub mod embedding;
pub mod frozen;
pub mod layout;
pub mod linear;
pub mod loss;
pub mod lstm;
pub mod matmul;
pub mod pool;
pub mod reduce;
pub mod softmax;

pub use batchnorm::BatchNormState;
pub use conv::Conv2dConfig;
pub use lstm::LstmCellVars;
