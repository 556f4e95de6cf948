//! Nothing is built here. This script exists for its build-dependency in Cargo.toml:
//! `syn` with the features that the MPI binary's bindgen (mpi/) turns on, so that the
//! procedural macros (serde's, clap's, faer's) and every crate above them compile the
//! same for `ria` and `ria-mpi`. Otherwise `cargo build -p ria-mpi` after the test
//! build compiled nearly every dependency again (about 290 s of CI's 19 minutes).
fn main() {
    println!("cargo::rerun-if-changed=build.rs");
}
