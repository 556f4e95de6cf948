//! The `ria` binary: the command line (src/cli/command.rs), without MPI (the `ria-mpi`
//! binary of mpi/ is the same command line with it).

fn main() -> std::process::ExitCode {
    ria::cli::command::main(None)
}
