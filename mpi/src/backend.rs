//! The MPI backend: rsmpi over the system's MPI library (MPICH from Debian in
//! tools/mpi_test.sh). One process per rank, started by `mpirun`.
//!
//! The all-reduce is not MPI_Allreduce, whose order of summation is the library's
//! choice: the buffer is cut into N chunks, chunk j goes to rank j from every rank
//! (MPI_Alltoallv), rank j sums the N pieces of its chunk in rank order, and the summed
//! chunks are gathered back everywhere (MPI_Allgatherv). Each rank sends and receives
//! 2·(N−1)/N of the buffer, as a ring all-reduce does, and every element is
//! ((x_0 + x_1) + x_2) + …, the sum the simulated backend computes: the same bits.
//!
//! Buffers of at most 256 KiB over all ranks (synchronized batch norm's per-channel
//! sums, three per layer and step) are instead all-gathered whole and summed in rank
//! order by every rank: the same bits, in log N steps instead of 2·(N−1).
//!
//! MPI errors are fatal (the library's default handler ends the job), so the operations
//! here return Ok or do not return.

use mpi::datatype::{Partition, PartitionMut};
use mpi::topology::SimpleCommunicator;
use mpi::traits::*;
use mpi::Count;
use ria::dist::Collective;
use ria::error::{Error, Result};
use std::sync::{Arc, Mutex};

/// Up to this many bytes gathered from all ranks, a buffer is summed from an
/// all-gather rather than cut into chunks (see `Mpi::all_reduce`).
const SMALL: usize = 256 << 10;

pub struct Mpi {
    /// Every call goes through this lock, so the library sees one thread at a time
    /// (initialized with MPI_THREAD_SERIALIZED).
    world: Mutex<SimpleCommunicator>,
    rank: usize,
    size: usize,
    library: String,
    /// "rank 0 pid 1234 on host-a, rank 1 pid …": every rank's process.
    peers: String,
    /// Finalizes MPI when the last reference goes; declared last, so dropped last.
    _universe: mpi::environment::Universe,
}

// SAFETY: the communicator is only used under the `world` lock, and MPI was initialized
// with MPI_THREAD_SERIALIZED (calls from any thread, one at a time).
unsafe impl Send for Mpi {}
unsafe impl Sync for Mpi {}

impl Mpi {
    /// Initializes MPI (once per process).
    pub fn init() -> Result<Arc<Mpi>> {
        let (universe, threading) = mpi::initialize_with_threading(mpi::Threading::Serialized)
            .ok_or_else(|| Error::new("MPI was initialized already in this process"))?;
        if threading < mpi::Threading::Serialized {
            return Err(Error::new(format!(
                "the MPI library offers {threading:?} threading; ria needs at least Serialized"
            )));
        }
        let world = universe.world();
        let (rank, size) = (world.rank() as usize, world.size() as usize);
        let library = mpi::environment::library_version()
            .ok()
            .and_then(|v| v.lines().next().map(|l| l.split_whitespace().collect::<Vec<_>>().join(" ")))
            .unwrap_or_else(|| "an MPI library".into());
        let mpi = Mpi { world: Mutex::new(world), rank, size, library, peers: String::new(), _universe: universe };
        // Which process is which rank: mpirun names a process that died by its PID and
        // host, so the log says which rank that was.
        let me = format!("rank {rank} pid {} on {}", std::process::id(), hostname());
        let all = mpi.all_gather_bytes(me.as_bytes())?;
        let peers = all.iter().map(|b| String::from_utf8_lossy(b).into_owned()).collect::<Vec<_>>().join(", ");
        Ok(Arc::new(Mpi { peers, ..mpi }))
    }

    fn world(&self) -> std::sync::MutexGuard<'_, SimpleCommunicator> {
        self.world.lock().unwrap_or_else(|e| e.into_inner())
    }

    fn all_reduce<T>(&self, buf: &mut [T]) -> Result<()>
    where
        T: Equivalence + Copy + Default + std::ops::AddAssign,
    {
        let (n, len) = (self.size, buf.len());
        if n == 1 {
            return Ok(());
        }
        if len * n * std::mem::size_of::<T>() <= SMALL {
            // Small buffers (synchronized batch norm's sums): every rank's whole buffer
            // gathered (MPI_Allgather, a logarithmic number of steps) and summed here in
            // rank order: the same sum as below, without its N − 1 exchanges' latency.
            let mut all = vec![T::default(); len * n];
            self.world().all_gather_into(&buf[..], &mut all[..]);
            buf.copy_from_slice(&all[..len]);
            for piece in all.chunks_exact(len.max(1)).skip(1) {
                for (a, &b) in buf.iter_mut().zip(piece) {
                    *a += b;
                }
            }
            return Ok(());
        }
        let bounds: Vec<usize> = (0..=n).map(|r| r * len / n).collect();
        let counts: Vec<Count> = (0..n).map(|r| (bounds[r + 1] - bounds[r]) as Count).collect();
        let displs: Vec<Count> = bounds[..n].iter().map(|&b| b as Count).collect();
        let mine = counts[self.rank] as usize;
        let mut pieces = vec![T::default(); mine * n];
        let piece_counts = vec![mine as Count; n];
        let piece_displs: Vec<Count> = (0..n).map(|r| (r * mine) as Count).collect();
        let world = self.world();
        {
            let send = Partition::new(&buf[..], &counts[..], &displs[..]);
            let mut recv = PartitionMut::new(&mut pieces[..], &piece_counts[..], &piece_displs[..]);
            world.all_to_all_varcount_into(&send, &mut recv);
        }
        let mut chunk = pieces[..mine].to_vec();
        for piece in pieces.chunks_exact(mine.max(1)).skip(1) {
            for (a, &b) in chunk.iter_mut().zip(piece) {
                *a += b;
            }
        }
        let mut gathered = PartitionMut::new(buf, &counts[..], &displs[..]);
        world.all_gather_varcount_into(&chunk[..], &mut gathered);
        Ok(())
    }
}

/// This machine's name, as the log shows it beside each rank.
fn hostname() -> String {
    let mut buf = [0u8; 256];
    // SAFETY: gethostname writes at most buf.len() bytes into buf.
    let ok = unsafe { libc::gethostname(buf.as_mut_ptr().cast(), buf.len()) } == 0;
    let end = buf.iter().position(|&b| b == 0).unwrap_or(buf.len());
    if ok {
        String::from_utf8_lossy(&buf[..end]).into_owned()
    } else {
        "an unnamed host".into()
    }
}

impl Collective for Mpi {
    fn rank(&self) -> usize {
        self.rank
    }
    fn size(&self) -> usize {
        self.size
    }
    fn all_reduce_f32(&self, buf: &mut [f32]) -> Result<()> {
        self.all_reduce(buf)
    }
    fn all_reduce_f64(&self, buf: &mut [f64]) -> Result<()> {
        self.all_reduce(buf)
    }
    fn broadcast_f32(&self, buf: &mut [f32], root: usize) -> Result<()> {
        self.world().process_at_rank(root as i32).broadcast_into(buf);
        Ok(())
    }
    fn all_gather_bytes(&self, bytes: &[u8]) -> Result<Vec<Vec<u8>>> {
        let world = self.world();
        let mut lengths = vec![0 as Count; self.size];
        world.all_gather_into(&(bytes.len() as Count), &mut lengths[..]);
        let displs: Vec<Count> = lengths.iter().scan(0, |at, &l| Some(std::mem::replace(at, *at + l))).collect();
        let mut all = vec![0u8; lengths.iter().map(|&l| l as usize).sum()];
        {
            let mut recv = PartitionMut::new(&mut all[..], &lengths[..], &displs[..]);
            world.all_gather_varcount_into(bytes, &mut recv);
        }
        Ok(lengths.iter().zip(&displs).map(|(&l, &d)| all[d as usize..(d + l) as usize].to_vec()).collect())
    }
    fn barrier(&self) -> Result<()> {
        self.world().barrier();
        Ok(())
    }
    fn describe(&self) -> String {
        format!("MPI, {} processes ({}; {})", self.size, self.library, self.peers)
    }
    fn abort(&self, message: &str) {
        eprintln!("error: {message}");
        // A rank's stderr reaches mpirun through its proxy, which the abort tears down:
        // give it time to forward the message first (on a loaded machine it was lost,
        // and tools/mpi_test.sh saw a refused job with an empty log).
        std::thread::sleep(std::time::Duration::from_millis(500));
        // Not through the lock: the rank may hold it, waiting in a collective.
        SimpleCommunicator::world().abort(1);
    }
}
