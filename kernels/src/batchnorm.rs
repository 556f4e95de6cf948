//! Batch normalization over the channels of NCHW, PyTorch's `nn.BatchNorm2d`.
//!
//! Per channel c, over the M = N·H·W values of that channel:
//!   mean = Σ x / M,   var = Σ (x − mean)² / M   (biased: used to normalize)
//!   invstd = 1 / √(var + eps),   x̂ = (x − mean) · invstd,   y = γ x̂ + β
//! Training mode normalizes with the batch statistics and moves the running ones:
//!   running_mean ← (1 − momentum) running_mean + momentum · mean
//!   running_var  ← (1 − momentum) running_var  + momentum · var · M / (M − 1)   (unbiased)
//! Eval mode normalizes with the running statistics.
//!
//! The pairs: training forward and backward (each with the ReLU or ReLU6 that follows
//! fused in, or `Activation::Identity`), eval forward and backward, and inference's
//! batch norm and activation in place. [`parts`] holds the pieces of the training pass
//! that synchronized batch norm runs with its cross-rank sums between them.

use crate::activation::{relu, relu6, Activation};
use crate::simd::{self, simd_dispatch};
use crate::{Float, GradStore};
use rayon::prelude::*;

#[derive(Clone, Copy, Debug, PartialEq)]
pub struct BatchNormParams {
    pub batch: usize,
    pub channels: usize,
    /// H · W
    pub spatial: usize,
    pub eps: f64,
    pub momentum: f64,
}

impl BatchNormParams {
    pub fn new(batch: usize, channels: usize, spatial: usize) -> Self {
        BatchNormParams { batch, channels, spatial, eps: 1e-5, momentum: 0.1 }
    }
    pub(crate) fn len(&self) -> usize {
        self.batch * self.channels * self.spatial
    }
    /// Values per channel.
    fn count(&self) -> usize {
        self.batch * self.spatial
    }
    /// The values of channel c in sample n.
    fn plane<'a, T>(&self, x: &'a [T], n: usize, c: usize) -> &'a [T] {
        &x[(n * self.channels + c) * self.spatial..][..self.spatial]
    }
    /// The planes of `x` ([N, C, H, W]) by channel: entry c holds channel c's N planes,
    /// in sample order.
    fn planes_by_channel<'a, T>(&self, x: &'a mut [T]) -> Vec<Vec<&'a mut [T]>> {
        let mut planes: Vec<Vec<&mut [T]>> = (0..self.channels).map(|_| Vec::with_capacity(self.batch)).collect();
        for (plane, chunk) in x.chunks_mut(self.spatial.max(1)).enumerate() {
            planes[plane % self.channels].push(chunk);
        }
        planes
    }
}

/// Training forward. Writes y and the saved statistics, and updates the running ones.
/// With `act` ReLU or ReLU6, y = act(γ x̂ + β) in the same pass: the bits of batch norm
/// and then the activation's kernel (the same products, sums and comparisons) with a
/// pass over memory fewer. Its backward ([`batchnorm2d_train_backward`] with the same
/// `act`) recomputes act's input from x, so reads no y.
pub fn batchnorm2d_train_forward<T: Float>(
    y: &mut [T],            // [N, C, H, W]
    saved_mean: &mut [T],   // [C]
    saved_invstd: &mut [T], // [C]
    running_mean: &mut [T], // [C]
    running_var: &mut [T],  // [C]
    x: &[T],                // [N, C, H, W]
    gamma: &[T],            // [C]
    beta: &[T],             // [C]
    act: Activation,
    p: &BatchNormParams,
) {
    assert_fused(act);
    assert_eq!(x.len(), p.len(), "batchnorm: x is not [N, C, H, W]");
    assert_eq!(y.len(), p.len(), "batchnorm: y is not [N, C, H, W]");
    assert!(p.count() > 1, "batchnorm: training needs more than one value per channel");
    let m = T::from_usize(p.count());
    let (eps, mom, unbias) = (T::from_f64(p.eps), T::from_f64(p.momentum), m / (m - T::ONE));
    // One channel at a time: its statistics, then its y, while its N planes of x are in
    // cache (the three passes of `parts`, with their bits, in one visit).
    let planes = p.planes_by_channel(y);
    let saved = saved_mean.par_iter_mut().zip(saved_invstd.par_iter_mut());
    let running = running_mean.par_iter_mut().zip(running_var.par_iter_mut());
    planes.into_par_iter().zip(saved.zip(running)).enumerate().for_each(|(c, (ys, ((sm, si), (rm, rv))))| {
        let mean = (0..p.batch).fold(T::ZERO, |s, n| s + simd::sum(p.plane(x, n, c))) / m;
        let var = (0..p.batch).fold(T::ZERO, |s, n| s + simd::sum_sq_dev(p.plane(x, n, c), mean)) / m;
        keep_stats((mean, var), (sm, si), (rm, rv), (eps, mom, unbias));
        let (scale, shift) = scale_shift(mean, *si, gamma[c], beta[c]);
        for (n, y) in ys.into_iter().enumerate() {
            scale_shift_act_into(y, p.plane(x, n, c), scale, shift, act);
        }
    });
}

/// Training backward. With x̂ = (x − mean)·invstd and the batch statistics depending on x:
///   dβ += Σ dy            dγ += Σ dy·x̂
///   dx += γ·invstd / M · (M·dy − Σ dy − x̂ · Σ dy·x̂)
/// (term 1 is the direct path, term 2 flows through the mean, term 3 through the variance).
/// With `act` ReLU or ReLU6 (the forward's), dy is the gradient of act's output, gated
/// to what reaches the batch norm's output (the gate recomputed from x, γ and β: no y
/// read, no buffer for it): the bits of relu_backward or relu6_backward and then batch
/// norm's backward.
pub fn batchnorm2d_train_backward<T: Float>(
    dx: Option<&mut [T]>, // [N, C, H, W]
    dx_store: GradStore,
    dgamma: Option<&mut [T]>, // [C]
    dbeta: Option<&mut [T]>,  // [C]
    dy: &[T],                 // [N, C, H, W], the gradient of act's output
    x: &[T],                  // [N, C, H, W]
    saved_mean: &[T],         // [C]
    saved_invstd: &[T],       // [C]
    gamma: &[T],              // [C]
    beta: &[T],               // [C]
    act: Activation,
    p: &BatchNormParams,
) {
    let gate = (act != Activation::Identity).then_some((act, gamma, beta));
    let Some(dx) = dx else {
        let sums = gated_grad_sums(dy, x, saved_mean, saved_invstd, gate, p);
        return parts::accumulate_affine(dgamma, dbeta, &sums);
    };
    // One channel at a time, its sums and then its dx, so that the second pass reads
    // the channel's x and dy from cache (N planes of each: 250 KB at 56×56, batch 10),
    // not from memory. The same sums and the same dx as the two passes of `parts`.
    let planes = p.planes_by_channel(dx);
    let sums: Vec<(T, T)> = planes
        .into_par_iter()
        .enumerate()
        .map(|(c, dx)| {
            let sums = channel_grad_sums(dy, x, saved_mean, saved_invstd, gate, p, c);
            for (n, dx) in dx.into_iter().enumerate() {
                let saved = (saved_mean, saved_invstd);
                plane_input_grad(dx, dx_store, dy, x, saved, gamma, sums, p.count(), gate, p, (n, c));
            }
            sums
        })
        .collect();
    parts::accumulate_affine(dgamma, dbeta, &sums);
}

/// Eval forward: y = γ (x − running_mean) / √(running_var + eps) + β.
pub fn batchnorm2d_eval_forward<T: Float>(
    y: &mut [T],        // [N, C, H, W]
    x: &[T],            // [N, C, H, W]
    running_mean: &[T], // [C]
    running_var: &[T],  // [C]
    gamma: &[T],        // [C]
    beta: &[T],         // [C]
    p: &BatchNormParams,
) {
    assert_eq!(x.len(), p.len(), "batchnorm: x is not [N, C, H, W]");
    let invstd = eval_invstd(running_var, p);
    normalize(y, x, running_mean, &invstd, (gamma, beta), Activation::Identity, p);
}

/// Eval backward: the statistics are constants, so
///   dx += dy · γ · invstd,   dγ += Σ dy·x̂,   dβ += Σ dy.
pub fn batchnorm2d_eval_backward<T: Float>(
    dx: Option<&mut [T]>,     // [N, C, H, W]
    dgamma: Option<&mut [T]>, // [C]
    dbeta: Option<&mut [T]>,  // [C]
    dy: &[T],                 // [N, C, H, W]
    x: &[T],                  // [N, C, H, W]
    running_mean: &[T],       // [C]
    running_var: &[T],        // [C]
    gamma: &[T],              // [C]
    p: &BatchNormParams,
) {
    let invstd = eval_invstd(running_var, p);
    if dgamma.is_some() || dbeta.is_some() {
        let sums = parts::grad_sums(dy, x, running_mean, &invstd, p);
        parts::accumulate_affine(dgamma, dbeta, &sums);
    }
    if let Some(dx) = dx {
        dx.par_chunks_mut(p.spatial.max(1)).enumerate().for_each(|(plane, dx)| {
            let (n, c) = (plane / p.channels, plane % p.channels);
            let k = gamma[c] * invstd[c];
            for (g, &d) in dx.iter_mut().zip(p.plane(dy, n, c)) {
                *g += k * d;
            }
        });
    }
}

/// Inference batchnorm and its activation in one pass, in place over a convolution's
/// output: y = act(y · s + t), s = γ / √(running_var + eps), t = β − running_mean · s.
/// Computes exactly what `batchnorm2d_eval_forward` followed by `relu_forward` or
/// `relu6_forward` computes (the same products and sums in the same order), without
/// the second buffer and the second pass over memory.
pub fn batchnorm2d_eval_act_inplace<T: Float>(
    y: &mut [T],        // [N, C, H, W], in: x, out: act(bn(x))
    running_mean: &[T], // [C]
    running_var: &[T],  // [C]
    gamma: &[T],        // [C]
    beta: &[T],         // [C]
    act: Activation,
    p: &BatchNormParams,
) {
    assert_fused(act);
    assert_eq!(y.len(), p.len(), "batchnorm: y is not [N, C, H, W]");
    let (scale, shift) = eval_scale_shift(running_mean, running_var, gamma, beta, p.eps);
    y.par_chunks_mut(p.spatial.max(1)).enumerate().for_each(|(plane, y)| {
        let c = plane % p.channels;
        scale_shift_act(y, scale[c], shift[c], act);
    });
}

/// Inference batch norm as y = x · scale + shift per channel: scale = γ / √(var + ε),
/// shift = β − mean · scale. The one place both `batchnorm2d_eval_act_inplace` and a
/// convolution's epilogue (conv/epilogue.rs) take them from, so both give the same bits.
pub fn eval_scale_shift<T: Float>(
    running_mean: &[T],
    running_var: &[T],
    gamma: &[T],
    beta: &[T],
    eps: f64,
) -> (Vec<T>, Vec<T>) {
    let eps = T::from_f64(eps);
    let scale: Vec<T> = gamma.iter().zip(running_var).map(|(&g, &v)| g * (T::ONE / (v + eps).sqrt())).collect();
    let shift = beta.iter().zip(running_mean).zip(&scale).map(|((&b, &m), &s)| b - m * s).collect();
    (scale, shift)
}

/// The reference training forward: the definition in one sequential pass per channel,
/// variance from E[x²] − E[x]² accumulated in f64 (a different route to the same numbers).
pub fn batchnorm2d_train_naive<T: Float>(
    y: &mut [T],
    running_mean: &mut [T],
    running_var: &mut [T],
    x: &[T],
    gamma: &[T],
    beta: &[T],
    p: &BatchNormParams,
) {
    let m = p.count() as f64;
    for c in 0..p.channels {
        let (mut s, mut s2) = (0.0f64, 0.0f64);
        for n in 0..p.batch {
            for &v in p.plane(x, n, c) {
                s += v.to_f64();
                s2 += v.to_f64() * v.to_f64();
            }
        }
        let mean = s / m;
        let var = (s2 / m - mean * mean).max(0.0);
        let invstd = 1.0 / (var + p.eps).sqrt();
        for n in 0..p.batch {
            for hw in 0..p.spatial {
                let i = (n * p.channels + c) * p.spatial + hw;
                let xhat = (x[i].to_f64() - mean) * invstd;
                y[i] = T::from_f64(gamma[c].to_f64() * xhat + beta[c].to_f64());
            }
        }
        let mom = p.momentum;
        running_mean[c] = T::from_f64((1.0 - mom) * running_mean[c].to_f64() + mom * mean);
        running_var[c] = T::from_f64((1.0 - mom) * running_var[c].to_f64() + mom * var * m / (m - 1.0));
    }
}

/// The training pass in pieces, for synchronized batch norm (src/dist/batchnorm.rs),
/// which sums the per-channel statistics and gradient sums over the ranks between them:
/// forward is `channel_sums`, `channel_sq_dev` about the mean, then `train_apply`;
/// backward `grad_sums`, `accumulate_affine` with this rank's sums, `input_grad` with all
/// ranks'. Each is the piece `batchnorm2d_train_forward` and `_backward` run.
pub mod parts {
    use super::*;

    /// Per channel Σ x over the batch: each plane's sum in the fixed lane order of
    /// simd::sum, the planes in order; channels in parallel.
    pub fn channel_sums<T: Float>(x: &[T], p: &BatchNormParams) -> Vec<T> {
        (0..p.channels)
            .into_par_iter()
            .map(|c| (0..p.batch).fold(T::ZERO, |s, n| s + simd::sum(p.plane(x, n, c))))
            .collect()
    }

    /// Per channel Σ (x − mean)², in the same order as `channel_sums`.
    pub fn channel_sq_dev<T: Float>(x: &[T], mean: &[T], p: &BatchNormParams) -> Vec<T> {
        (0..p.channels)
            .into_par_iter()
            .map(|c| (0..p.batch).fold(T::ZERO, |s, n| s + simd::sum_sq_dev(p.plane(x, n, c), mean[c])))
            .collect()
    }

    /// A batch's statistics per channel over `count` values (this batch's, or, with
    /// batch norm synchronized across ranks, all ranks' batches').
    pub struct BatchStats<'a, T> {
        pub mean: &'a [T],
        /// Biased: Σ (x − mean)² / count.
        pub var: &'a [T],
        pub count: usize,
    }

    /// The rest of the training forward once the statistics are known: the saved ones, the
    /// running ones moved (unbiased variance over `stats.count`), y written.
    pub fn train_apply<T: Float>(
        y: &mut [T],            // [N, C, H, W]
        saved_mean: &mut [T],   // [C]
        saved_invstd: &mut [T], // [C]
        running_mean: &mut [T], // [C]
        running_var: &mut [T],  // [C]
        x: &[T],                // [N, C, H, W]
        gamma: &[T],            // [C]
        beta: &[T],             // [C]
        stats: &BatchStats<'_, T>,
        p: &BatchNormParams,
    ) {
        let (saved, running) = ((saved_mean, saved_invstd), (running_mean, running_var));
        train_apply_act(y, saved, running, x, (gamma, beta), stats, Activation::Identity, p);
    }

    /// Σ dy and Σ dy·x̂ per channel.
    pub fn grad_sums<T: Float>(dy: &[T], x: &[T], mean: &[T], invstd: &[T], p: &BatchNormParams) -> Vec<(T, T)> {
        gated_grad_sums(dy, x, mean, invstd, None, p)
    }

    /// The training backward's dx from the gradient sums over `count` values (this batch's,
    /// or all ranks' with synchronized batch norm, whose sums are then all ranks' too).
    pub fn input_grad<T: Float>(
        dx: &mut [T], // [N, C, H, W]
        store: GradStore,
        dy: &[T],           // [N, C, H, W]
        x: &[T],            // [N, C, H, W]
        saved_mean: &[T],   // [C]
        saved_invstd: &[T], // [C]
        gamma: &[T],        // [C]
        sums: &[(T, T)],    // [C] of (Σ dy, Σ dy·x̂)
        count: usize,
        p: &BatchNormParams,
    ) {
        gated_input_grad(dx, store, dy, x, (saved_mean, saved_invstd), gamma, sums, count, None, p);
    }

    /// dγ += Σ dy·x̂, dβ += Σ dy.
    pub fn accumulate_affine<T: Float>(dgamma: Option<&mut [T]>, dbeta: Option<&mut [T]>, sums: &[(T, T)]) {
        if let Some(dg) = dgamma {
            for (g, &(_, s)) in dg.iter_mut().zip(sums) {
                *g += s;
            }
        }
        if let Some(db) = dbeta {
            for (g, &(s, _)) in db.iter_mut().zip(sums) {
                *g += s;
            }
        }
    }
}

simd_dispatch!(pub(crate) fn scale_shift_act<T>(y: &mut [T], scale: T, shift: T, act: Activation) => scale_shift_act_body);

simd_dispatch!(fn scale_shift_act_into<T>(y: &mut [T], x: &[T], scale: T, shift: T, act: Activation) => scale_shift_act_into_body);

/// y = act(x · scale + shift) from x into y, with act's own function (activation.rs), so
/// the comparisons are exactly relu_forward's and relu6_forward's. The match outside the
/// loop, so each loop vectorizes.
#[inline(always)]
fn scale_shift_act_into_body<T: Float>(y: &mut [T], x: &[T], scale: T, shift: T, act: Activation) {
    let pairs = y.iter_mut().zip(x);
    match act {
        Activation::Identity => pairs.for_each(|(o, &v)| *o = v * scale + shift),
        Activation::Relu => pairs.for_each(|(o, &v)| *o = relu(v * scale + shift)),
        Activation::Relu6 => pairs.for_each(|(o, &v)| *o = relu6(v * scale + shift)),
        Activation::Sigmoid | Activation::Tanh => unreachable!("assert_fused"),
    }
}

/// `scale_shift_act_into_body` in place.
#[inline(always)]
fn scale_shift_act_body<T: Float>(y: &mut [T], scale: T, shift: T, act: Activation) {
    match act {
        Activation::Identity => y.iter_mut().for_each(|o| *o = *o * scale + shift),
        Activation::Relu => y.iter_mut().for_each(|o| *o = relu(*o * scale + shift)),
        Activation::Relu6 => y.iter_mut().for_each(|o| *o = relu6(*o * scale + shift)),
        Activation::Sigmoid | Activation::Tanh => unreachable!("assert_fused"),
    }
}

/// Batch norm fuses ReLU and ReLU6 (or nothing) into its passes, no other activation.
fn assert_fused(act: Activation) {
    assert!(
        matches!(act, Activation::Identity | Activation::Relu | Activation::Relu6),
        "batch norm fuses ReLU and ReLU6, not {act:?}"
    );
}

/// `parts::train_apply` with `act` applied as y is written.
fn train_apply_act<T: Float>(
    y: &mut [T],
    (saved_mean, saved_invstd): (&mut [T], &mut [T]),
    (running_mean, running_var): (&mut [T], &mut [T]),
    x: &[T],
    (gamma, beta): (&[T], &[T]),
    stats: &parts::BatchStats<'_, T>,
    act: Activation,
    p: &BatchNormParams,
) {
    assert!(stats.count > 1, "batchnorm: training needs more than one value per channel");
    let eps = T::from_f64(p.eps);
    let mom = T::from_f64(p.momentum);
    let m = T::from_usize(stats.count);
    let unbias = m / (m - T::ONE);
    for c in 0..p.channels {
        let (mean, var) = (stats.mean[c], stats.var[c]);
        let (sm, si) = (&mut saved_mean[c], &mut saved_invstd[c]);
        keep_stats((mean, var), (sm, si), (&mut running_mean[c], &mut running_var[c]), (eps, mom, unbias));
    }
    normalize(y, x, saved_mean, saved_invstd, (gamma, beta), act, p);
}

/// A channel's batch statistics kept: the saved mean and 1 / √(var + eps), and the
/// running ones moved by `mom` (the variance unbiased by `unbias`).
#[inline(always)]
fn keep_stats<T: Float>(
    (mean, var): (T, T),
    (saved_mean, saved_invstd): (&mut T, &mut T),
    (running_mean, running_var): (&mut T, &mut T),
    (eps, mom, unbias): (T, T, T),
) {
    (*saved_mean, *saved_invstd) = (mean, T::ONE / (var + eps).sqrt());
    *running_mean = (T::ONE - mom) * *running_mean + mom * mean;
    *running_var = (T::ONE - mom) * *running_var + mom * var * unbias;
}

/// 1 / √(running_var + eps), per channel.
fn eval_invstd<T: Float>(running_var: &[T], p: &BatchNormParams) -> Vec<T> {
    let eps = T::from_f64(p.eps);
    running_var.iter().map(|&v| T::ONE / (v + eps).sqrt()).collect()
}

/// y = act(γ (x − mean) · invstd + β), planes in parallel, as x · scale + shift.
fn normalize<T: Float>(
    y: &mut [T],
    x: &[T],
    mean: &[T],
    invstd: &[T],
    (gamma, beta): (&[T], &[T]),
    act: Activation,
    p: &BatchNormParams,
) {
    y.par_chunks_mut(p.spatial.max(1)).zip(x.par_chunks(p.spatial.max(1))).enumerate().for_each(|(plane, (y, x))| {
        let c = plane % p.channels;
        let (scale, shift) = scale_shift(mean[c], invstd[c], gamma[c], beta[c]);
        scale_shift_act_into(y, x, scale, shift, act);
    });
}

/// The affine map of a channel's normalization: γ (x − mean) · invstd + β computed as
/// x · scale + shift (forward and the fused backward's gate compute it alike).
#[inline(always)]
fn scale_shift<T: Float>(mean: T, invstd: T, gamma: T, beta: T) -> (T, T) {
    let scale = gamma * invstd;
    (scale, beta - mean * scale)
}

/// What reaches a batch norm's output through the ReLU or ReLU6 after it, from x alone
/// (act's input u = x · scale + shift recomputed as forward computed it): d where act
/// passes it, else 0. ReLU passes u > 0, ReLU6 0 < u < 6: the comparisons relu_backward
/// and relu6_backward make on act's output, which hold exactly where these do. Both as
/// `u > 0 && !(u >= upper)`, upper 6 or NaN (no bound: every comparison with NaN is
/// false), one branch-free select per value that vectorizes, where a match on the kind
/// per value does not (docs/performance.md).
#[derive(Clone, Copy)]
struct Gate<T> {
    scale: T,
    shift: T,
    upper: T,
}

impl<T: Float> Gate<T> {
    fn new(act: Activation, c: usize, mean: &[T], invstd: &[T], gamma: &[T], beta: &[T]) -> Self {
        let (scale, shift) = scale_shift(mean[c], invstd[c], gamma[c], beta[c]);
        let upper = match act {
            Activation::Relu6 => T::from_f64(6.0),
            Activation::Relu => T::from_f64(f64::NAN),
            Activation::Identity | Activation::Sigmoid | Activation::Tanh => {
                unreachable!("no gate for Identity (grad_sums takes None)")
            }
        };
        Gate { scale, shift, upper }
    }
    #[inline(always)]
    #[allow(clippy::neg_cmp_op_on_partial_ord)] // !(u >= NaN) holds for every u: see above
    fn apply(self, d: T, x: T) -> T {
        let u = x * self.scale + self.shift;
        if u > T::ZERO && !(u >= self.upper) {
            d
        } else {
            T::ZERO
        }
    }
}

/// `parts::grad_sums` of dy, or (`gate`: the activation after the batch norm, with
/// γ and β) of the gradient that reaches the batch norm's output through it.
fn gated_grad_sums<T: Float>(
    dy: &[T],
    x: &[T],
    mean: &[T],
    invstd: &[T],
    gate: Option<(Activation, &[T], &[T])>,
    p: &BatchNormParams,
) -> Vec<(T, T)> {
    (0..p.channels).into_par_iter().map(|c| channel_grad_sums(dy, x, mean, invstd, gate, p, c)).collect()
}

/// Channel c's (Σ dy, Σ dy·x̂) of [`gated_grad_sums`].
fn channel_grad_sums<T: Float>(
    dy: &[T],
    x: &[T],
    mean: &[T],
    invstd: &[T],
    gate: Option<(Activation, &[T], &[T])>,
    p: &BatchNormParams,
    c: usize,
) -> (T, T) {
    // Σ dy·x̂ = invstd · Σ dy·(x − mean), each plane in simd's fixed lane order.
    let (mut sum_dy, mut sum_dy_dev) = (T::ZERO, T::ZERO);
    let gate = gate.map(|(act, gamma, beta)| Gate::new(act, c, mean, invstd, gamma, beta));
    for n in 0..p.batch {
        let (d, v) = (p.plane(dy, n, c), p.plane(x, n, c));
        let (a, b) = match gate {
            None => simd::sum_and_dot_dev(d, v, mean[c]),
            Some(g) => simd::sum_and_dot_dev_gated(d, v, mean[c], &move |d, v| g.apply(d, v)),
        };
        sum_dy += a;
        sum_dy_dev += b;
    }
    (sum_dy, sum_dy_dev * invstd[c])
}

/// `parts::input_grad`, with dy through `gate` as in `grad_sums`.
fn gated_input_grad<T: Float>(
    dx: &mut [T],
    store: GradStore,
    dy: &[T],
    x: &[T],
    saved: (&[T], &[T]),
    gamma: &[T],
    sums: &[(T, T)],
    count: usize,
    gate: Option<(Activation, &[T], &[T])>,
    p: &BatchNormParams,
) {
    dx.par_chunks_mut(p.spatial.max(1)).enumerate().for_each(|(plane, dx)| {
        let (n, c) = (plane / p.channels, plane % p.channels);
        plane_input_grad(dx, store, dy, x, saved, gamma, sums[c], count, gate, p, (n, c));
    });
}

/// The dx of sample n's plane of channel c, from the channel's sums.
#[inline]
fn plane_input_grad<T: Float>(
    dx: &mut [T],
    store: GradStore,
    dy: &[T],
    x: &[T],
    (saved_mean, saved_invstd): (&[T], &[T]),
    gamma: &[T],
    (sum_dy, sum_dy_xhat): (T, T),
    count: usize,
    gate: Option<(Activation, &[T], &[T])>,
    p: &BatchNormParams,
    (n, c): (usize, usize),
) {
    let m = T::from_usize(count);
    let k = gamma[c] * saved_invstd[c] / m;
    let (mean, invstd) = (saved_mean[c], saved_invstd[c]);
    let grad = move |d: T, v: T| {
        let xhat = (v - mean) * invstd;
        k * (m * d - sum_dy - xhat * sum_dy_xhat)
    };
    let (dy, x) = (p.plane(dy, n, c), p.plane(x, n, c));
    match (gate.map(|(act, g, b)| Gate::new(act, c, saved_mean, saved_invstd, g, b)), store) {
        (None, GradStore::Add) => crate::activation::accumulate_chunk(dx, dy, x, &grad),
        (None, GradStore::Write) => crate::activation::write_chunk(dx, dy, x, &grad),
        (Some(g), GradStore::Add) => {
            crate::activation::accumulate_chunk(dx, dy, x, &move |d, v| grad(g.apply(d, v), v))
        }
        (Some(g), GradStore::Write) => crate::activation::write_chunk(dx, dy, x, &move |d, v| grad(g.apply(d, v), v)),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::testing::{assert_close, random_vec};
    use proptest::prelude::*;

    proptest! {
        /// The parallel two-pass kernel equals the sequential E[x²] − E[x]² reference,
        /// outputs and running statistics alike.
        #[test]
        fn train_forward_matches_naive(batch in 1usize..4, channels in 1usize..6, spatial in 2usize..40, seed: u64) {
            let p = BatchNormParams::new(batch, channels, spatial);
            let x: Vec<f32> = random_vec(seed, batch * channels * spatial).iter().map(|v| 3.0 * v + 1.0).collect();
            let gamma = random_vec(seed ^ 1, channels);
            let beta = random_vec(seed ^ 2, channels);
            let (mut rm_f, mut rv_f) = (random_vec(seed ^ 3, channels), vec![1.5f32; channels]);
            let (mut rm_n, mut rv_n) = (rm_f.clone(), rv_f.clone());
            let (mut y_f, mut y_n) = (vec![0.0; x.len()], vec![0.0; x.len()]);
            let (mut mean, mut invstd) = (vec![0.0; channels], vec![0.0; channels]);
            batchnorm2d_train_forward(&mut y_f, &mut mean, &mut invstd, &mut rm_f, &mut rv_f, &x, &gamma, &beta, Activation::Identity, &p);
            batchnorm2d_train_naive(&mut y_n, &mut rm_n, &mut rv_n, &x, &gamma, &beta, &p);
            assert_close(&y_f, &y_n, 1e-4, "batchnorm y");
            assert_close(&rm_f, &rm_n, 1e-5, "running_mean");
            assert_close(&rv_f, &rv_n, 1e-4, "running_var");
        }

        /// The fused in-place inference pass gives the bits of eval batchnorm followed by
        /// the separate activation kernel (at every SIMD level the CPU has: see simd.rs).
        #[test]
        fn fused_eval_act_is_bitwise_the_separate_ops(batch in 1usize..3, channels in 1usize..6, spatial in 1usize..70, act in 0u8..3, seed: u64) {
            let p = BatchNormParams::new(batch, channels, spatial);
            let x: Vec<f32> = random_vec(seed, batch * channels * spatial).iter().map(|v| 8.0 * v).collect();
            let (rm, g, b) = (random_vec(seed ^ 1, channels), random_vec(seed ^ 2, channels), random_vec(seed ^ 3, channels));
            let rv: Vec<f32> = random_vec(seed ^ 4, channels).iter().map(|v| v.abs() + 0.1).collect();
            let act = [Activation::Identity, Activation::Relu, Activation::Relu6][act as usize];
            let mut bn = vec![0.0; x.len()];
            batchnorm2d_eval_forward(&mut bn, &x, &rm, &rv, &g, &b, &p);
            let mut separate = bn.clone();
            match act {
                Activation::Identity => {}
                Activation::Relu => crate::activation::relu_forward(&mut separate, &bn),
                Activation::Relu6 => crate::activation::relu6_forward(&mut separate, &bn),
                Activation::Sigmoid | Activation::Tanh => unreachable!(),
            }
            let mut fused = x.clone();
            batchnorm2d_eval_act_inplace(&mut fused, &rm, &rv, &g, &b, act, &p);
            prop_assert_eq!(fused, separate);
        }
    }

    proptest! {
        /// Training batch norm with its activation fused (forward and backward) gives the
        /// bits of batch norm, then relu/relu6 and relu_backward/relu6_backward on their
        /// output, then batch norm's backward: y, the saved and running statistics, dx
        /// (written, and added to), dγ and dβ, at every SIMD level the CPU has (one
        /// thread, so the level cap holds in every task), lengths with and without a
        /// tail of the 16-lane loops.
        #[test]
        fn train_act_pair_is_bitwise_bn_then_act(batch in 1usize..3, channels in 1usize..5, spatial in 2usize..70, relu6: bool, add: bool, seed: u64) {
            use crate::activation::{relu6_backward, relu6_forward, relu_backward, relu_forward};
            use crate::simd::{with_level_cap, Level};
            let p = BatchNormParams::new(batch, channels, spatial);
            let x: Vec<f32> = random_vec(seed, p.len()).iter().map(|v| 4.0 * v + 0.5).collect();
            let dy = random_vec(seed ^ 1, p.len());
            let gamma: Vec<f32> = random_vec(seed ^ 2, channels).iter().map(|v| 6.0 * v).collect();
            let beta: Vec<f32> = random_vec(seed ^ 3, channels).iter().map(|v| 3.0 * v).collect();
            let dx0 = if add { random_vec(seed ^ 4, p.len()) } else { vec![f32::NAN; p.len()] };
            let store = if add { GradStore::Add } else { GradStore::Write };
            let act = if relu6 { Activation::Relu6 } else { Activation::Relu };
            let run = |fused: bool| {
                let (mut mean, mut invstd, mut rm, mut rv) = (vec![0.0; channels], vec![0.0; channels], vec![0.1; channels], vec![1.5; channels]);
                let mut y = vec![0.0f32; p.len()];
                let (mut dx, mut dg, mut db) = (dx0.clone(), vec![0.25f32; channels], vec![0.5f32; channels]);
                if fused {
                    batchnorm2d_train_forward(&mut y, &mut mean, &mut invstd, &mut rm, &mut rv, &x, &gamma, &beta, act, &p);
                    batchnorm2d_train_backward(Some(&mut dx), store, Some(&mut dg), Some(&mut db), &dy, &x, &mean, &invstd, &gamma, &beta, act, &p);
                } else {
                    let mut bn = vec![0.0f32; p.len()];
                    batchnorm2d_train_forward(&mut bn, &mut mean, &mut invstd, &mut rm, &mut rv, &x, &gamma, &beta, Activation::Identity, &p);
                    let mut dr = vec![f32::NAN; p.len()];
                    if relu6 {
                        relu6_forward(&mut y, &bn);
                        relu6_backward(&mut dr, GradStore::Write, &dy, &y);
                    } else {
                        relu_forward(&mut y, &bn);
                        relu_backward(&mut dr, GradStore::Write, &dy, &y);
                    }
                    batchnorm2d_train_backward(Some(&mut dx), store, Some(&mut dg), Some(&mut db), &dr, &x, &mean, &invstd, &gamma, &beta, Activation::Identity, &p);
                }
                [y, mean, invstd, rm, rv, dx, dg, db].concat().iter().map(|v| v.to_bits()).collect::<Vec<u32>>()
            };
            let one = rayon::ThreadPoolBuilder::new().num_threads(1).build().unwrap();
            for cap in [Level::Baseline, Level::Avx2, Level::Avx512] {
                let (separate, fused) = one.install(|| with_level_cap(cap, || (run(false), run(true))));
                prop_assert!(separate == fused, "{:?} at {:?}: the fused pair's bits differ", act, cap);
            }
        }
    }

    proptest! {
        /// The training forward's and backward's one visit per channel (its statistics and
        /// then its y; its sums and then its dx) give the bits of the whole passes `parts`
        /// makes (synchronized batch norm's path).
        #[test]
        fn one_visit_per_channel_is_bitwise_the_whole_passes(batch in 1usize..4, channels in 1usize..6, spatial in 1usize..70, add: bool, seed: u64) {
            let p = BatchNormParams::new(batch, channels, spatial);
            let x: Vec<f32> = random_vec(seed, p.len()).iter().map(|v| 4.0 * v + 0.5).collect();
            let dy = random_vec(seed ^ 1, p.len());
            let gamma = random_vec(seed ^ 2, channels);
            let mean = random_vec(seed ^ 3, channels);
            let invstd: Vec<f32> = random_vec(seed ^ 4, channels).iter().map(|v| 1.5 + v).collect();
            let dx0 = if add { random_vec(seed ^ 5, p.len()) } else { vec![f32::NAN; p.len()] };
            let store = if add { GradStore::Add } else { GradStore::Write };
            let (mut dx, mut dg, mut db) = (dx0.clone(), vec![0.25f32; channels], vec![0.5f32; channels]);
            batchnorm2d_train_backward(Some(&mut dx), store, Some(&mut dg), Some(&mut db), &dy, &x, &mean, &invstd, &gamma, &gamma, Activation::Identity, &p);
            let sums = parts::grad_sums(&dy, &x, &mean, &invstd, &p);
            let (mut dx2, mut dg2, mut db2) = (dx0, vec![0.25f32; channels], vec![0.5f32; channels]);
            parts::accumulate_affine(Some(&mut dg2), Some(&mut db2), &sums);
            parts::input_grad(&mut dx2, store, &dy, &x, &mean, &invstd, &gamma, &sums, p.count(), &p);
            let bits = |v: &[f32]| v.iter().map(|v| v.to_bits()).collect::<Vec<u32>>();
            prop_assert_eq!(bits(&[dx, dg, db].concat()), bits(&[dx2, dg2, db2].concat()));
            if p.count() > 1 {
                let forward = |whole_passes: bool| {
                    let (mut sm, mut si, mut rm, mut rv) = (vec![0.0; channels], vec![0.0; channels], vec![0.1; channels], vec![1.5; channels]);
                    let mut y = vec![0.0f32; p.len()];
                    if whole_passes {
                        let m = p.count() as f32;
                        let mean: Vec<f32> = parts::channel_sums(&x, &p).iter().map(|s| s / m).collect();
                        let var: Vec<f32> = parts::channel_sq_dev(&x, &mean, &p).iter().map(|s| s / m).collect();
                        let stats = parts::BatchStats { mean: &mean, var: &var, count: p.count() };
                        parts::train_apply(&mut y, &mut sm, &mut si, &mut rm, &mut rv, &x, &gamma, &invstd, &stats, &p);
                    } else {
                        batchnorm2d_train_forward(&mut y, &mut sm, &mut si, &mut rm, &mut rv, &x, &gamma, &invstd, Activation::Identity, &p);
                    }
                    bits(&[y, sm, si, rm, rv].concat())
                };
                prop_assert_eq!(forward(false), forward(true));
            }
        }
    }

    /// PyTorch's numbers for one channel of [1, 2, 3, 4]: mean 2.5, biased var 1.25,
    /// running_var moves with the unbiased 5/3.
    #[test]
    fn running_statistics_follow_pytorch() {
        let p = BatchNormParams::new(1, 1, 4);
        let (mut y, mut mean, mut invstd, mut rm, mut rv) =
            (vec![0.0f64; 4], vec![0.0], vec![0.0], vec![0.0], vec![1.0]);
        batchnorm2d_train_forward(
            &mut y,
            &mut mean,
            &mut invstd,
            &mut rm,
            &mut rv,
            &[1.0, 2.0, 3.0, 4.0],
            &[1.0],
            &[0.0],
            Activation::Identity,
            &p,
        );
        assert!((mean[0] - 2.5).abs() < 1e-15);
        assert!((invstd[0] - 1.0 / (1.25f64 + 1e-5).sqrt()).abs() < 1e-12);
        assert!((rm[0] - 0.25).abs() < 1e-15, "0.9·0 + 0.1·2.5");
        assert!((rv[0] - (0.9 + 0.1 * 5.0 / 3.0)).abs() < 1e-15, "0.9·1 + 0.1·(5/3)");
    }

    /// The statistics a training forward saves, for a backward to read.
    fn saved(x: &[f64], gamma: &[f64], beta: &[f64], act: Activation, p: &BatchNormParams) -> [Vec<f64>; 3] {
        let (mut y, mut mean, mut invstd) = (vec![0.0; x.len()], vec![0.0; p.channels], vec![0.0; p.channels]);
        let (mut rm, mut rv) = (vec![0.0; p.channels], vec![1.0; p.channels]);
        batchnorm2d_train_forward(&mut y, &mut mean, &mut invstd, &mut rm, &mut rv, x, gamma, beta, act, p);
        [y, mean, invstd]
    }

    /// Training batch norm alone and fused with ReLU and ReLU6, and eval batch norm:
    /// dx, dγ and dβ against central differences in f64. γ is large enough for ReLU6's
    /// upper bound to be crossed, and the draw is checked to keep every activation input
    /// off its kinks.
    #[test]
    fn backward_matches_finite_differences() {
        use crate::testing::{check_gradients, off_zero, random_f64};
        let p = BatchNormParams::new(2, 3, 5);
        let x = random_f64(1, p.len(), -1.5, 1.5);
        let beta = random_f64(3, p.channels, -0.5, 0.5);
        for (act, gain) in [(Activation::Identity, 1.0), (Activation::Relu, 1.0), (Activation::Relu6, 4.0)] {
            let gamma: Vec<f64> = off_zero(2, p.channels, 0.5, 1.5).iter().map(|g| g * gain).collect();
            let [u, ..] = saved(&x, &gamma, &beta, Activation::Identity, &p);
            let kink = u.iter().map(|&u| u.abs().min((u - 6.0).abs())).fold(f64::MAX, f64::min);
            assert!(kink > 1e-3, "the draw puts an activation input {kink:e} from a kink");
            if act == Activation::Relu6 {
                assert!(u.iter().any(|&u| u > 6.0), "the draw never reaches ReLU6's bound");
            }
            check_gradients(
                &format!("batchnorm2d_train_act ({act:?})"),
                &[x.clone(), gamma, beta.clone()],
                &[0, 1, 2],
                |v| saved(&v[0], &v[1], &v[2], act, &p)[0].clone(),
                |v, dy, g| {
                    let [_, mean, invstd] = saved(&v[0], &v[1], &v[2], act, &p);
                    let [dx, dgamma, dbeta] = g else { unreachable!() };
                    let (dx, store) = (Some(&mut dx[..]), GradStore::Add);
                    batchnorm2d_train_backward(
                        dx,
                        store,
                        Some(dgamma),
                        Some(dbeta),
                        dy,
                        &v[0],
                        &mean,
                        &invstd,
                        &v[1],
                        &v[2],
                        act,
                        &p,
                    );
                },
            );
        }
        let (mean, var) = (random_f64(4, p.channels, -0.5, 0.5), random_f64(5, p.channels, 0.5, 1.5));
        let gamma = off_zero(2, p.channels, 0.5, 1.5);
        check_gradients(
            "batchnorm2d_eval",
            &[x, gamma, beta],
            &[0, 1, 2],
            |v| {
                let mut y = vec![0.0; v[0].len()];
                batchnorm2d_eval_forward(&mut y, &v[0], &mean, &var, &v[1], &v[2], &p);
                y
            },
            |v, dy, g| {
                let [dx, dgamma, dbeta] = g else { unreachable!() };
                batchnorm2d_eval_backward(Some(dx), Some(dgamma), Some(dbeta), dy, &v[0], &mean, &var, &v[1], &p);
            },
        );
    }
}
