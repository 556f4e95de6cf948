//! Learning-rate schedules, torch.optim.lr_scheduler's StepLR and ReduceLROnPlateau.

/// lr(epoch) = base_lr · gamma^⌊epoch / step_size⌋
#[derive(Clone, Debug, PartialEq)]
pub struct StepLr {
    pub base_lr: f64,
    pub step_size: usize,
    pub gamma: f64,
}

impl StepLr {
    pub fn lr_at(&self, epoch: usize) -> f64 {
        self.base_lr * self.gamma.powi((epoch / self.step_size.max(1)) as i32)
    }
}

/// ReduceLROnPlateau in mode "min" with a relative threshold: after more than `patience`
/// epochs without a metric below best · (1 − threshold), lr ← max(lr · factor, min_lr),
/// then `cooldown` epochs pass before bad epochs count again.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct ReduceOnPlateau {
    pub factor: f64,
    pub patience: usize,
    pub threshold: f64,
    pub cooldown: usize,
    pub min_lr: f64,
    /// The best metric so far (f64::MAX before the first: finite, so it serializes).
    pub best: f64,
    pub bad_epochs: usize,
    pub cooldown_left: usize,
}

impl ReduceOnPlateau {
    /// PyTorch's defaults: factor 0.1, patience 10, threshold 1e-4, cooldown 0, min_lr 0.
    pub fn new() -> Self {
        ReduceOnPlateau {
            factor: 0.1,
            patience: 10,
            threshold: 1e-4,
            cooldown: 0,
            min_lr: 0.0,
            best: f64::MAX,
            bad_epochs: 0,
            cooldown_left: 0,
        }
    }

    /// Takes the epoch's metric and the current lr; returns the lr to use next.
    pub fn step(&mut self, metric: f64, lr: f64) -> f64 {
        if metric < self.best * (1.0 - self.threshold) {
            self.best = metric;
            self.bad_epochs = 0;
        } else {
            self.bad_epochs += 1;
        }
        if self.cooldown_left > 0 {
            self.cooldown_left -= 1;
            self.bad_epochs = 0;
        }
        if self.bad_epochs > self.patience {
            self.cooldown_left = self.cooldown;
            self.bad_epochs = 0;
            let new_lr = (lr * self.factor).max(self.min_lr);
            // PyTorch ignores changes smaller than eps = 1e-8.
            if lr - new_lr > 1e-8 {
                return new_lr;
            }
        }
        lr
    }
}

impl Default for ReduceOnPlateau {
    fn default() -> Self {
        Self::new()
    }
}
