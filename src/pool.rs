//! Buffers whose values no longer matter, kept for ops whose kernels write every
//! element of their output.
//!
//! A fresh `vec![0.0; n]` costs a pass over n values: the allocator hands back memory
//! freed earlier in the step and `calloc` has to zero it (a tenth of a MobileNetV2
//! training step went there). A convolution's output or the first gradient an input
//! receives (`GradStore::Write`) is written in full by its kernel, so it can take a
//! buffer whose values are left over from an earlier use instead. The tape gives back
//! to its pool every gradient it has used and, when a training step ends, every value
//! it held; `train::Run` keeps the pool from one step to the next, so the next step's
//! activations and gradients reuse the last step's buffers of the same length.
//!
//! Which ops may take one is a per-kernel promise ("writes every element"), and a
//! broken promise would show as results that depend on earlier steps: tests/it/pool.rs
//! runs training steps with every buffer taken from the pool filled with NaN first
//! (`BufferPool::poisoned`) and requires the bits of a run without a pool.

use ria_kernels::Float;
use std::collections::{HashMap, VecDeque};

/// Free buffers by length, over rounds (a training step, or an inference tape's forward).
///
/// What a training tape's pool keeps (an inference tape's: `for_inference`): during a
/// round, the last `RECENT` buffers given back (a gradient given back after one node's
/// backward is often the length the next node's input needs); at the end of a round
/// (`end_backward`, then the tape's values given back), as many buffers of each length
/// as the round's forward pass took (counted up to `start_backward`), which the next
/// round's forward takes again. Everything else goes back to the allocator, which can
/// reuse its memory for any length: kept per length, a step's gradient buffers raised a
/// ResNet50 step's peak memory by half. When the tape frees its values during backward
/// (`Tape::backward_into_pool`), the pool keeps, besides the recent ones, up to what the
/// forward took of each length from `start_backward` on: the freed values' buffers,
/// which then serve the gradients of that length (no zero-filled allocation, no fresh
/// pages) and the next round's forward; never more than the forward's values held.
pub struct BufferPool<T> {
    free: HashMap<usize, Vec<Vec<T>>>,
    /// The lengths of the buffers kept during the round, oldest first.
    recent: VecDeque<usize>,
    /// Per length: taken this round, and taken by this round's forward.
    taken: HashMap<usize, (usize, usize)>,
    ending: bool,
    /// While the tape frees its values during backward (`start_backward(Some(..))`).
    releasing: Option<Releasing>,
    poison: bool,
    /// An inference tape's pool: kept by `in_use` instead of by recency.
    inference: bool,
    /// Inference only, per length: the buffers taken and not given back this round
    /// (negative when the tape gives back buffers it did not take from the pool: its
    /// inputs), and the most ever taken at once.
    in_use: HashMap<usize, (isize, usize)>,
}

/// Buffers kept during a training round.
const RECENT: usize = 2;

/// A backward during which the tape frees its values, per length: how many buffers the
/// pool and the tape may hold together (what the tape held when backward started, at
/// most what the forward took from the pool), and how many the tape still holds.
struct Releasing {
    bound: HashMap<usize, usize>,
    held: HashMap<usize, usize>,
}

impl<T: Float> Default for BufferPool<T> {
    fn default() -> Self {
        BufferPool {
            free: HashMap::new(),
            recent: VecDeque::new(),
            taken: HashMap::new(),
            ending: false,
            releasing: None,
            poison: false,
            inference: false,
            in_use: HashMap::new(),
        }
    }
}

impl<T: Float> BufferPool<T> {
    pub fn new() -> Self {
        Self::default()
    }

    /// The pool of an inference tape (`Tape::inference`). An inference tape frees each
    /// value after its last reader, so what a forward pass needs is known by length: the
    /// most buffers of that length in use at once. This pool keeps a freed buffer while
    /// the buffers of its length, free and in use, are no more than that (measured over
    /// this and earlier rounds). Memory: at most Σ over lengths of that peak times the
    /// length, the forward's working set counted per length. Kept from one forward to
    /// the next (`Tape::set_pool`, `Tape::into_pool`), it serves every output of the
    /// next forward of the same shapes: before, each forward's outputs came from the
    /// allocator, zero-filled (8 % of MobileNetV2's batch-1 forward in memset; with a
    /// window of recent buffers instead, 16 %). A round drops the lengths it did not
    /// take (the last, smaller batch of a loop leaves none behind).
    pub fn for_inference() -> Self {
        BufferPool { inference: true, ..Self::default() }
    }

    /// Moves the pool out, leaving an empty one of the same kind (what a loop hands to
    /// its next tape; `into_pool` gives it back).
    pub fn hand_over(&mut self) -> Self {
        let empty = if self.inference { Self::for_inference() } else { Self::new() };
        std::mem::replace(self, BufferPool { poison: self.poison, ..empty })
    }

    pub fn is_inference(&self) -> bool {
        self.inference
    }

    /// A pool whose buffers are filled with NaN when taken: for tests of the promise
    /// that every op taking one writes all of it.
    pub fn poisoned() -> Self {
        BufferPool { poison: true, ..Self::default() }
    }

    /// This pool, with its buffers filled with NaN when taken (as `poisoned`).
    pub fn with_poison(self) -> Self {
        BufferPool { poison: true, ..self }
    }

    /// A buffer of `len` values that are unspecified (zeros when none is free): only
    /// for an output that the caller's kernel writes in full.
    pub fn take(&mut self, len: usize) -> Vec<T> {
        self.taken.entry(len).or_default().0 += 1;
        if self.inference {
            let (now, peak) = self.in_use.entry(len).or_default();
            *now += 1;
            *peak = (*peak).max(*now as usize);
        }
        let Some(mut buf) = self.free.get_mut(&len).and_then(Vec::pop) else {
            return vec![T::ZERO; len];
        };
        if let Some(i) = self.recent.iter().rposition(|&l| l == len) {
            self.recent.remove(i);
        }
        if self.poison {
            buf.fill(T::from_f64(f64::NAN));
        }
        buf
    }

    /// A buffer of `len` zeros: a free one filled with zeros, or (none free) a new one
    /// from the allocator, zeroed there.
    pub fn take_zeroed(&mut self, len: usize) -> Vec<T> {
        let reused = self.free.get(&len).is_some_and(|b| !b.is_empty());
        let mut buf = self.take(len);
        if reused {
            buf.fill(T::ZERO);
        }
        buf
    }

    /// Keeps a buffer whose values are no longer needed, or drops it (see the type).
    pub fn give(&mut self, buf: Vec<T>) {
        let len = buf.len();
        let free = self.free.entry(len).or_default();
        if self.inference {
            let (now, peak) = self.in_use.entry(len).or_default();
            *now -= 1;
            if len > 0 && free.len() + ((*now).max(0) as usize) < *peak {
                free.push(buf);
            }
            return;
        }
        if self.ending {
            if free.len() < self.taken.get(&len).map_or(0, |t| t.1) {
                free.push(buf);
            }
            return;
        }
        if len == 0 {
            return;
        }
        let forward = self.forward_kept(len);
        let free = self.free.entry(len).or_default();
        if free.len() < forward {
            free.push(buf);
            return;
        }
        free.push(buf);
        self.recent.push_back(len);
        if self.recent.len() > RECENT {
            let oldest = self.recent.pop_front().expect("more than RECENT lengths");
            // Beyond what the forward took (while releasing) and the recent ones, one
            // buffer of that length goes (they are interchangeable).
            let keep = self.forward_kept(oldest) + self.recent.iter().filter(|&&l| l == oldest).count();
            if let Some(bufs) = self.free.get_mut(&oldest).filter(|b| b.len() > keep) {
                bufs.remove(0);
            }
        }
    }

    /// Buffers of `len` this round's forward took (0 before `start_backward`).
    fn forward_took(&self, len: usize) -> usize {
        self.taken.get(&len).map_or(0, |t| t.1)
    }

    /// Buffers of `len` kept beyond the recent ones: while the tape frees its values
    /// during backward, its bound less what the tape still holds; otherwise none.
    fn forward_kept(&self, len: usize) -> usize {
        match &self.releasing {
            Some(r) => r.bound.get(&len).copied().unwrap_or(0).saturating_sub(r.held.get(&len).copied().unwrap_or(0)),
            None => 0,
        }
    }

    /// A value the tape freed during backward (`start_backward(Some(..))`): one fewer of
    /// its length held, then `give`.
    pub fn give_value(&mut self, buf: Vec<T>) {
        if let Some(n) = self.releasing.as_mut().and_then(|r| r.held.get_mut(&buf.len())) {
            *n = n.saturating_sub(1);
        }
        self.give(buf);
    }

    /// This round's forward pass ends here: what it took, the next round's takes again.
    /// `held`: the tape gives its values back during the backward (`give_value`), each
    /// once no remaining op reads it (`Tape::backward_into_pool`), and holds this many of
    /// each length now. The pool then keeps, of each length, as many as the tape has
    /// freed, up to what the forward took: later gradients of that length and the next
    /// round's forward find buffers, and the pool and the tape together never hold
    /// more of a length than the tape held at the forward's end.
    pub fn start_backward(&mut self, held: Option<HashMap<usize, usize>>) {
        for t in self.taken.values_mut() {
            t.1 = t.0;
        }
        self.releasing = held.map(|held| {
            let bound = held.iter().map(|(&len, &h)| (len, h.min(self.forward_took(len)))).collect();
            Releasing { bound, held }
        });
    }

    /// From here to `end_round` the pool keeps what the next round's forward will take.
    pub fn end_backward(&mut self) {
        if self.inference {
            return; // no backward: what is free is what the next forward takes
        }
        if let Some(r) = self.releasing.take() {
            for (len, bufs) in self.free.iter_mut() {
                bufs.truncate(r.bound.get(len).copied().unwrap_or(0));
            }
        } else {
            self.free.clear();
        }
        self.recent.clear();
        self.ending = true;
    }

    /// Ends a round and starts the counts again.
    pub fn end_round(&mut self) {
        if self.inference {
            let taken = &self.taken;
            self.free.retain(|len, _| taken.contains_key(len));
            self.in_use.retain(|len, _| taken.contains_key(len));
            self.in_use.values_mut().for_each(|(now, _)| *now = 0);
        }
        self.free.retain(|_, bufs| !bufs.is_empty());
        self.taken.clear();
        self.ending = false;
    }

    /// Drops every free buffer (when the lengths a step needs change: the last, smaller
    /// batch of an epoch).
    pub fn clear(&mut self) {
        self.in_use.clear();
        self.free.clear();
        self.recent.clear();
        self.taken.clear();
        self.ending = false;
        self.releasing = None;
    }

    /// Bytes held in free buffers.
    pub fn held_bytes(&self) -> usize {
        self.free.iter().map(|(len, bufs)| len * bufs.len() * std::mem::size_of::<T>()).sum()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn buffers_come_back_by_length() {
        let mut pool = BufferPool::<f32>::new();
        let a = pool.take(10);
        assert_eq!(a, vec![0.0; 10]);
        let ptr = a.as_ptr();
        pool.give(a);
        assert_eq!(pool.held_bytes(), 40);
        assert!(pool.take(11).len() == 11, "another length is a new buffer");
        let b = pool.take(10);
        assert_eq!(b.as_ptr(), ptr, "the same length reuses the buffer");
        for len in 100..100 + RECENT {
            pool.give(vec![0.0; len]);
        }
        pool.give(b);
        assert!(pool.free.values().map(Vec::len).sum::<usize>() == RECENT, "only the last RECENT are kept");
        let mut poisoned = BufferPool::<f64>::poisoned();
        poisoned.give(vec![1.0; 3]);
        assert!(poisoned.take(3).iter().all(|v| v.is_nan()));
    }

    /// A round: the forward takes one buffer of 10, the backward two of 20; the next
    /// round keeps the forward's one.
    #[test]
    fn a_round_keeps_what_its_forward_took() {
        let mut pool = BufferPool::<f32>::new();
        let a = pool.take(10);
        pool.start_backward(None);
        let (b, c) = (pool.take(20), pool.take(20));
        pool.give(b);
        pool.give(c);
        assert_eq!(pool.held_bytes(), 160);
        pool.end_backward();
        pool.give(a);
        pool.give(vec![0.0; 10]);
        pool.give(vec![0.0; 20]);
        pool.end_round();
        assert_eq!(pool.held_bytes(), 40);
    }

    /// While the tape frees its values during backward, the pool keeps of each length up
    /// to what the forward took less what the tape still holds, the rest by recency; the
    /// round's end keeps the forward's set.
    #[test]
    fn a_releasing_round_keeps_the_forward_set() {
        let mut pool = BufferPool::<f32>::new();
        let (a, b, c) = (pool.take(10), pool.take(10), pool.take(10));
        pool.start_backward(Some(HashMap::from([(10, 3)])));
        pool.give_value(a); // the tape holds 2 of 3: room for 1
        pool.give(vec![0.0; 10]); // a gradient: the forward's set is full, kept as recent
        assert_eq!(pool.held_bytes(), 80);
        pool.give(vec![0.0; 20]);
        pool.give(vec![0.0; 20]); // the recent 10 goes, the freed value stays
        assert_eq!(pool.held_bytes(), (10 + 2 * 20) * 4);
        pool.give_value(b);
        pool.give_value(c);
        assert_eq!(pool.held_bytes(), (3 * 10 + 2 * 20) * 4);
        pool.end_backward();
        assert_eq!(pool.held_bytes(), 3 * 10 * 4, "what the forward took, no more");
        pool.end_round();
        assert_eq!(pool.held_bytes(), 3 * 10 * 4);
    }

    /// An inference pool keeps, per length, as many buffers as were in use at once, and
    /// from one round to the next only the lengths the round took.
    #[test]
    fn an_inference_pool_keeps_the_peak_in_use() {
        let mut pool = BufferPool::<f32>::for_inference();
        let (a, b, c) = (pool.take(10), pool.take(10), pool.take(20));
        pool.give(a);
        pool.give(c);
        let d = pool.take(10);
        pool.give(b);
        pool.give(d);
        pool.give(vec![0.0; 30]);
        assert_eq!(pool.held_bytes(), (2 * 10 + 20) * 4, "two of 10 (its peak), one of 20, none of 30");
        pool.give(vec![0.0; 10]);
        assert_eq!(pool.held_bytes(), (2 * 10 + 20) * 4, "never more than the peak");
        pool.end_round();
        let taken: Vec<Vec<f32>> = (0..3).map(|_| pool.take(10)).collect();
        assert!(taken[0].as_ptr() != taken[1].as_ptr() && pool.held_bytes() == 20 * 4, "the next round takes them");
        taken.into_iter().for_each(|b| pool.give(b));
        assert_eq!(pool.held_bytes(), (3 * 10 + 20) * 4, "its peak is three now");
        pool.end_round();
        assert_eq!(pool.held_bytes(), 3 * 10 * 4, "a round that took no 20 drops it");
    }
}
