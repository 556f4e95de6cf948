//! The commands behind the `ria` binary, one file each.

pub mod audit;
pub mod demo;
pub mod eval;
pub mod explain;
pub mod generate;
pub mod gradcheck;
pub mod summary;
pub mod trace;
pub mod train;
