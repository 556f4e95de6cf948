//! Every setting of a training run. Read from a JSON file (`--config`), overridden by
//! command-line flags, and written to the run folder as `config.json`.

use crate::data::bddoia::SplitMode;
use crate::data::reasons::ReasonSet;
use crate::error::{Error, Result};
use crate::models::InitState;
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum OptimizerKind {
    Sgd,
    Adam,
    Adamw,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ScheduleKind {
    None,
    /// lr · gamma every `step_size` epochs.
    Step,
    /// lr · gamma after `patience` epochs without a lower validation loss.
    Plateau,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct TrainConfig {
    /// A data set folder in BDD-OIA's layout.
    pub data: PathBuf,
    /// The run folder.
    pub out: PathBuf,
    /// resnet50 or mobilenet_v2
    pub arch: String,
    /// ResNet: the stem's channels (64); MobileNetV2: the width multiplier (1.0).
    pub width: Option<f64>,
    /// At most this many blocks per stage.
    pub depth: Option<usize>,
    pub gate: bool,
    /// Train the decoder only: the encoder is fixed (eval-mode batchnorm) and its features
    /// are computed once and cached on disk.
    pub freeze_encoder: bool,
    /// Initial weights: a ria checkpoint, or a torchvision backbone for the encoder.
    pub weights: Option<PathBuf>,
    pub image_h: usize,
    pub image_w: usize,
    pub hidden: usize,
    pub embed: usize,
    pub reasons: ReasonSet,
    pub split: SplitMode,
    pub epochs: usize,
    pub batch_size: usize,
    pub optimizer: OptimizerKind,
    pub lr: f64,
    pub momentum: f64,
    pub weight_decay: f64,
    /// Clip gradients to this global norm (0: no clipping).
    pub clip: f64,
    pub schedule: ScheduleKind,
    pub step_size: usize,
    pub gamma: f64,
    pub patience: usize,
    /// λ of Show, Attend and Tell's doubly stochastic attention penalty λ Σ_s (1 − Σ_t α_ts)² (0: off).
    pub attention_reg: f64,
    /// λ of attention supervision (Liu et al. 2017): λ Σ_t −Σ_s β_ts log α_ts over the
    /// words of each reason, β its mask pooled to the feature grid (0: off; needs masks).
    pub attention_supervision: f64,
    /// The LSTM's first state: from the mean region (the paper) or zeros.
    pub init_state: InitState,
    /// The encoder's output stride: 32 (torchvision's backbones) or 16 (the last stage
    /// dilated: twice the feature map's resolution in each direction).
    pub feature_stride: usize,
    /// Count the padding after <EOS> in the loss (the paper's literal fixed-length setup).
    pub include_padding: bool,
    pub seed: u64,
    /// Use at most this many training frames (quick runs).
    pub max_train: Option<usize>,
    /// Validate on at most this many frames each epoch.
    pub max_val: Option<usize>,
    /// Fail on a listed image that is missing instead of skipping it.
    pub strict_images: bool,
    /// Train on labels permuted among the training frames (each frame gets another's
    /// reasons, actions and reason masks, by the seed): the sanity checks' data
    /// randomization (Adebayo et al. 2018). Validation keeps its true labels.
    pub permute_labels: bool,
    /// Keep each counterfactual twin (`ria generate --twins`) in the batch of the frame
    /// it was made from, so that a reason's presence must come from its cause.
    pub pair_twins: bool,
    /// Overwrite a run folder that holds anything.
    pub force: bool,
    /// Data-parallel runs: batch norm takes its statistics over all ranks' frames
    /// (torch.nn.SyncBatchNorm) instead of each rank's own (DistributedDataParallel's default).
    pub sync_batchnorm: bool,
    /// Also write the resumable checkpoint every this many steps (0: at the end of each
    /// epoch and on interruption only).
    pub checkpoint_every: usize,
}

impl Default for TrainConfig {
    /// The authors' prototype: MobileNetV2 … ResNet50, SGD lr 1e-3, momentum 0.9, weight
    /// decay 5e-4, batch 10, 15 epochs; d = d_e = 128; 180×320 frames.
    fn default() -> Self {
        TrainConfig {
            data: PathBuf::new(),
            out: PathBuf::from("runs/ria"),
            arch: "mobilenet_v2".into(),
            width: None,
            depth: None,
            gate: false,
            freeze_encoder: false,
            weights: None,
            image_h: 180,
            image_w: 320,
            hidden: 128,
            embed: 128,
            reasons: ReasonSet::Six,
            split: SplitMode::Official,
            epochs: 15,
            batch_size: 10,
            optimizer: OptimizerKind::Sgd,
            lr: 1e-3,
            momentum: 0.9,
            weight_decay: 5e-4,
            clip: 5.0,
            schedule: ScheduleKind::None,
            step_size: 5,
            gamma: 0.1,
            patience: 2,
            attention_reg: 0.0,
            attention_supervision: 0.0,
            init_state: InitState::Mean,
            feature_stride: 32,
            include_padding: false,
            seed: 2022,
            max_train: None,
            max_val: None,
            strict_images: false,
            permute_labels: false,
            pair_twins: false,
            force: false,
            sync_batchnorm: false,
            checkpoint_every: 0,
        }
    }
}

impl TrainConfig {
    /// The settings of a job, merged in one place: the defaults, then the JSON file's
    /// settings (every field optional, unknown names refused), then `flags` (a JSON
    /// object of the settings given on the command line, by the same names).
    pub fn merge(file: Option<&Path>, flags: serde_json::Value) -> Result<TrainConfig> {
        let mut settings = match file {
            Some(path) => {
                let text = std::fs::read_to_string(path).map_err(|e| Error::new(format!("{}: {e}", path.display())))?;
                serde_json::from_str::<serde_json::Value>(&text)
                    .map_err(|e| Error::new(format!("{}: {e}", path.display())))?
            }
            None => serde_json::json!({}),
        };
        let source = file.map_or("the settings".to_string(), |p| p.display().to_string());
        let Some(object) = settings.as_object_mut() else {
            return Err(Error::new(format!("{source}: expected a JSON object of settings")));
        };
        for (name, value) in flags.as_object().into_iter().flatten() {
            object.insert(name.clone(), value.clone());
        }
        serde_json::from_value(settings).map_err(|e| Error::new(format!("{source}: {e}")))
    }

    /// The settings a run folder was started with (its `config.json`).
    pub fn of_run(dir: &Path) -> Result<TrainConfig> {
        let path = dir.join("config.json");
        if !path.is_file() {
            return Err(Error::new(format!("{}: missing (is {} a run folder?)", path.display(), dir.display())));
        }
        let mut cfg = Self::merge(Some(&path), serde_json::json!({}))?;
        cfg.out = dir.to_path_buf();
        Ok(cfg)
    }

    /// Settings a run cannot work with, named.
    pub fn validate(&self) -> Result<()> {
        let positive = [
            ("--epochs", self.epochs),
            ("--batch-size", self.batch_size),
            ("--hidden", self.hidden),
            ("--embed", self.embed),
        ];
        for (flag, v) in positive {
            if v == 0 {
                return Err(Error::new(format!("{flag} must be at least 1")));
            }
        }
        if !(self.lr > 0.0 && self.lr.is_finite()) {
            return Err(Error::new(format!("--lr {}: the learning rate must be positive", self.lr)));
        }
        if !(0.0..1.0).contains(&self.momentum) {
            return Err(Error::new(format!("--momentum {}: must be in [0, 1)", self.momentum)));
        }
        for (flag, v) in [
            ("--weight-decay", self.weight_decay),
            ("--clip", self.clip),
            ("--attention-reg", self.attention_reg),
            ("--attention-supervision", self.attention_supervision),
        ] {
            if !(v >= 0.0 && v.is_finite()) {
                return Err(Error::new(format!("{flag} {v}: must be zero or positive")));
            }
        }
        if self.schedule != ScheduleKind::None && !(self.gamma > 0.0 && self.gamma < 1.0) {
            return Err(Error::new(format!("--gamma {}: a schedule's factor must be in (0, 1)", self.gamma)));
        }
        if self.image_h < 32 || self.image_w < 32 {
            return Err(Error::new(format!("--size {}x{}: each side must be at least 32", self.image_h, self.image_w)));
        }
        if self.data.as_os_str().is_empty() {
            return Err(Error::new("--data is required: a data set folder (ria generate writes one)"));
        }
        crate::models::EncoderConfig::from_arch_with_stride(&self.arch, self.width, self.depth, self.feature_stride)?;
        Ok(())
    }
}
