//! Cross-entropy over class indices fused with log-softmax, PyTorch's
//! `F.cross_entropy(logits, target, ignore_index=…, reduction=…)`:
//!   sum  = Σ_{n kept} [ logsumexp(z[n, :]) − z[n, target[n]] ]
//!   mean = sum / K
//! where the kept rows are those whose target is not `ignore_index`, K their number.
//! With no row kept the mean is 0/0 = NaN, as in PyTorch.

/// How the per-row losses are combined.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Reduction {
    /// Mean over the kept rows.
    Mean,
    /// Sum over the kept rows.
    Sum,
}

use crate::float::exp_nonpositive;
use crate::softmax::log_sum_exp;
use crate::Float;

/// Returns the loss and the number of kept rows; `probs` saves softmax(z) for backward.
pub fn cross_entropy_forward<T: Float>(
    probs: &mut [T], // [N, C] (saved)
    logits: &[T],    // [N, C]
    target: &[i64],  // [N]
    classes: usize,
    ignore_index: i64,
    reduction: Reduction,
) -> (T, usize) {
    assert_eq!(logits.len(), target.len() * classes, "cross_entropy: logits are not [N, C]");
    let mut total = T::ZERO;
    let mut kept = 0;
    for ((p, z), &t) in probs.chunks_exact_mut(classes).zip(logits.chunks_exact(classes)).zip(target) {
        let lse = log_sum_exp(z);
        for (pi, &v) in p.iter_mut().zip(z) {
            *pi = exp_nonpositive(v - lse);
        }
        if t == ignore_index {
            continue;
        }
        assert!(t >= 0 && (t as usize) < classes, "cross_entropy: target {t} outside [0, {classes})");
        total += lse - z[t as usize];
        kept += 1;
    }
    match reduction {
        Reduction::Mean => (total / T::from_usize(kept), kept),
        Reduction::Sum => (total, kept),
    }
}

/// dlogits[n, c] += dloss · (probs[n, c] − [c = target[n]]) (/ K for the mean), kept rows only.
pub fn cross_entropy_backward<T: Float>(
    dlogits: &mut [T], // [N, C]
    dloss: T,
    probs: &[T],    // [N, C]
    target: &[i64], // [N]
    classes: usize,
    ignore_index: i64,
    kept: usize,
    reduction: Reduction,
) {
    if kept == 0 {
        return;
    }
    let scale = match reduction {
        Reduction::Mean => dloss / T::from_usize(kept),
        Reduction::Sum => dloss,
    };
    for ((g, p), &t) in dlogits.chunks_exact_mut(classes).zip(probs.chunks_exact(classes)).zip(target) {
        if t == ignore_index {
            continue;
        }
        for (c, (gc, &pc)) in g.iter_mut().zip(p).enumerate() {
            let onehot = if c as i64 == t { T::ONE } else { T::ZERO };
            *gc += scale * (pc - onehot);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// dlogits against central differences in f64, mean and sum, a row ignored.
    #[test]
    fn backward_matches_finite_differences() {
        use crate::testing::{check_gradients, random_f64};
        let (classes, target) = (4, [2i64, -100, 0]);
        for reduction in [Reduction::Mean, Reduction::Sum] {
            let forward = |v: &[Vec<f64>]| {
                let mut probs = vec![0.0; v[0].len()];
                let (loss, kept) = cross_entropy_forward(&mut probs, &v[0], &target, classes, -100, reduction);
                (loss, kept, probs)
            };
            check_gradients(
                &format!("cross_entropy ({reduction:?})"),
                &[random_f64(88, 12, -2.0, 2.0)],
                &[0],
                |v| vec![forward(v).0],
                |v, dy, g| {
                    let (_, kept, probs) = forward(v);
                    cross_entropy_backward(&mut g[0], dy[0], &probs, &target, classes, -100, kept, reduction)
                },
            );
        }
    }
}
