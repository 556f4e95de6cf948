//! The commands behind the `ria` binary, one file each.

pub mod generate;
pub mod gradcheck;
pub mod summary;
pub mod trace;
pub mod train;
