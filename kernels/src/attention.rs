//! The paper's scaled dot-product attention of a decoder state over image regions
//! (Chen et al., eqs. 2–3), for a batch of B images with S regions of D features:
//!   score[b, s]  = Σ_d x[b, s, d] · h[b, d] / √D
//!   alpha[b, :]  = softmax(score[b, :])          (over the S regions)
//!   ctx[b, d]    = Σ_s alpha[b, s] · x[b, s, d]
//! Both ctx and alpha are outputs: alpha is the attention map a word is explained by,
//! and a regularizer may put a gradient on it.

use crate::float::exp_nonpositive;
use crate::simd::{dot_body, simd_dispatch};
use crate::softmax::softmax_row;
use crate::Float;
use rayon::prelude::*;

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct AttentionParams {
    pub batch: usize,
    pub regions: usize,
    pub dim: usize,
}

impl AttentionParams {
    /// 1 / √D
    pub fn scale<T: Float>(&self) -> T {
        T::ONE / T::from_usize(self.dim).sqrt()
    }
    fn check(&self, x: usize, h: usize) {
        assert_eq!(x, self.batch * self.regions * self.dim, "attention: x is not [B, S, D]");
        assert_eq!(h, self.batch * self.dim, "attention: h is not [B, D]");
        assert!(self.regions > 0, "attention over zero regions");
    }
}

/// Below this many multiply-adds (B·S·D) the images run one after another: sharing
/// them out costs more than they take.
const PARALLEL_MIN_WORK: usize = 1 << 18;

/// `buf` cut into the `batch` chunks of one image each; `batch` empty chunks when `buf`
/// is absent (a gradient that is not wanted).
fn per_image<T>(buf: Option<&mut [T]>, batch: usize) -> Vec<&mut [T]> {
    match buf {
        Some(buf) if batch > 0 => {
            let len = buf.len() / batch;
            buf.chunks_mut(len).collect()
        }
        _ => (0..batch).map(|_| &mut [][..]).collect(),
    }
}

/// Runs `f(b, a_b, c_b)` for every image b, in parallel when there are `work` ≥
/// PARALLEL_MIN_WORK multiply-adds. Each image is computed the same way either way,
/// so the bits do not depend on it.
fn for_each_image<A: Send, C: Send>(
    work: usize,
    mut a: Vec<&mut [A]>,
    mut c: Vec<&mut [C]>,
    f: impl Fn(usize, &mut [A], &mut [C]) + Sync + Send,
) {
    if work >= PARALLEL_MIN_WORK {
        a.par_iter_mut().zip(c.par_iter_mut()).enumerate().for_each(|(b, (a, c))| f(b, a, c));
    } else {
        a.iter_mut().zip(c.iter_mut()).enumerate().for_each(|(b, (a, c))| f(b, a, c));
    }
}

/// Per image: S dot products of length D (the scores), a softmax, and S row updates of
/// the context. These matrix-vector products are written out rather than handed to
/// faer: at the paper's sizes one is 7,680 multiply-adds, and faer's cost per call was
/// several times the work itself (docs/performance.md). The sums
/// run in a fixed order (simd.rs: `dot_body`), so every thread count and vector unit gives
/// the same bits.
pub fn attention_forward<T: Float>(
    ctx: &mut [T],   // [B, D]
    alpha: &mut [T], // [B, S]
    x: &[T],         // [B, S, D]
    h: &[T],         // [B, D]
    p: &AttentionParams,
) {
    p.check(x.len(), h.len());
    let (s, d) = (p.regions, p.dim);
    let scale = p.scale::<T>();
    let work = p.batch * s * d;
    let (ctx, alpha) = (per_image(Some(ctx), p.batch), per_image(Some(alpha), p.batch));
    for_each_image(work, ctx, alpha, |b, ctx, alpha| {
        attention_image_forward(ctx, alpha, &x[b * s * d..(b + 1) * s * d], &h[b * d..(b + 1) * d], scale)
    });
}

simd_dispatch!(fn attention_image_forward<T>(ctx: &mut [T], alpha: &mut [T], x: &[T], h: &[T], scale: T) => attention_image_forward_body);

#[inline(always)]
fn attention_image_forward_body<T: Float>(
    ctx: &mut [T],   // [D]
    alpha: &mut [T], // [S]
    x: &[T],         // [S, D]
    h: &[T],         // [D]
    scale: T,
) {
    let d = h.len();
    let mut score = vec![T::ZERO; alpha.len()];
    for (sc, row) in score.iter_mut().zip(x.chunks_exact(d)) {
        *sc = dot_body(row, h) * scale;
    }
    softmax_row(alpha, &score);
    // ctx = Σ_s alpha_s x_s, in order of s, a block of 64 columns at a time held in
    // registers across the regions (updating ctx in memory for every region was a
    // third of the kernel).
    const BLOCK: usize = 64;
    let mut blocks = ctx.chunks_exact_mut(BLOCK);
    for (k0, ctx_block) in (0..d).step_by(BLOCK).zip(blocks.by_ref()) {
        let mut acc = [T::ZERO; BLOCK];
        for (&a, row) in alpha.iter().zip(x.chunks_exact(d)) {
            let row: &[T; BLOCK] = row[k0..k0 + BLOCK].try_into().expect("a block of 64 columns");
            for (c, &v) in acc.iter_mut().zip(row) {
                *c += a * v;
            }
        }
        ctx_block.copy_from_slice(&acc);
    }
    let tail = blocks.into_remainder();
    let k0 = d - tail.len();
    tail.fill(T::ZERO);
    for (&a, row) in alpha.iter().zip(x.chunks_exact(d)) {
        for (c, &v) in tail.iter_mut().zip(&row[k0..]) {
            *c += a * v;
        }
    }
}

/// With g[b, s] = dalpha[b, s] + Σ_d dctx[b, d] x[b, s, d]   (all the gradient reaching alpha)
/// and   dscore = alpha ⊙ (g − Σ_s alpha ⊙ g)                   (softmax backward):
///   dx[b, s, d] += alpha[b, s] · dctx[b, d]  +  dscore[b, s] · h[b, d] / √D
///   dh[b, d]    += Σ_s dscore[b, s] · x[b, s, d] / √D
/// Written out per image as the forward is (see there).
pub fn attention_backward<T: Float>(
    dx: Option<&mut [T]>, // [B, S, D]
    dh: Option<&mut [T]>, // [B, D]
    dctx: Option<&[T]>,   // [B, D]
    dalpha: Option<&[T]>, // [B, S]
    x: &[T],              // [B, S, D]
    h: &[T],              // [B, D]
    alpha: &[T],          // [B, S]
    p: &AttentionParams,
) {
    p.check(x.len(), h.len());
    let (s, d) = (p.regions, p.dim);
    let scale = p.scale::<T>();
    let work = p.batch * s * d;
    for_each_image(work, per_image(dx, p.batch), per_image(dh, p.batch), |b, dx_b, dh_b| {
        attention_image_backward(
            dx_b,
            dh_b,
            dctx.map(|g| &g[b * d..(b + 1) * d]),
            dalpha.map(|g| &g[b * s..(b + 1) * s]),
            &x[b * s * d..(b + 1) * s * d],
            &h[b * d..(b + 1) * d],
            &alpha[b * s..(b + 1) * s],
            scale,
        )
    });
}

simd_dispatch!(fn attention_image_backward<T>(dx: &mut [T], dh: &mut [T], dctx: Option<&[T]>, dalpha: Option<&[T]>, x: &[T], h: &[T], alpha: &[T], scale: T) => attention_image_backward_body);

/// One image; dx or dh empty when not wanted.
#[inline(always)]
fn attention_image_backward_body<T: Float>(
    dx: &mut [T],         // [S, D] or []
    dh: &mut [T],         // [D] or []
    dctx: Option<&[T]>,   // [D]
    dalpha: Option<&[T]>, // [S]
    x: &[T],              // [S, D]
    h: &[T],              // [D]
    alpha: &[T],          // [S]
    scale: T,
) {
    let (s, d) = (alpha.len(), h.len());
    let mut g = match dalpha {
        Some(da) => da.to_vec(),
        None => vec![T::ZERO; s],
    };
    if let Some(dctx) = dctx {
        for (gs, row) in g.iter_mut().zip(x.chunks_exact(d)) {
            *gs += dot_body(row, dctx);
        }
    }
    let dot = dot_body(&g, alpha);
    // dscore · scale, the factor both gradients below take.
    let ds: Vec<T> = g.iter().zip(alpha).map(|(&gs, &a)| a * (gs - dot) * scale).collect();
    if !dx.is_empty() {
        for r in 0..s {
            let dx_r = &mut dx[r * d..(r + 1) * d];
            for (o, &hv) in dx_r.iter_mut().zip(h) {
                *o += ds[r] * hv;
            }
            if let Some(dctx) = dctx {
                for (o, &gv) in dx_r.iter_mut().zip(dctx) {
                    *o += alpha[r] * gv;
                }
            }
        }
    }
    if !dh.is_empty() {
        for (&dsr, row) in ds.iter().zip(x.chunks_exact(d)) {
            for (o, &v) in dh.iter_mut().zip(row) {
                *o += dsr * v;
            }
        }
    }
}

/// The reference forward: the three equations as loops.
pub fn attention_naive<T: Float>(ctx: &mut [T], alpha: &mut [T], x: &[T], h: &[T], p: &AttentionParams) {
    p.check(x.len(), h.len());
    let (s, d) = (p.regions, p.dim);
    let scale = p.scale::<T>();
    for b in 0..p.batch {
        let mut score = vec![T::ZERO; s];
        for (r, sc) in score.iter_mut().enumerate() {
            let mut acc = T::ZERO;
            for k in 0..d {
                acc += x[(b * s + r) * d + k] * h[b * d + k];
            }
            *sc = acc * scale;
        }
        let max = score.iter().fold(score[0], |m, &v| m.max_of(v));
        let z: T = score.iter().map(|&v| exp_nonpositive(v - max)).sum();
        for r in 0..s {
            alpha[b * s + r] = exp_nonpositive(score[r] - max) / z;
        }
        for k in 0..d {
            let mut acc = T::ZERO;
            for r in 0..s {
                acc += alpha[b * s + r] * x[(b * s + r) * d + k];
            }
            ctx[b * d + k] = acc;
        }
    }
}

/// Show, Attend and Tell's doubly stochastic penalty over T steps of attention:
///   loss = λ / B · Σ_b Σ_s (1 − Σ_t alpha_t[b, s])²
/// which asks every region to receive, summed over the sentence, about one unit of attention.
pub fn attention_penalty_forward<T: Float>(
    alphas: &[&[T]], // T of [B, S]
    batch: usize,
    lambda: f64,
) -> T {
    let len = alphas.first().map_or(0, |a| a.len());
    let mut total = T::ZERO;
    for i in 0..len {
        let s: T = alphas.iter().map(|a| a[i]).sum();
        total += (T::ONE - s) * (T::ONE - s);
    }
    total * T::from_f64(lambda / batch as f64)
}

/// dalpha_t[b, s] += dloss · (−2λ / B) · (1 − Σ_t alpha_t[b, s]), for every t.
pub fn attention_penalty_backward<T: Float>(
    dalphas: &mut [Option<&mut [T]>], // T of [B, S]
    dloss: T,
    alphas: &[&[T]],
    batch: usize,
    lambda: f64,
) {
    let len = alphas.first().map_or(0, |a| a.len());
    let k = dloss * T::from_f64(-2.0 * lambda / batch as f64);
    for i in 0..len {
        let s: T = alphas.iter().map(|a| a[i]).sum();
        for d in dalphas.iter_mut().flatten() {
            d[i] += k * (T::ONE - s);
        }
    }
}

/// Attention supervision (Liu et al., "Attention correctness in neural image captioning",
/// AAAI 2017): the cross-entropy of each step's attention against a target map,
///   loss = λ / B · Σ_t Σ_b Σ_s −beta_t[b, s] · log max(alpha_t[b, s], ε)
/// where beta_t[b, :] is the target of the word image b writes at step t (a reason's mask
/// pooled to the feature grid, summing to 1) or all zeros where that word is not
/// supervised. ε = [`SUPERVISION_FLOOR`] keeps the loss finite where a softmax underflowed.
pub fn attention_supervision_forward<T: Float>(
    alphas: &[&[T]], // T of [B, S]
    targets: &[T],   // [T, B, S]
    batch: usize,
    lambda: f64,
) -> T {
    let floor = T::from_f64(SUPERVISION_FLOOR);
    let len = alphas.first().map_or(0, |a| a.len());
    assert_eq!(targets.len(), alphas.len() * len, "attention supervision: targets are not [T, B, S]");
    let mut total = T::ZERO;
    for (alpha, beta) in alphas.iter().zip(targets.chunks_exact(len.max(1))) {
        for (&a, &b) in alpha.iter().zip(beta) {
            if b != T::ZERO {
                total -= b * a.max_of(floor).ln();
            }
        }
    }
    total * T::from_f64(lambda / batch as f64)
}

/// Below this an attention weight counts as this in the supervision's log (its gradient
/// there is zero: the derivative of log max(α, ε)).
pub const SUPERVISION_FLOOR: f64 = 1e-12;

/// dalpha_t[b, s] += dloss · (−λ / B) · beta_t[b, s] / alpha_t[b, s]   where alpha ≥ ε.
/// Through the softmax this is the familiar dscore = λ/B · (alpha · Σ_s beta − beta).
pub fn attention_supervision_backward<T: Float>(
    dalphas: &mut [Option<&mut [T]>], // T of [B, S]
    dloss: T,
    alphas: &[&[T]], // T of [B, S]
    targets: &[T],   // [T, B, S]
    batch: usize,
    lambda: f64,
) {
    let floor = T::from_f64(SUPERVISION_FLOOR);
    let len = alphas.first().map_or(0, |a| a.len());
    let k = dloss * T::from_f64(-lambda / batch as f64);
    for ((d, alpha), beta) in dalphas.iter_mut().zip(alphas).zip(targets.chunks_exact(len.max(1))) {
        let Some(d) = d else { continue };
        for ((g, &a), &b) in d.iter_mut().zip(alpha.iter()).zip(beta) {
            if b != T::ZERO && a >= floor {
                *g += k * b / a;
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::testing::{assert_close, random_vec};
    use proptest::prelude::*;

    proptest! {
        #[test]
        fn fast_attention_matches_naive(batch in 1usize..5, regions in 1usize..70, dim in 1usize..150, seed: u64) {
            let p = AttentionParams { batch, regions, dim };
            let x: Vec<f32> = random_vec(seed, batch * regions * dim).iter().map(|v| 2.0 * v).collect();
            let h: Vec<f32> = random_vec(seed ^ 1, batch * dim).iter().map(|v| 2.0 * v).collect();
            let (mut c_f, mut a_f) = (vec![0.0; batch * dim], vec![0.0; batch * regions]);
            let (mut c_n, mut a_n) = (c_f.clone(), a_f.clone());
            attention_forward(&mut c_f, &mut a_f, &x, &h, &p);
            attention_naive(&mut c_n, &mut a_n, &x, &h, &p);
            assert_close(&a_f, &a_n, 1e-5, "alpha");
            assert_close(&c_f, &c_n, 1e-5, "context");
            for row in a_f.chunks(regions) {
                let s: f32 = row.iter().sum();
                prop_assert!((s - 1.0).abs() < 1e-5, "attention sums to {}", s);
            }
        }
    }

    /// The attention (ctx and alpha both outputs, so both gradient paths are checked),
    /// the doubly stochastic penalty and the supervision loss: every input's gradient
    /// against central differences in f64.
    #[test]
    fn backward_matches_finite_differences() {
        use crate::testing::{check_gradients, random_f64};
        let p = AttentionParams { batch: 2, regions: 5, dim: 3 };
        let (x, h) = (random_f64(20, 2 * 5 * 3, -1.5, 1.5), random_f64(21, 2 * 3, -1.5, 1.5));
        let forward = |v: &[Vec<f64>]| {
            let (mut ctx, mut alpha) = (vec![0.0; 2 * 3], vec![0.0; 2 * 5]);
            attention_forward(&mut ctx, &mut alpha, &v[0], &v[1], &p);
            (ctx, alpha)
        };
        check_gradients(
            "attention",
            &[x, h],
            &[0, 1],
            |v| {
                let (ctx, alpha) = forward(v);
                [ctx, alpha].concat()
            },
            |v, dy, g| {
                let (_, alpha) = forward(v);
                let [dx, dh] = g else { unreachable!() };
                let (dctx, dalpha) = dy.split_at(2 * 3);
                attention_backward(Some(dx), Some(dh), Some(dctx), Some(dalpha), &v[0], &v[1], &alpha, &p);
            },
        );
        // Three steps of [B 2, S 4] attention, held as one buffer; targets with zeros
        // (unsupervised words) among them.
        let (steps, len, batch, lambda) = (3, 8, 2, 0.7);
        let alphas = random_f64(22, steps * len, 0.05, 0.6);
        let targets: Vec<f64> = random_f64(23, steps * len, -0.5, 1.0).into_iter().map(|t| t.max(0.0)).collect();
        let each = |v: &[f64]| v.chunks(len).map(|a| a.to_vec()).collect::<Vec<_>>();
        for (k, what) in ["attention penalty", "attention supervision"].into_iter().enumerate() {
            check_gradients(
                what,
                std::slice::from_ref(&alphas),
                &[0],
                |v| {
                    let a = each(&v[0]);
                    let a: Vec<&[f64]> = a.iter().map(|a| &a[..]).collect();
                    if k == 0 {
                        vec![attention_penalty_forward(&a, batch, lambda)]
                    } else {
                        vec![attention_supervision_forward(&a, &targets, batch, lambda)]
                    }
                },
                |v, dy, g| {
                    let a = each(&v[0]);
                    let a: Vec<&[f64]> = a.iter().map(|a| &a[..]).collect();
                    let mut d: Vec<Option<&mut [f64]>> = g[0].chunks_mut(len).map(Some).collect();
                    if k == 0 {
                        attention_penalty_backward(&mut d, dy[0], &a, batch, lambda);
                    } else {
                        attention_supervision_backward(&mut d, dy[0], &a, &targets, batch, lambda);
                    }
                },
            );
        }
    }
}
