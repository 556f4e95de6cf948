//! The paper's scaled dot-product attention of a decoder state over image regions
//! (Chen et al., eqs. 2–3), for a batch of B images with S regions of D features:
//!   score[b, s]  = Σ_d x[b, s, d] · h[b, d] / √D
//!   alpha[b, :]  = softmax(score[b, :])          (over the S regions)
//!   ctx[b, d]    = Σ_s alpha[b, s] · x[b, s, d]
//! Both ctx and alpha are outputs: alpha is the attention map a word is explained by,
//! and a regularizer may put a gradient on it.

use crate::float::exp_nonpositive;
use crate::matmul::{gemm, MatView};
use crate::softmax::softmax_row;
use crate::{Float, Par};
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

/// Images in parallel; per image two matrix-vector products through faer.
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
    ctx.par_chunks_mut(d).zip(alpha.par_chunks_mut(s)).zip(x.par_chunks(s * d).zip(h.par_chunks(d))).for_each(
        |((ctx, alpha), (x, h))| {
            let x_m = MatView::new(x, s, d);
            let mut score = vec![T::ZERO; s];
            gemm(&mut score, false, x_m, MatView::new(h, d, 1), scale, Par::Seq); // [S, D]·[D, 1]
            softmax_row(alpha, &score);
            gemm(ctx, false, MatView::new(alpha, 1, s), x_m, T::ONE, Par::Seq); // [1, S]·[S, D]
        },
    );
}

/// With g[b, s] = dalpha[b, s] + Σ_d dctx[b, d] x[b, s, d]   (all the gradient reaching alpha)
/// and   dscore = alpha ⊙ (g − Σ_s alpha ⊙ g)                   (softmax backward):
///   dx[b, s, d] += alpha[b, s] · dctx[b, d]  +  dscore[b, s] · h[b, d] / √D
///   dh[b, d]    += Σ_s dscore[b, s] · x[b, s, d] / √D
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
    // dscore for every image first: the two gradients below both need it.
    let dscore: Vec<T> = (0..p.batch)
        .into_par_iter()
        .flat_map_iter(|b| {
            let x_b = MatView::new(&x[b * s * d..(b + 1) * s * d], s, d);
            let alpha_b = &alpha[b * s..(b + 1) * s];
            let mut g = match dalpha {
                Some(da) => da[b * s..(b + 1) * s].to_vec(),
                None => vec![T::ZERO; s],
            };
            if let Some(dctx) = dctx {
                gemm(&mut g, true, x_b, MatView::new(&dctx[b * d..(b + 1) * d], d, 1), T::ONE, Par::Seq);
            }
            let dot: T = g.iter().zip(alpha_b).map(|(&gi, &a)| gi * a).sum();
            g.iter().zip(alpha_b).map(move |(&gi, &a)| a * (gi - dot)).collect::<Vec<_>>()
        })
        .collect();
    if let Some(dx) = dx {
        dx.par_chunks_mut(s * d).enumerate().for_each(|(b, dx_b)| {
            let ds = MatView::new(&dscore[b * s..(b + 1) * s], s, 1);
            gemm(dx_b, true, ds, MatView::new(&h[b * d..(b + 1) * d], 1, d), scale, Par::Seq);
            if let Some(dctx) = dctx {
                let a = MatView::new(&alpha[b * s..(b + 1) * s], s, 1);
                gemm(dx_b, true, a, MatView::new(&dctx[b * d..(b + 1) * d], 1, d), T::ONE, Par::Seq);
            }
        });
    }
    if let Some(dh) = dh {
        dh.par_chunks_mut(d).enumerate().for_each(|(b, dh_b)| {
            let ds = MatView::new(&dscore[b * s..(b + 1) * s], 1, s);
            gemm(dh_b, true, ds, MatView::new(&x[b * s * d..(b + 1) * s * d], s, d), scale, Par::Seq);
        });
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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::testing::{assert_close, random_vec};
    use proptest::prelude::*;

    proptest! {
        #[test]
        fn fast_attention_matches_naive(batch in 1usize..5, regions in 1usize..70, dim in 1usize..40, seed: u64) {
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
}
