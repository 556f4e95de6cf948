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
//! broken promise would show as results that depend on earlier steps: tests/pool.rs
//! runs training steps with every buffer taken from the pool filled with NaN first
//! (`BufferPool::poisoned`) and requires the bits of a run without a pool.

use ria_kernels::Float;
use std::collections::{HashMap, VecDeque};

/// Free buffers by length, over rounds (a training step each).
///
/// What it keeps: during a round, the last `RECENT` buffers given back (a gradient
/// given back after one node's backward is often the length the next node's input
/// needs); at the end of a round (`end_backward`, then the tape's values given back),
/// as many buffers of each length as the round's forward pass took (counted up to
/// `start_backward`), which the next round's forward takes again. Everything else goes
/// back to the allocator, which can reuse its memory for any length: kept per length,
/// a step's gradient buffers raised a ResNet50 step's peak memory by half.
pub struct BufferPool<T> {
    free: HashMap<usize, Vec<Vec<T>>>,
    /// The lengths of the buffers kept during the round, oldest first.
    recent: VecDeque<usize>,
    /// Per length: taken this round, and taken by this round's forward.
    taken: HashMap<usize, (usize, usize)>,
    ending: bool,
    poison: bool,
    /// How many of the most recently given buffers a round keeps (RECENT, or
    /// INFERENCE_RECENT for an inference tape's pool).
    keep: usize,
}

/// Buffers kept during a training round.
const RECENT: usize = 2;
/// Buffers an inference tape's pool keeps: the values of one block of layers (a
/// MobileNetV2 inverted residual block frees four — the expansion's and the depthwise
/// convolution's outputs, its input and the projection's output — and the next block of
/// its stage takes four of the same lengths), so a forward pass takes its outputs from
/// the pool instead of from the allocator, zero-filled (measured: 16 % of MobileNetV2's
/// batch-1 forward in memset with 2). An inference tape frees each value after its last
/// reader, so this is at most four buffers over what the forward holds.
const INFERENCE_RECENT: usize = 4;

impl<T: Float> Default for BufferPool<T> {
    fn default() -> Self {
        BufferPool {
            free: HashMap::new(),
            recent: VecDeque::new(),
            taken: HashMap::new(),
            ending: false,
            poison: false,
            keep: RECENT,
        }
    }
}

impl<T: Float> BufferPool<T> {
    pub fn new() -> Self {
        Self::default()
    }

    /// The pool of an inference tape (`Tape::inference`): it keeps more recent buffers.
    pub fn for_inference() -> Self {
        BufferPool { keep: INFERENCE_RECENT, ..Self::default() }
    }

    /// A pool whose buffers are filled with NaN when taken: for tests of the promise
    /// that every op taking one writes all of it.
    pub fn poisoned() -> Self {
        BufferPool { poison: true, ..Self::default() }
    }

    /// A buffer of `len` values that are unspecified (zeros when none is free): only
    /// for an output that the caller's kernel writes in full.
    pub fn take(&mut self, len: usize) -> Vec<T> {
        self.taken.entry(len).or_default().0 += 1;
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

    /// Keeps a buffer whose values are no longer needed, or drops it (see the type).
    pub fn give(&mut self, buf: Vec<T>) {
        let len = buf.len();
        let free = self.free.entry(len).or_default();
        if self.ending {
            if free.len() < self.taken.get(&len).map_or(0, |t| t.1) {
                free.push(buf);
            }
            return;
        }
        if len == 0 {
            return;
        }
        free.push(buf);
        self.recent.push_back(len);
        if self.recent.len() > self.keep {
            let oldest = self.recent.pop_front().expect("more than RECENT lengths");
            if let Some(bufs) = self.free.get_mut(&oldest) {
                bufs.remove(0);
            }
        }
    }

    /// This round's forward pass ends here: what it took, the next round's takes again.
    pub fn start_backward(&mut self) {
        for t in self.taken.values_mut() {
            t.1 = t.0;
        }
    }

    /// From here to `end_round` the pool keeps what the next round's forward will take.
    pub fn end_backward(&mut self) {
        self.free.clear();
        self.recent.clear();
        self.ending = true;
    }

    /// Ends a round and starts the counts again.
    pub fn end_round(&mut self) {
        self.free.retain(|_, bufs| !bufs.is_empty());
        self.taken.clear();
        self.ending = false;
    }

    /// Drops every free buffer (when the lengths a step needs change: the last, smaller
    /// batch of an epoch).
    pub fn clear(&mut self) {
        self.free.clear();
        self.recent.clear();
        self.taken.clear();
        self.ending = false;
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
        let mut inference = BufferPool::<f32>::for_inference();
        for len in 100..110 {
            inference.give(vec![0.0; len]);
        }
        let kept: Vec<usize> =
            (100..110).filter(|len| inference.free.get(len).is_some_and(|b| !b.is_empty())).collect();
        assert_eq!(kept, (110 - INFERENCE_RECENT..110).collect::<Vec<_>>(), "an inference pool keeps the last few");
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
        pool.start_backward();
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
}
