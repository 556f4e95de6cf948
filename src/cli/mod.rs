//! The commands behind the `ria` binary, one file each.

pub mod gradcheck;
pub mod summary;
pub mod trace;
