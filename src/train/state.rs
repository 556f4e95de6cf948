//! What a run needs to continue exactly where it stopped, in ONE file written atomically
//! (`state.safetensors`): the weights (`weights.<name>`), the optimizer's buffers, the
//! schedule, where in which epoch it is, and the history of its metrics (JSON metadata).
//! One file, so a crash can never pair the weights of one step with the optimizer of
//! another; `model.safetensors` beside it is a copy of the weights for eval and explain.

use super::config::OptimizerKind;
use crate::error::{Error, Result};
use crate::optim::{Adam, AdamParams, ReduceOnPlateau, Sgd, SgdParams};
use crate::params::ParamStore;
use crate::tensor::Tensor;
use crate::weights::{read_metadata, read_tensors, save_tensors};
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::path::Path;

/// One epoch's numbers, as the metrics log and the plot hold them.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct EpochMetrics {
    pub epoch: usize,
    pub train_loss: f64,
    pub val_loss: f64,
    pub val_f1: f64,
    pub val_bleu4: f64,
    pub lr: f64,
    pub seconds: f64,
    pub images_per_second: f64,
    /// Data-parallel runs: each rank's compute and communication time in this epoch.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub ranks: Vec<super::parallel::RankTime>,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Progress {
    /// The epoch in progress (0-based).
    pub epoch: usize,
    /// The next batch of that epoch.
    pub batch: usize,
    /// Optimizer steps taken.
    pub step: u64,
    pub lr: f64,
    pub plateau: Option<ReduceOnPlateau>,
    /// Σ of the epoch's batch losses so far and their count (for the epoch's mean).
    pub epoch_loss_sum: f64,
    pub epoch_batches: usize,
    pub best_val_f1: f64,
    pub history: Vec<EpochMetrics>,
    /// The data the run began on (`--resume` refuses other data); absent from states
    /// written before it was kept.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub data: Option<super::fingerprint::DataFingerprint>,
}

impl Progress {
    /// A run's position before its first step.
    pub fn start(lr: f64) -> Self {
        Progress {
            epoch: 0,
            batch: 0,
            step: 0,
            lr,
            plateau: None,
            epoch_loss_sum: 0.0,
            epoch_batches: 0,
            best_val_f1: -1.0,
            history: Vec::new(),
            data: None,
        }
    }
}

/// The optimizer with its buffers.
pub enum OptimizerState {
    Sgd(Sgd<f32>),
    Adam(Adam<f32>),
}

impl OptimizerState {
    pub fn new(kind: OptimizerKind, lr: f64, momentum: f64, weight_decay: f64) -> Self {
        match kind {
            OptimizerKind::Sgd => {
                OptimizerState::Sgd(Sgd::new(SgdParams { lr, momentum, dampening: 0.0, weight_decay, nesterov: false }))
            }
            OptimizerKind::Adam | OptimizerKind::Adamw => OptimizerState::Adam(Adam::new(AdamParams {
                lr,
                beta1: 0.9,
                beta2: 0.999,
                eps: 1e-8,
                weight_decay,
                decoupled: kind == OptimizerKind::Adamw,
            })),
        }
    }
    pub fn optimizer(&mut self) -> &mut dyn crate::optim::Optimizer<f32> {
        match self {
            OptimizerState::Sgd(o) => o,
            OptimizerState::Adam(o) => o,
        }
    }

    /// The buffers as named tensors: `momentum.<param>`, or `exp_avg.<param>`,
    /// `exp_avg_sq.<param>` and the step counts in the metadata.
    fn tensors(&self, store: &ParamStore<f32>) -> (Vec<(String, Tensor<f32>)>, Vec<u64>) {
        let mut out = Vec::new();
        let as_tensor =
            |i: usize, data: &Vec<f32>| Tensor::from_vec(store.entries()[i].value.shape.clone(), data.clone());
        match self {
            OptimizerState::Sgd(o) => {
                for (i, b) in o.momentum_buffers.iter().enumerate() {
                    if let Some(b) = b {
                        out.push((format!("momentum.{}", store.entries()[i].name), as_tensor(i, b)));
                    }
                }
                (out, Vec::new())
            }
            OptimizerState::Adam(o) => {
                for (i, (m, v)) in o.first_moment.iter().zip(&o.second_moment).enumerate() {
                    if let (Some(m), Some(v)) = (m, v) {
                        out.push((format!("exp_avg.{}", store.entries()[i].name), as_tensor(i, m)));
                        out.push((format!("exp_avg_sq.{}", store.entries()[i].name), as_tensor(i, v)));
                    }
                }
                (out, o.steps.clone())
            }
        }
    }

    fn restore(
        &mut self,
        store: &ParamStore<f32>,
        tensors: &BTreeMap<String, Tensor<f32>>,
        adam_steps: &[u64],
    ) -> Result<()> {
        let n = store.len();
        let take = |prefix: &str, i: usize| {
            tensors.get(&format!("{prefix}.{}", store.entries()[i].name)).map(|t| t.data.clone())
        };
        match self {
            OptimizerState::Sgd(o) => o.momentum_buffers = (0..n).map(|i| take("momentum", i)).collect(),
            OptimizerState::Adam(o) => {
                o.first_moment = (0..n).map(|i| take("exp_avg", i)).collect();
                o.second_moment = (0..n).map(|i| take("exp_avg_sq", i)).collect();
                if adam_steps.len() != n && !adam_steps.is_empty() {
                    return Err(Error::new(format!(
                        "the saved state counts Adam steps for {} entries, the model has {n}",
                        adam_steps.len()
                    )));
                }
                o.steps = if adam_steps.is_empty() { vec![0; n] } else { adam_steps.to_vec() };
            }
        }
        Ok(())
    }
}

const PROGRESS_KEY: &str = "ria.progress";
const ADAM_STEPS_KEY: &str = "ria.adam_steps";

/// Writes the state file atomically.
pub fn save_state(path: &Path, progress: &Progress, optimizer: &OptimizerState, store: &ParamStore<f32>) -> Result<()> {
    let (mut tensors, adam_steps) = optimizer.tensors(store);
    tensors.extend(store.entries().iter().map(|e| (format!("weights.{}", e.name), e.value.clone())));
    let meta = BTreeMap::from([
        (PROGRESS_KEY.to_string(), serde_json::to_string(progress).expect("progress serializes")),
        (ADAM_STEPS_KEY.to_string(), serde_json::to_string(&adam_steps).expect("steps serialize")),
    ]);
    save_tensors(path, &tensors, &meta)
}

/// Only the progress a state file records (where the run stands, its history).
pub fn read_progress(path: &Path) -> Result<Progress> {
    let meta = read_metadata(path)?;
    let bad = |what: &str, e: String| Error::new(format!("{}: {what}: {e}", path.display()));
    serde_json::from_str(meta.get(PROGRESS_KEY).ok_or_else(|| bad(PROGRESS_KEY, "missing".into()))?)
        .map_err(|e| bad(PROGRESS_KEY, e.to_string()))
}

/// Reads the state file into the store and the optimizer; returns the progress.
pub fn load_state(path: &Path, optimizer: &mut OptimizerState, store: &mut ParamStore<f32>) -> Result<Progress> {
    let meta = read_metadata(path)?;
    let bad = |what: &str, e: String| Error::new(format!("{}: {what}: {e}", path.display()));
    let progress = read_progress(path)?;
    let steps: Vec<u64> = serde_json::from_str(meta.get(ADAM_STEPS_KEY).map_or("[]", String::as_str))
        .map_err(|e| bad(ADAM_STEPS_KEY, e.to_string()))?;
    let tensors: BTreeMap<String, Tensor<f32>> = read_tensors(path)?.into_iter().collect();
    for e in store.entries_mut() {
        let saved = tensors
            .get(&format!("weights.{}", e.name))
            .ok_or_else(|| bad("weights", format!("no weights.{}", e.name)))?;
        if saved.shape != e.value.shape {
            return Err(bad(
                "weights",
                format!("{}: shape {} saved, {} in the model", e.name, saved.shape, e.value.shape),
            ));
        }
        e.value.data.copy_from_slice(&saved.data);
    }
    optimizer.restore(store, &tensors, &steps)?;
    Ok(progress)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A store of one weight and one bias, with gradients, and a unique scratch file.
    fn store_and_path(tag: &str) -> (ParamStore<f32>, std::path::PathBuf) {
        let mut store = ParamStore::new();
        store.add_parameter("fc.weight", Tensor::from_vec([2, 3], vec![0.5, -1.0, 2.0, 0.25, 1.5, -0.75]));
        store.add_parameter("fc.bias", Tensor::from_vec([2], vec![0.1, -0.2]));
        store.add_buffer("bn.running_mean", Tensor::from_vec([2], vec![3.0, 4.0]));
        for (e, g) in store.entries_mut().iter_mut().zip([0.3f32, -0.6]) {
            if let Some(grad) = e.grad.as_mut() {
                grad.data.iter_mut().enumerate().for_each(|(i, x)| *x = g * (i as f32 + 1.0));
            }
        }
        let dir = std::env::temp_dir().join(format!("ria-state-test-{}-{tag}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        (store, dir.join("state.safetensors"))
    }

    fn progress() -> Progress {
        let mut p = Progress::start(0.01);
        (p.epoch, p.batch, p.step, p.epoch_loss_sum, p.epoch_batches, p.best_val_f1) = (3, 5, 41, 12.5, 5, 0.75);
        p.plateau = Some(ReduceOnPlateau::new());
        p
    }

    #[test]
    fn a_run_starts_before_its_first_step_with_no_best_yet() {
        let p = Progress::start(0.02);
        assert_eq!((p.epoch, p.batch, p.step, p.lr, p.epoch_batches), (0, 0, 0, 0.02, 0));
        // Any validation F1, even 0, is better than the start's: the first epoch is the best so far.
        assert!(p.best_val_f1 < 0.0);
        assert!(p.history.is_empty() && p.plateau.is_none());
    }

    #[test]
    fn the_state_round_trips_weights_optimizer_buffers_and_progress() {
        for (tag, kind) in [("sgd", OptimizerKind::Sgd), ("adam", OptimizerKind::Adam)] {
            let (mut store, path) = store_and_path(tag);
            let mut opt = OptimizerState::new(kind, 0.01, 0.9, 0.0);
            opt.optimizer().step(&mut store);
            opt.optimizer().step(&mut store);
            save_state(&path, &progress(), &opt, &store).unwrap();
            assert_eq!(read_progress(&path).unwrap(), progress());

            // A fresh model and optimizer read back every number.
            let (mut fresh, _) = store_and_path(tag);
            let mut back = OptimizerState::new(kind, 0.01, 0.9, 0.0);
            assert_eq!(load_state(&path, &mut back, &mut fresh).unwrap(), progress());
            for (a, b) in store.entries().iter().zip(fresh.entries()) {
                assert_eq!(a.value.data, b.value.data, "{tag}: {}", a.name);
            }
            match (&opt, &back) {
                (OptimizerState::Sgd(a), OptimizerState::Sgd(b)) => {
                    assert_eq!(a.momentum_buffers, b.momentum_buffers);
                    assert_eq!(a.momentum_buffers.iter().flatten().count(), 2, "the two parameters' momentum");
                }
                (OptimizerState::Adam(a), OptimizerState::Adam(b)) => {
                    assert_eq!(a.first_moment, b.first_moment);
                    assert_eq!(a.second_moment, b.second_moment);
                    assert_eq!(a.first_moment.iter().flatten().count(), 2);
                    assert_eq!(a.steps, b.steps);
                    assert!(a.steps.contains(&2), "two Adam steps: {:?}", a.steps);
                }
                _ => unreachable!(),
            }
            // The next step from the restored state is the next step of the original.
            opt.optimizer().step(&mut store);
            back.optimizer().step(&mut fresh);
            for (a, b) in store.entries().iter().zip(fresh.entries()) {
                assert_eq!(a.value.data, b.value.data, "{tag}: {} after one more step", a.name);
            }
            std::fs::remove_dir_all(path.parent().unwrap()).unwrap();
        }
    }

    #[test]
    fn a_state_for_another_model_is_refused_by_name() {
        let (store, path) = store_and_path("other");
        let opt = OptimizerState::new(OptimizerKind::Adam, 0.01, 0.9, 0.0);
        save_state(&path, &progress(), &opt, &store).unwrap();

        let mut wider = ParamStore::new();
        wider.add_parameter("fc.weight", Tensor::from_vec([2, 4], vec![0.0; 8]));
        wider.add_parameter("fc.bias", Tensor::from_vec([2], vec![0.0; 2]));
        let mut o = OptimizerState::new(OptimizerKind::Adam, 0.01, 0.9, 0.0);
        let e = load_state(&path, &mut o, &mut wider).unwrap_err().to_string();
        assert!(e.contains("fc.weight: shape") && e.contains("saved"), "{e}");

        let mut renamed = ParamStore::new();
        renamed.add_parameter("head.weight", Tensor::from_vec([2], vec![0.0; 2]));
        let e = load_state(&path, &mut o, &mut renamed).unwrap_err().to_string();
        assert!(e.contains("no weights.head.weight"), "{e}");

        // Adam's step counts for another number of entries.
        let mut steps = OptimizerState::new(OptimizerKind::Adam, 0.01, 0.9, 0.0);
        let tensors = BTreeMap::new();
        let e = steps.restore(&store, &tensors, &[1, 1]).unwrap_err().to_string();
        assert!(e.contains("Adam steps for 2 entries, the model has 3"), "{e}");
        steps.restore(&store, &tensors, &[]).unwrap();
        let OptimizerState::Adam(a) = &steps else { unreachable!() };
        assert_eq!(a.steps, vec![0, 0, 0], "no saved counts: every entry starts at step 0");
        std::fs::remove_dir_all(path.parent().unwrap()).unwrap();
    }
}
