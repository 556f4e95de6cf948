//! The commands behind the `ria` binary, one file each: its flags (a clap `Args`
//! struct), the typed configuration they make, and its `run`. Commands call library
//! functions with typed values, never one another; command.rs only dispatches.

pub mod audit;
pub mod baselines;
pub mod command;
pub mod compare;
pub mod demo;
pub mod eval;
pub mod explain;
pub mod generate;
pub mod gradcheck;
pub mod inspect;
pub mod reproduce;
pub mod summary;
pub mod trace;
pub mod train;

use crate::error::{Error, Result};

pub use crate::parse::{positive, serde_name, size as parse_size};

/// A file a command was asked to write (`--json`, `--out`), checked before any work is
/// done: refused when it exists, unless `--force`, so that nothing a user made is
/// overwritten without it; and refused when it could not be written (a folder, a folder
/// that does not exist, one that cannot be written to), so that no work is lost to it.
pub fn refuse_existing(path: Option<&std::path::Path>, force: bool) -> Result<()> {
    match path {
        Some(p) if p.is_dir() => Err(Error::new(format!("{} is a folder: name the file to write", p.display()))),
        Some(p) if p.exists() && !force => {
            Err(Error::new(format!("{} exists: pass --force to overwrite it", p.display())))
        }
        Some(p) => crate::io::check_writable(p),
        None => Ok(()),
    }
}

/// The global thread pool of `--threads` (else `RIA_THREADS`, else every core): the flag
/// beats the variable, and an error names the one at fault. More threads than cores are
/// warned of: the same bits for any thread count, but threads beyond the cores only wait
/// on one another (1,000 threads on 2 cores: an epoch 850 times slower). The whole
/// command then runs on a thread of the pool (`ria::run_in_pool`), with the main
/// thread's stack size.
pub fn set_up_threads(flag: Option<usize>) -> Result<()> {
    let asked = match (flag, std::env::var("RIA_THREADS")) {
        (Some(n), _) => Some(n),
        (None, Ok(v)) if !v.trim().is_empty() => Some(v.trim().parse::<usize>().map_err(|_| {
            Error::new(format!(
                "RIA_THREADS={v}: not a thread count (a whole number, at least 1); unset it or pass --threads N"
            ))
        })?),
        _ => None,
    };
    if asked == Some(0) {
        return Err(Error::new("--threads (or RIA_THREADS) must be at least 1"));
    }
    let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
    if let Some(n) = asked.filter(|&n| n > cores) {
        eprintln!("warning: {n} threads on {cores} cores: the results are the same, but each thread beyond the cores slows the run; --threads {cores} or fewer is faster");
    }
    // 0: all cores.
    let threads = asked.unwrap_or(0);
    let pool = rayon::ThreadPoolBuilder::new().num_threads(threads).stack_size(8 << 20);
    pool.build_global().map_err(|e| Error::new(format!("could not set up {threads} threads: {e}")))
}

/// `1234567` as `1,234,567`.
pub fn thousands(n: u64) -> String {
    let s = n.to_string();
    let mut out = String::new();
    for (i, c) in s.chars().enumerate() {
        if i > 0 && (s.len() - i).is_multiple_of(3) {
            out.push(',');
        }
        out.push(c);
    }
    out
}

/// A checkpoint and the labelled split it runs on: the flags `ria eval` and `ria audit`
/// share.
#[derive(clap::Args, Debug, Clone)]
pub struct CheckpointOnSplit {
    /// A ria checkpoint.
    #[arg(long)]
    pub weights: std::path::PathBuf,
    /// A data set folder in BDD-OIA's layout (reason masks, when present, are used).
    #[arg(long)]
    pub data: std::path::PathBuf,
    /// train, val or test
    #[arg(long, default_value = "test")]
    pub split: String,
    /// official (the data set's files) or seeded (80/20)
    #[arg(long, default_value = "official", value_parser = serde_name::<crate::data::bddoia::SplitMode>)]
    pub split_mode: crate::data::bddoia::SplitMode,
    /// Seed of a seeded split (and of the audit's random choices).
    #[arg(long, default_value_t = 2022)]
    pub seed: u64,
    /// Fail on a listed image that is missing instead of skipping it (and counting it).
    #[arg(long)]
    pub strict_images: bool,
}

impl CheckpointOnSplit {
    /// The checkpoint, its vocabulary and the split's frames (at most `count`); with
    /// `subset`, only those with at least one of the vocabulary's reasons (the paper's).
    /// What was left out (missing images, "confuse" frames) is printed to stderr, as
    /// training prints it; with --strict-images a missing image is an error.
    pub fn load(
        &self,
        count: Option<usize>,
        subset: bool,
    ) -> crate::error::Result<(
        crate::models::RiaModel,
        crate::params::ParamStore<f32>,
        crate::data::reasons::Vocabulary,
        Vec<crate::data::bddoia::Sample>,
    )> {
        let (model, store) = crate::models::RiaModel::load(&self.weights)?;
        let vocab = model.vocabulary()?;
        let set = self.load_split(&vocab, count, subset)?;
        Ok((model, store, vocab, set))
    }

    /// The split's frames for a model of this vocabulary, as `load` reads them; the
    /// checkpoint is not read.
    pub fn load_split(
        &self,
        vocab: &crate::data::reasons::Vocabulary,
        count: Option<usize>,
        subset: bool,
    ) -> crate::error::Result<Vec<crate::data::bddoia::Sample>> {
        use crate::data::bddoia::MissingImages;
        let missing = if self.strict_images { MissingImages::Fail } else { MissingImages::Skip };
        let split = crate::data::bddoia::load_named_split(
            &self.data,
            &self.split,
            self.split_mode,
            self.seed,
            vocab.set,
            subset,
            missing,
        )?;
        eprintln!("{} split: {} frames ({})", self.split, split.samples.len(), split.stats.words());
        let mut set = split.samples;
        set.truncate(count.unwrap_or(usize::MAX));
        Ok(set)
    }
}

/// Starts this process as its MPI job's rank: what the `ria-mpi` binary (mpi/, the
/// MPI library's backend) gives the command line; `ria` itself has none.
pub type MpiStart = fn() -> Result<std::sync::Arc<dyn crate::dist::Collective>>;

/// How a ria without MPI says so, and how to get one with it.
const WITHOUT_MPI: &str = "this ria was built without MPI: build target/release/ria-mpi with \
     `cargo build --release -p ria-mpi` and start that (README, \"Many machines\")";

/// The process count when this process was started by mpirun (MPICH's and Open MPI's
/// launchers set these variables), if more than one; an error when this binary has no
/// MPI backend (`mpi`).
pub fn mpi_processes(mpi: Option<MpiStart>) -> Result<Option<usize>> {
    let size = ["PMI_SIZE", "OMPI_COMM_WORLD_SIZE", "PMIX_SIZE"]
        .iter()
        .find_map(|v| std::env::var(v).ok())
        .and_then(|v| v.trim().parse::<usize>().ok())
        .filter(|&n| n > 1);
    if let (Some(n), None) = (size, mpi) {
        return Err(Error::new(format!("started by mpirun with {n} processes, but {WITHOUT_MPI}")));
    }
    Ok(size)
}

/// This process's MPI rank, from the binary's backend.
pub fn mpi_collective(mpi: Option<MpiStart>) -> Result<std::sync::Arc<dyn crate::dist::Collective>> {
    match mpi {
        Some(start) => start(),
        None => Err(Error::new(WITHOUT_MPI)),
    }
}
