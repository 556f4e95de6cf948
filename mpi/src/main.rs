//! `ria-mpi`: the `ria` command line with its MPI backend (backend.rs), for
//! `mpirun -n N ria-mpi train …` and `mpirun -n N ria-mpi eval …` (docs/scaling.md).
//! Every other command runs as in `ria`; started without mpirun, so do these.

fn main() -> std::process::ExitCode {
    ria::cli::command::main(Some(ria_mpi::start))
}
