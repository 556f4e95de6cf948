//! The commands behind the `ria` binary, one file each.

pub mod gradcheck;
