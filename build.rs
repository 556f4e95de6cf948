//! Nothing is built here. This script exists for its build-dependency in Cargo.toml:
//! `syn` with the features that `--features mpi`'s bindgen turns on, so that the
//! procedural macros (serde's, clap's, faer's) and every crate above them compile the
//! same with and without MPI. Otherwise `cargo build --features mpi` after the test
//! build compiled nearly every dependency again (about 290 s of CI's 19 minutes).
fn main() {
    println!("cargo::rerun-if-changed=build.rs");
}
