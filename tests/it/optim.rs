//! Optimizers, clipping and schedules against updates computed by hand from
//! torch.optim's documented formulas.

use ria::optim::{clip_grad_norm, Adam, AdamParams, Optimizer, ReduceOnPlateau, Sgd, SgdParams, StepLr};
use ria::params::ParamStore;
use ria::tensor::Tensor;

/// A store with one parameter p = [1, −2] and a buffer, gradients set to `grad`.
fn store_with(grad: [f64; 2]) -> ParamStore<f64> {
    let mut s = ParamStore::new();
    let id = s.add_parameter("p", Tensor::from_vec([2], vec![1.0, -2.0]));
    s.add_buffer("b", Tensor::from_vec([1], vec![7.0]));
    s.entry_mut(id).grad.as_mut().unwrap().data = grad.to_vec();
    s
}

fn value(s: &ParamStore<f64>) -> Vec<f64> {
    s.value(s.id("p").unwrap()).data.clone()
}

fn close(a: &[f64], b: &[f64]) {
    for (x, y) in a.iter().zip(b) {
        assert!((x - y).abs() < 1e-12, "{a:?} != {b:?}");
    }
}

#[test]
fn sgd_with_momentum_and_weight_decay_matches_hand_computation() {
    let mut s = store_with([0.5, 0.25]);
    let mut opt = Sgd::with_momentum(0.1, 0.9, 0.01);
    opt.step(&mut s);
    // d = g + 0.01 p; buf = d; p -= 0.1 d
    let d1 = [0.5 + 0.01 * 1.0, 0.25 + 0.01 * -2.0];
    let p1 = [1.0 - 0.1 * d1[0], -2.0 - 0.1 * d1[1]];
    close(&value(&s), &p1);
    opt.step(&mut s);
    // d = g + 0.01 p; buf = 0.9 buf + d; p -= 0.1 buf
    let d2 = [0.5 + 0.01 * p1[0], 0.25 + 0.01 * p1[1]];
    let buf = [0.9 * d1[0] + d2[0], 0.9 * d1[1] + d2[1]];
    close(&value(&s), &[p1[0] - 0.1 * buf[0], p1[1] - 0.1 * buf[1]]);
    assert_eq!(s.value(s.id("b").unwrap()).data, vec![7.0], "a buffer was updated");
}

#[test]
fn nesterov_sgd_with_dampening_matches_hand_computation() {
    let mut s = store_with([1.0, -1.0]);
    let mut opt = Sgd::new(SgdParams { lr: 0.5, momentum: 0.5, dampening: 0.25, weight_decay: 0.0, nesterov: true });
    opt.step(&mut s);
    // first step: buf = g (no dampening), d = g + 0.5 buf = 1.5 g
    let p1 = [1.0 - 0.5 * 1.5, -2.0 + 0.5 * 1.5];
    close(&value(&s), &p1);
    opt.step(&mut s);
    // buf = 0.5 g + 0.75 g = 1.25 g;  d = g + 0.5 · 1.25 g = 1.625 g
    close(&value(&s), &[p1[0] - 0.5 * 1.625, p1[1] + 0.5 * 1.625]);
}

fn adam_reference(p: f64, grads: &[f64], lr: f64, wd: f64, decoupled: bool) -> f64 {
    let (b1, b2, eps) = (0.9f64, 0.999f64, 1e-8);
    let (mut p, mut m, mut v) = (p, 0.0, 0.0);
    for (t, &g0) in grads.iter().enumerate() {
        let t = (t + 1) as i32;
        let mut g = g0;
        if decoupled {
            p *= 1.0 - lr * wd;
        } else {
            g += wd * p;
        }
        m = b1 * m + (1.0 - b1) * g;
        v = b2 * v + (1.0 - b2) * g * g;
        let m_hat = m / (1.0 - b1.powi(t));
        let v_hat = v / (1.0 - b2.powi(t));
        p -= lr * m_hat / (v_hat.sqrt() + eps);
    }
    p
}

#[test]
fn adam_and_adamw_match_hand_computation() {
    for decoupled in [false, true] {
        let mut s = store_with([0.5, 0.25]);
        let mut opt =
            Adam::new(AdamParams { lr: 0.1, beta1: 0.9, beta2: 0.999, eps: 1e-8, weight_decay: 0.1, decoupled });
        let grads = [[0.5, 0.25], [-0.2, 0.4], [0.3, 0.3]];
        for g in &grads {
            s.entry_mut(s.id("p").unwrap()).grad.as_mut().unwrap().data = g.to_vec();
            opt.step(&mut s);
        }
        let expect = [
            adam_reference(1.0, &grads.map(|g| g[0]), 0.1, 0.1, decoupled),
            adam_reference(-2.0, &grads.map(|g| g[1]), 0.1, 0.1, decoupled),
        ];
        // PyTorch folds the bias corrections differently (lr/(1−β1^t) and √v/√(1−β2^t) + eps):
        // the same update to rounding, apart from where eps enters (≈1e-8 relative).
        for (x, y) in value(&s).iter().zip(expect) {
            assert!((x - y).abs() < 1e-9, "decoupled {decoupled}: {x} vs {y}");
        }
    }
}

#[test]
fn adam_first_step_moves_each_parameter_by_lr() {
    let mut s = store_with([0.5, -3.0]);
    Adam::plain(0.01, 0.0).step(&mut s);
    // m̂ = g, v̂ = g², so the step is lr · g / (|g| + eps): lr to within lr · eps / |g|.
    for (x, y) in value(&s).iter().zip([1.0 - 0.01, -2.0 + 0.01]) {
        assert!((x - y).abs() < 1e-9, "{x} vs {y}");
    }
}

#[test]
fn frozen_parameters_do_not_move() {
    let mut s = store_with([0.5, 0.25]);
    s.set_requires_grad("p", false);
    Sgd::with_momentum(0.1, 0.9, 0.0).step(&mut s);
    Adam::plain(0.1, 0.0).step(&mut s);
    close(&value(&s), &[1.0, -2.0]);
}

#[test]
fn clipping_scales_to_the_max_norm_and_reports_the_old_norm() {
    let mut s = store_with([3.0, 4.0]);
    let norm = clip_grad_norm(&mut s, 1.0);
    assert!((norm - 5.0).abs() < 1e-12);
    let g = &s.grad(s.id("p").unwrap()).unwrap().data;
    close(g, &[3.0 / (5.0 + 1e-6), 4.0 / (5.0 + 1e-6)]);
    // Below the limit nothing changes.
    let before = g.clone();
    assert!((clip_grad_norm(&mut s, 10.0) - 1.0).abs() < 1e-6, "the clipped norm is 1");
    close(&s.grad(s.id("p").unwrap()).unwrap().data, &before);
}

#[test]
fn step_schedule_multiplies_every_step_size_epochs() {
    let s = StepLr { base_lr: 0.1, step_size: 2, gamma: 0.5 };
    let lrs: Vec<f64> = (0..5).map(|e| s.lr_at(e)).collect();
    close(&lrs, &[0.1, 0.1, 0.05, 0.05, 0.025]);
}

#[test]
fn plateau_schedule_waits_patience_epochs_then_cuts() {
    let mut s = ReduceOnPlateau { patience: 2, factor: 0.5, ..ReduceOnPlateau::new() };
    let mut lr = 1.0;
    let mut seen = Vec::new();
    for metric in [1.0, 0.9, 0.95, 0.95, 0.95, 0.95, 0.5, 0.6, 0.6, 0.6] {
        lr = s.step(metric, lr);
        seen.push(lr);
    }
    // Bad epochs after 0.9: three in a row (> patience 2) cut at the 5th epoch; the
    // count restarts, 0.5 is a new best, then three more bad ones cut again.
    close(&seen, &[1.0, 1.0, 1.0, 1.0, 0.5, 0.5, 0.5, 0.5, 0.5, 0.25]);
}
