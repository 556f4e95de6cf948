//! The teacher-forced decoder over a whole batch: the images split into [`GROUPS`] fixed
//! groups that run side by side (one thread each when there are threads), each group
//! the kernel of `decoder/mod.rs` over its own images.
//!
//! Why groups: the recurrence is a chain of small products; sharing each step's work
//! between threads (its attention's images in parallel) made the decoder step slower
//! (docs/performance.md), while whole groups of images need no hand-over per step. The
//! grouping depends on the batch size only, never on the thread count, and the weight
//! gradients of the groups are added in group order, so neither do the bits.
//!
//! Every buffer of the whole batch is time-major, `[T, B, ·]`; a group's own are
//! `[T, B_g, ·]`.

use super::{decoder_backward, decoder_forward, DecoderActivations, DecoderGrads, DecoderOutputGrads};
use super::{DecoderParams, DecoderWeights};
use crate::{Float, Par};
use rayon::prelude::*;
use std::ops::Range;

/// The batch runs as this many groups (fewer when it has fewer images).
pub const GROUPS: usize = 2;

/// The images of each group: contiguous ranges of sizes as equal as can be.
pub fn groups(batch: usize) -> Vec<Range<usize>> {
    let g = GROUPS.min(batch).max(1);
    (0..g).map(|k| k * batch / g..(k + 1) * batch / g).collect()
}

/// One group after its forward: its images, sizes, words and activations.
#[derive(Clone, Debug)]
pub struct DecoderGroup<T> {
    pub images: Range<usize>,
    pub p: DecoderParams,
    pub words: Vec<usize>, // [T, B_g]
    pub acts: DecoderActivations<T>,
}

fn side_by_side<X: Send>(items: &mut [X], par: Par, f: impl Fn(&mut X) + Sync + Send) {
    if matches!(par, Par::Rayon(t) if t.get() > 1) {
        items.par_iter_mut().for_each(f);
    } else {
        items.iter_mut().for_each(f);
    }
}

/// The forward of every group. `words[t·B + b]` is the word fed to image b at step t.
pub fn decoder_batch_forward<T: Float>(
    regions: &[T],   // [B, S, d]
    h0: &[T],        // [B, d]
    c0: &[T],        // [B, d]
    words: &[usize], // [T, B]
    w: &DecoderWeights<&[T]>,
    p: &DecoderParams,
    par: Par,
) -> Vec<DecoderGroup<T>> {
    let (b, s, d) = (p.batch, p.regions, p.hidden);
    let mut out: Vec<DecoderGroup<T>> = groups(b)
        .into_iter()
        .map(|images| DecoderGroup {
            p: DecoderParams { batch: images.len(), ..*p },
            words: words.chunks_exact(b).flat_map(|step| step[images.clone()].iter().copied()).collect(),
            images,
            acts: DecoderActivations::default(),
        })
        .collect();
    side_by_side(&mut out, par, |g| {
        let (r, hc) = (g.images.start * s * d..g.images.end * s * d, g.images.start * d..g.images.end * d);
        decoder_forward(&mut g.acts, &regions[r], &h0[hc.clone()], &c0[hc], &g.words, w, &g.p, Par::Seq);
    });
    out
}

/// Step t's `width` values per image, in batch order: `pick` chooses a time-major
/// buffer of each group's activations, and `offset` the step within it (1 for h and c,
/// whose first rows are h_0 and c_0).
pub fn gather_step<T: Float>(
    groups: &[DecoderGroup<T>],
    t: usize,
    width: usize,
    pick: impl Fn(&DecoderActivations<T>) -> &[T],
) -> Vec<T> {
    let mut out = Vec::with_capacity(groups.iter().map(|g| g.images.len()).sum::<usize>() * width);
    for g in groups {
        let n = g.images.len() * width;
        out.extend_from_slice(&pick(&g.acts)[t * n..(t + 1) * n]);
    }
    out
}

/// The rows of `images` of a whole-batch time-major buffer `[T, B, width]`, as `[T, B_g, width]`.
fn group_rows<T: Float>(all: &[T], images: &Range<usize>, batch: usize, width: usize) -> Vec<T> {
    all.chunks_exact(batch * width)
        .flat_map(|step| step[images.start * width..images.end * width].iter().copied())
        .collect()
}

/// One group's output gradients, dense and time-major.
struct GroupGrads<T> {
    h: Vec<T>,
    c: Vec<T>,
    alpha: Vec<T>,
    context: Vec<T>,
    gate: Vec<T>,
    logits: Vec<T>,
}

/// What one group's backward writes.
struct Job<'a, T> {
    group: &'a DecoderGroup<T>,
    dout: GroupGrads<T>,
    grads: DecoderGrads<'a, T>,
}

/// The first `len` elements of `buf`, leaving the rest in it (None stays None).
fn split_rows<'a, T>(buf: &mut Option<&'a mut [T]>, len: usize) -> Option<&'a mut [T]> {
    let (head, tail) = buf.take()?.split_at_mut(len);
    *buf = Some(tail);
    Some(head)
}

/// Backward of every group (`decoder_backward`), side by side. `dout` holds the whole
/// batch's output gradients, dense and time-major. The gradients of the regions, h_0 and
/// c_0 are split by image; the weights' gradients are accumulated by the first group
/// and, for every other group, into zeroed scratch added afterwards in group order.
pub fn decoder_batch_backward<T: Float>(
    grads: DecoderGrads<'_, T>,
    dout: &DecoderOutputGrads<'_, T>,
    groups: &[DecoderGroup<T>],
    regions: &[T], // [B, S, d]
    w: &DecoderWeights<&[T]>,
    p: &DecoderParams,
    par: Par,
) {
    let (b, s, d, v) = (p.batch, p.regions, p.hidden, p.vocab);
    let DecoderGrads { regions: mut dregions, h0: mut dh0, c0: mut dc0, weights: mut weight_grads } = grads;
    let zeroed = |g: &Option<&mut [T]>| g.as_ref().map(|g| vec![T::ZERO; g.len()]);
    let mut scratch: Vec<DecoderWeights<Option<Vec<T>>>> =
        groups[1..].iter().map(|_| weight_grads.as_mut().map(|g| zeroed(g))).collect();
    {
        let first = weight_grads.as_mut().map(|g| g.as_deref_mut());
        let others = scratch.iter_mut().map(|sc| sc.as_mut().map(|g| g.as_deref_mut()));
        let mut jobs: Vec<Job<'_, T>> = groups
            .iter()
            .zip(std::iter::once(first).chain(others))
            .map(|(g, weights)| {
                let n = g.images.len();
                let rows = |all: &[T], width| group_rows(all, &g.images, b, width);
                Job {
                    group: g,
                    dout: GroupGrads {
                        h: rows(dout.h, d),
                        c: rows(dout.c, d),
                        alpha: rows(dout.alpha, s),
                        context: rows(dout.context, d),
                        gate: if p.gate { rows(dout.gate, d) } else { Vec::new() },
                        logits: rows(dout.logits, v),
                    },
                    grads: DecoderGrads {
                        regions: split_rows(&mut dregions, n * s * d),
                        h0: split_rows(&mut dh0, n * d),
                        c0: split_rows(&mut dc0, n * d),
                        weights,
                    },
                }
            })
            .collect();
        side_by_side(&mut jobs, par, |job| {
            let (g, o) = (job.group, &job.dout);
            let dout = DecoderOutputGrads {
                h: &o.h,
                c: &o.c,
                alpha: &o.alpha,
                context: &o.context,
                gate: &o.gate,
                logits: &o.logits,
            };
            let images = g.images.start * s * d..g.images.end * s * d;
            let grads = std::mem::take(&mut job.grads);
            decoder_backward(grads, &dout, &g.acts, &regions[images], &g.words, w, &g.p, Par::Seq);
        });
    }
    let mut totals = weight_grads.list();
    for group in scratch {
        for (total, part) in totals.iter_mut().zip(group.list()) {
            if let (Some(total), Some(part)) = (total, part) {
                crate::elementwise::accumulate(total, &part);
            }
        }
    }
}
