//! The MPI backend of data-parallel training (backend.rs), for the `ria-mpi` binary
//! (main.rs) and the collective bench.

mod backend;

pub use backend::Mpi;

/// Starts this process as its MPI job's rank: the `ria::cli::MpiStart` the binary gives
/// the command line.
pub fn start() -> ria::error::Result<std::sync::Arc<dyn ria::dist::Collective>> {
    Ok(Mpi::init()?)
}
