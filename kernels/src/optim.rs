//! Parameter updates, operation for operation as torch.optim's single-tensor
//! implementations (so a step here and a step there give the same numbers).

use crate::Float;

#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SgdParams {
    pub lr: f64,
    pub momentum: f64,
    pub dampening: f64,
    pub weight_decay: f64,
    pub nesterov: bool,
}

/// torch.optim.SGD:
///   d = g + wd·p
///   buf = d on the first step, else momentum·buf + (1 − dampening)·d
///   d = d + momentum·buf (nesterov) or buf
///   p = p − lr·d
/// `first_step` says whether `momentum_buf` holds anything yet.
pub fn sgd_step<T: Float>(
    param: &mut [T],        // [L]
    grad: &[T],             // [L]
    momentum_buf: &mut [T], // [L] (ignored without momentum)
    first_step: bool,
    p: &SgdParams,
) {
    let (lr, mom, damp, wd) =
        (T::from_f64(p.lr), T::from_f64(p.momentum), T::from_f64(p.dampening), T::from_f64(p.weight_decay));
    for i in 0..param.len() {
        let mut d = grad[i];
        if p.weight_decay != 0.0 {
            d += wd * param[i];
        }
        if p.momentum != 0.0 {
            let buf = &mut momentum_buf[i];
            *buf = if first_step { d } else { mom * *buf + (T::ONE - damp) * d };
            d = if p.nesterov { d + mom * *buf } else { *buf };
        }
        param[i] -= lr * d;
    }
}

#[derive(Clone, Copy, Debug, PartialEq)]
pub struct AdamParams {
    pub lr: f64,
    pub beta1: f64,
    pub beta2: f64,
    pub eps: f64,
    pub weight_decay: f64,
    /// AdamW: weight decay decoupled from the gradient (p ← p·(1 − lr·wd)); Adam adds wd·p to g.
    pub decoupled: bool,
}

/// torch.optim.Adam / AdamW, step t ≥ 1:
///   (AdamW) p = p·(1 − lr·wd)      (Adam) g = g + wd·p
///   m = β1 m + (1 − β1) g,   v = β2 v + (1 − β2) g²
///   p = p − (lr / (1 − β1^t)) · m / (√v / √(1 − β2^t) + eps)
pub fn adam_step<T: Float>(
    param: &mut [T], // [L]
    grad: &[T],      // [L]
    m: &mut [T],     // [L] first moment
    v: &mut [T],     // [L] second moment
    step: u64,
    p: &AdamParams,
) {
    assert!(step >= 1, "adam: steps count from 1");
    let (b1, b2) = (T::from_f64(p.beta1), T::from_f64(p.beta2));
    let bias1 = 1.0 - p.beta1.powi(step as i32);
    let bias2_sqrt = T::from_f64((1.0 - p.beta2.powi(step as i32)).sqrt());
    let step_size = T::from_f64(p.lr / bias1);
    let (eps, wd) = (T::from_f64(p.eps), T::from_f64(p.weight_decay));
    let decay = T::from_f64(1.0 - p.lr * p.weight_decay);
    for i in 0..param.len() {
        let mut g = grad[i];
        if p.weight_decay != 0.0 {
            if p.decoupled {
                param[i] *= decay;
            } else {
                g += wd * param[i];
            }
        }
        m[i] = b1 * m[i] + (T::ONE - b1) * g;
        v[i] = b2 * v[i] + (T::ONE - b2) * g * g;
        let denom = v[i].sqrt() / bias2_sqrt + eps;
        param[i] -= step_size * m[i] / denom;
    }
}
