//! Gradient clipping by global norm, torch.nn.utils.clip_grad_norm_.

use crate::params::ParamStore;
use ria_kernels::Float;

/// Scales every trainable gradient by max_norm / (‖g‖ + 1e-6) when the global L2 norm
/// ‖g‖ = √(Σ over parameters of Σ g²) exceeds max_norm. Returns ‖g‖ before clipping.
/// The sum runs in store order, in f64.
pub fn clip_grad_norm<T: Float>(store: &mut ParamStore<T>, max_norm: f64) -> f64 {
    let mut sq = 0.0f64;
    for e in store.entries().iter().filter(|e| e.requires_grad) {
        if let Some(g) = &e.grad {
            sq += g.data.iter().map(|v| v.to_f64() * v.to_f64()).sum::<f64>();
        }
    }
    let total = sq.sqrt();
    let coef = max_norm / (total + 1e-6);
    if coef < 1.0 {
        let c = T::from_f64(coef);
        for e in store.entries_mut().iter_mut().filter(|e| e.requires_grad) {
            if let Some(g) = &mut e.grad {
                g.data.iter_mut().for_each(|v| *v *= c);
            }
        }
    }
    total
}
