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

#[cfg(test)]
mod tests {
    use super::*;

    /// Two steps from p = 1 with gradients 0.5 then −0.25, worked by hand. Step 1 of
    /// Adam (lr 0.1, β 0.9/0.999, eps 1e-8): m = 0.05, v = 0.00025, the bias corrections
    /// 0.1 and √0.001, so p = 1 − (0.1/0.1)·0.05 / (√0.00025/√0.001 + 1e-8)
    /// = 1 − 0.05/(0.5 + 1e-8) = 0.900000002. Step 2: m = 0.02, v = 0.00031225,
    /// p = 0.900000002 − (0.1/0.19)·0.02 / (√0.00031225/√0.001999 + 1e-8).
    #[test]
    fn adam_and_adamw_steps_are_the_worked_numbers() {
        let run = |wd: f64, decoupled: bool| {
            let p = AdamParams { lr: 0.1, beta1: 0.9, beta2: 0.999, eps: 1e-8, weight_decay: wd, decoupled };
            let (mut param, mut m, mut v) = (vec![1.0f64], vec![0.0], vec![0.0]);
            let mut out = Vec::new();
            for (t, g) in [0.5, -0.25].into_iter().enumerate() {
                adam_step(&mut param, &[g], &mut m, &mut v, t as u64 + 1, &p);
                out.push(param[0]);
            }
            out
        };
        let close = |a: &[f64], b: [f64; 2]| a.iter().zip(b).all(|(x, y)| (x - y).abs() <= 1e-14 * y.abs());
        let second = 0.900000002 - (0.1 / 0.19) * 0.02 / (0.00031225f64.sqrt() / 0.001999f64.sqrt() + 1e-8);
        assert!(close(&run(0.0, false), [0.900000002, second]), "{:?}", run(0.0, false));
        // Adam's L2 (g + 0.1·p) and AdamW's decoupled decay (p·(1 − 0.1·0.1) first).
        assert!(close(&run(0.1, false), [0.9000000016666666, 0.8544413674617625]), "{:?}", run(0.1, false));
        assert!(close(&run(0.1, true), [0.890000002, 0.8544662986878463]), "{:?}", run(0.1, true));
    }

    /// SGD with momentum 0.9 and weight decay 0.01 from p = 1: step 1 d = 0.5 + 0.01 =
    /// 0.51, p = 1 − 0.051 = 0.949; step 2 d = −0.25 + 0.00949, buf = 0.9·0.51 + d =
    /// 0.21899, p = 0.949 − 0.021899 = 0.927101… (Nesterov: d + 0.9·buf each step).
    #[test]
    fn sgd_steps_are_the_worked_numbers() {
        let run = |nesterov: bool| {
            let p = SgdParams { lr: 0.1, momentum: 0.9, dampening: 0.0, weight_decay: 0.01, nesterov };
            let (mut param, mut buf) = (vec![1.0f64], vec![0.0]);
            [0.5, -0.25]
                .into_iter()
                .enumerate()
                .map(|(t, g)| {
                    sgd_step(&mut param, &[g], &mut buf, t == 0, &p);
                    param[0]
                })
                .collect::<Vec<_>>()
        };
        let close = |a: Vec<f64>, b: [f64; 2]| a.iter().zip(b).all(|(x, y)| (x - y).abs() <= 1e-14);
        assert!(close(run(false), [0.949, 0.949 - 0.1 * (0.9 * 0.51 + (-0.25 + 0.00949))]), "{:?}", run(false));
        assert!(close(run(true), [0.9031, 0.90757411]), "{:?}", run(true));
    }
}
