//! N simulated ranks in one process, one thread each: the backend the test suite trains
//! with (and `ria train --simulate-ranks N`). Every operation is an exchange through
//! shared slots between two waits of all ranks: each rank puts its values in its slot,
//! all wait, each reads what it needs (for a sum: every slot, in rank order, element by
//! element, as the MPI backend sums), all wait again before the slots are reused. A rank
//! that fails wakes the waiting ones with an error naming it, so a run never hangs.

use super::Collective;
use crate::error::{Error, Result};
use std::any::Any;
use std::panic::AssertUnwindSafe;
use std::sync::{Arc, Condvar, Mutex, RwLock};

type Slot = Option<Box<dyn Any + Send + Sync>>;

struct Shared {
    size: usize,
    state: Mutex<State>,
    turn: Condvar,
    slots: RwLock<Vec<Slot>>,
}

struct State {
    arrived: usize,
    generation: u64,
    /// The first rank that failed, and why.
    failed: Option<(usize, String)>,
}

impl Shared {
    /// Waits until every rank has arrived (or one has failed).
    fn wait(&self) -> Result<()> {
        let mut s = self.state.lock().unwrap_or_else(|e| e.into_inner());
        if let Some(f) = &s.failed {
            return Err(failure(f));
        }
        let generation = s.generation;
        s.arrived += 1;
        if s.arrived == self.size {
            (s.arrived, s.generation) = (0, generation + 1);
            self.turn.notify_all();
            return Ok(());
        }
        while s.generation == generation && s.failed.is_none() {
            s = self.turn.wait(s).unwrap_or_else(|e| e.into_inner());
        }
        match (&s.failed, s.generation == generation) {
            (Some(f), true) => Err(failure(f)),
            _ => Ok(()),
        }
    }
}

fn failure((rank, message): &(usize, String)) -> Error {
    Error::new(format!("rank {rank} failed: {message}"))
}

/// One simulated rank.
pub struct Threads {
    rank: usize,
    shared: Arc<Shared>,
}

impl Threads {
    /// Puts `mine` in this rank's slot, waits for all, runs `read` over every rank's
    /// values (in rank order), waits for all again.
    fn exchange<T: Send + Sync + 'static, R>(&self, mine: Vec<T>, read: impl FnOnce(&[&Vec<T>]) -> R) -> Result<R> {
        self.shared.slots.write().unwrap_or_else(|e| e.into_inner())[self.rank] = Some(Box::new(mine));
        self.shared.wait()?;
        let out = {
            let slots = self.shared.slots.read().unwrap_or_else(|e| e.into_inner());
            let all: Vec<&Vec<T>> = slots
                .iter()
                .map(|s| {
                    s.as_ref().and_then(|b| b.downcast_ref::<Vec<T>>()).expect("every rank exchanges the same type")
                })
                .collect();
            read(&all)
        };
        self.shared.wait()?;
        Ok(out)
    }

    fn all_reduce<T: Copy + std::ops::AddAssign + Send + Sync + 'static>(&self, buf: &mut [T]) -> Result<()> {
        let lengths = self.exchange(buf.to_vec(), |all| {
            if all.iter().any(|v| v.len() != buf.len()) {
                return Err(all.iter().map(|v| v.len()).collect::<Vec<_>>());
            }
            for (i, x) in buf.iter_mut().enumerate() {
                let mut acc = all[0][i];
                for v in &all[1..] {
                    acc += v[i];
                }
                *x = acc;
            }
            Ok(())
        })?;
        lengths.map_err(|l| Error::new(format!("all-reduce: the ranks passed buffers of {l:?} values")))
    }
}

impl Collective for Threads {
    fn rank(&self) -> usize {
        self.rank
    }
    fn size(&self) -> usize {
        self.shared.size
    }
    fn all_reduce_f32(&self, buf: &mut [f32]) -> Result<()> {
        self.all_reduce(buf)
    }
    fn all_reduce_f64(&self, buf: &mut [f64]) -> Result<()> {
        self.all_reduce(buf)
    }
    fn broadcast_f32(&self, buf: &mut [f32], root: usize) -> Result<()> {
        let mine = if self.rank == root { buf.to_vec() } else { Vec::new() };
        let ok = self.exchange(mine, |all| {
            let ok = all[root].len() == buf.len();
            if ok {
                buf.copy_from_slice(all[root]);
            }
            ok
        })?;
        match ok {
            true => Ok(()),
            false => Err(Error::new(format!("broadcast: rank {} expected {} values", self.rank, buf.len()))),
        }
    }
    fn all_gather_bytes(&self, bytes: &[u8]) -> Result<Vec<Vec<u8>>> {
        self.exchange(bytes.to_vec(), |all| all.iter().map(|v| v.to_vec()).collect())
    }
    fn barrier(&self) -> Result<()> {
        self.shared.wait()
    }
    fn describe(&self) -> String {
        format!("{} simulated ranks (threads of one process)", self.shared.size)
    }
    fn abort(&self, message: &str) {
        let mut s = self.shared.state.lock().unwrap_or_else(|e| e.into_inner());
        s.failed.get_or_insert_with(|| (self.rank, message.to_string()));
        self.shared.turn.notify_all();
    }
}

/// Runs `f` once per simulated rank, each on a thread of its own, and returns the ranks'
/// results in rank order. A rank that fails (an error or a panic) aborts the others'
/// waits, so the call always returns. Not from a thread of rayon's pool: the ranks'
/// kernels need every pool thread (a GEMM ends with a broadcast to all of them).
pub fn run<R: Send>(size: usize, f: impl Fn(Arc<dyn Collective>) -> Result<R> + Sync) -> Vec<Result<R>> {
    assert!(size > 0, "simulated ranks: zero ranks");
    assert!(
        rayon::current_thread_index().is_none(),
        "simulated ranks started from a thread of rayon's pool, which their kernels need"
    );
    let shared = Arc::new(Shared {
        size,
        state: Mutex::new(State { arrived: 0, generation: 0, failed: None }),
        turn: Condvar::new(),
        slots: RwLock::new((0..size).map(|_| None).collect()),
    });
    std::thread::scope(|scope| {
        let handles: Vec<_> = (0..size)
            .map(|rank| {
                let c: Arc<dyn Collective> = Arc::new(Threads { rank, shared: shared.clone() });
                let f = &f;
                std::thread::Builder::new()
                    .name(format!("rank {rank}"))
                    .stack_size(16 << 20)
                    .spawn_scoped(scope, move || {
                        let out = match std::panic::catch_unwind(AssertUnwindSafe(|| f(c.clone()))) {
                            Ok(out) => out,
                            Err(p) => Err(Error::new(panic_message(&*p))),
                        };
                        if let Err(e) = &out {
                            c.abort(e.message());
                        }
                        out
                    })
                    .expect("a thread for a simulated rank")
            })
            .collect();
        handles.into_iter().map(|h| h.join().unwrap_or_else(|p| Err(Error::new(panic_message(&*p))))).collect()
    })
}

/// The ranks' results as one: rank 0's value, or the error that explains the failure.
/// That is the message the other ranks were woken with ("rank r failed: why") when one
/// failed alone; the common message when all failed alike (a check every rank made);
/// otherwise the first failing rank's error with its rank.
pub fn first_failure<R>(results: Vec<Result<R>>) -> Result<R> {
    let mut value = None;
    let (mut woken, mut failed): (Option<Error>, Vec<(usize, Error)>) = (None, Vec::new());
    let ranks = results.len();
    for (rank, r) in results.into_iter().enumerate() {
        match r {
            Ok(v) if rank == 0 => value = Some(v),
            Ok(_) => {}
            Err(e) if e.message().starts_with("rank ") && e.message().contains(" failed: ") => {
                woken.get_or_insert(e);
            }
            Err(e) => failed.push((rank, e)),
        }
    }
    if let Some(e) = woken {
        return Err(e);
    }
    match failed.first() {
        Some((_, e)) if failed.len() == ranks && failed.iter().all(|(_, f)| f == e) => Err(e.clone()),
        Some((rank, e)) => Err(e.clone().context(format!("rank {rank}"))),
        None => value.ok_or_else(|| Error::new("simulated ranks: rank 0 returned nothing")),
    }
}

fn panic_message(p: &(dyn Any + Send)) -> String {
    match (p.downcast_ref::<&str>(), p.downcast_ref::<String>()) {
        (Some(s), _) => s.to_string(),
        (_, Some(s)) => s.clone(),
        _ => "a panic".into(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sums_in_rank_order_and_the_same_bits_everywhere() {
        for n in 1..5 {
            let out = run(n, |c| {
                let r = c.rank() as f32;
                let mut buf = vec![1e8 * (r - 1.0), 1.0 + r, 0.1 * r];
                c.all_reduce_f32(&mut buf)?;
                Ok(buf)
            });
            let out: Vec<Vec<f32>> = out.into_iter().map(|r| r.unwrap()).collect();
            // The sum of rank order, computed here the same way.
            let mut want = [0.0f32; 3];
            for (i, w) in want.iter_mut().enumerate() {
                let vals: Vec<f32> =
                    (0..n).map(|r| [1e8 * (r as f32 - 1.0), 1.0 + r as f32, 0.1 * r as f32][i]).collect();
                *w = vals[1..].iter().fold(vals[0], |a, &b| a + b);
            }
            for o in &out {
                assert_eq!(
                    o.iter().map(|v| v.to_bits()).collect::<Vec<_>>(),
                    want.iter().map(|v| v.to_bits()).collect::<Vec<_>>()
                );
            }
        }
    }

    #[test]
    fn broadcast_gather_and_barrier() {
        let out = run(3, |c| {
            let mut buf = vec![c.rank() as f32; 4];
            c.broadcast_f32(&mut buf, 2)?;
            c.barrier()?;
            let all = c.all_gather_bytes(format!("r{}", c.rank()).as_bytes())?;
            Ok((buf, all))
        });
        for r in out {
            let (buf, all) = r.unwrap();
            assert_eq!(buf, vec![2.0; 4]);
            assert_eq!(all, vec![b"r0".to_vec(), b"r1".to_vec(), b"r2".to_vec()]);
        }
    }

    #[test]
    fn a_failing_rank_stops_the_others_with_its_name() {
        let out = run(3, |c| {
            if c.rank() == 1 {
                return Err(Error::new("cannot read frame_7.jpg"));
            }
            let mut buf = vec![0.0f32; 2];
            c.all_reduce_f32(&mut buf)?;
            c.barrier()?;
            Ok(())
        });
        let e = first_failure(out).unwrap_err();
        assert!(e.message().contains("rank 1") && e.message().contains("frame_7.jpg"), "{e}");
        let out = run(2, |c| {
            if c.rank() == 0 {
                panic!("a bug");
            }
            c.barrier()
        });
        let e = first_failure(out).unwrap_err();
        assert!(e.message().contains("rank 0") && e.message().contains("a bug"), "{e}");
    }
}
