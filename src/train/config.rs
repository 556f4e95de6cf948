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

/// Every setting of a training run, and the flags of `ria train` that set them: each
/// flag is its setting's name (`--batch-size` is `batch_size`), its help the setting's
/// doc line, its default the setting's default (the authors' prototype: MobileNetV2 …
/// ResNet50, SGD lr 1e-3, momentum 0.9, weight decay 5e-4, batch 10, 15 epochs;
/// d = d_e = 128; 180×320 frames). The defaults are written once, here, for clap; serde
/// and `Default` read them from clap.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, clap::Args)]
#[serde(default, deny_unknown_fields)]
pub struct TrainConfig {
    /// A data set folder in BDD-OIA's layout (required).
    #[arg(long, default_value = "", hide_default_value = true, value_parser = clap::builder::TypedValueParser::map(clap::builder::OsStringValueParser::new(), PathBuf::from))]
    pub data: PathBuf,
    /// The run folder.
    #[arg(long, default_value = "runs/ria")]
    pub out: PathBuf,
    /// The encoder: mobilenet_v2 or resnet50.
    #[arg(long, default_value = "mobilenet_v2")]
    pub arch: String,
    /// The encoder's width: MobileNetV2's multiplier in (0, 4], or ResNet's stem channels
    /// [default: torchvision's, 1.0 and 64].
    #[arg(long, allow_hyphen_values = true, value_parser = crate::parse::finite)]
    pub width: Option<f64>,
    /// At most this many blocks per stage (small models for tests and the demo)
    /// [default: torchvision's].
    #[arg(long, allow_hyphen_values = true)]
    pub depth: Option<usize>,
    /// The input gate of eq. 5.
    #[arg(long)]
    pub gate: bool,
    /// Train the decoder only: the encoder is fixed (eval-mode batch norm) and its
    /// features are computed once and cached on disk.
    #[arg(long)]
    pub freeze_encoder: bool,
    /// Initial weights: a ria checkpoint, or a torchvision backbone for the encoder.
    #[arg(long)]
    pub weights: Option<PathBuf>,
    /// Frame height in pixels (the flag --size HEIGHTxWIDTH sets both sides).
    #[arg(skip = 180usize)]
    pub image_h: usize,
    /// Frame width in pixels.
    #[arg(skip = 320usize)]
    pub image_w: usize,
    /// d, the LSTM's hidden size and the regions' projected size.
    #[arg(long, allow_hyphen_values = true, default_value_t = 128, value_parser = crate::parse::positive)]
    pub hidden: usize,
    /// d_e, the word embedding size.
    #[arg(long, allow_hyphen_values = true, default_value_t = 128, value_parser = crate::parse::positive)]
    pub embed: usize,
    /// The reason set: six (the paper's) or twenty_one (BDD-OIA's).
    #[arg(long, default_value = "six", value_parser = crate::parse::serde_name::<ReasonSet>)]
    pub reasons: ReasonSet,
    /// official (BDD-OIA's files) or seeded (80/20 of the training frames).
    #[arg(long, default_value = "official", value_parser = crate::parse::serde_name::<SplitMode>)]
    pub split: SplitMode,
    /// Passes over the training frames.
    #[arg(long, default_value_t = 15, value_parser = crate::parse::positive, allow_hyphen_values = true)]
    pub epochs: usize,
    /// Frames per optimizer step (the global batch over all ranks).
    #[arg(long, default_value_t = 10, value_parser = crate::parse::positive, allow_hyphen_values = true)]
    pub batch_size: usize,
    /// sgd, adam or adamw.
    #[arg(long, default_value = "sgd", value_parser = crate::parse::serde_name::<OptimizerKind>)]
    pub optimizer: OptimizerKind,
    /// The learning rate.
    #[arg(long, default_value_t = 1e-3, allow_hyphen_values = true, value_parser = crate::parse::finite)]
    pub lr: f64,
    /// SGD's momentum (Adam's β₁), in [0, 1).
    #[arg(long, allow_hyphen_values = true, default_value_t = 0.9, value_parser = crate::parse::finite)]
    pub momentum: f64,
    /// L2 weight decay (AdamW: decoupled).
    #[arg(long, allow_hyphen_values = true, default_value_t = 5e-4, value_parser = crate::parse::finite)]
    pub weight_decay: f64,
    /// Clip gradients to this global L2 norm (0: no clipping).
    #[arg(long, allow_hyphen_values = true, default_value_t = 5.0, value_parser = crate::parse::finite)]
    pub clip: f64,
    /// The learning-rate schedule: none, step (lr · gamma every step_size epochs) or
    /// plateau (lr · gamma after patience epochs without a lower validation loss).
    #[arg(long, default_value = "none", value_parser = crate::parse::serde_name::<ScheduleKind>)]
    pub schedule: ScheduleKind,
    /// step: epochs between cuts.
    #[arg(long, allow_hyphen_values = true, default_value_t = 5, value_parser = crate::parse::positive)]
    pub step_size: usize,
    /// The schedule's factor at each cut, in (0, 1).
    #[arg(long, allow_hyphen_values = true, default_value_t = 0.1, value_parser = crate::parse::finite)]
    pub gamma: f64,
    /// plateau: epochs without a lower validation loss before a cut.
    #[arg(long, allow_hyphen_values = true, default_value_t = 2)]
    pub patience: usize,
    /// λ of Show, Attend and Tell's doubly stochastic attention penalty
    /// λ Σ_s (1 − Σ_t α_ts)² (0: off).
    #[arg(long, allow_hyphen_values = true, default_value_t = 0.0, value_parser = crate::parse::finite)]
    pub attention_reg: f64,
    /// λ of attention supervision with the reason masks (Liu et al. 2017):
    /// λ Σ_t −Σ_s β_ts log α_ts over each reason's words, β its mask pooled to the
    /// feature grid (0: off; needs masks).
    #[arg(long, allow_hyphen_values = true, default_value_t = 0.0, value_parser = crate::parse::finite)]
    pub attention_supervision: f64,
    /// The LSTM's first state: mean (from the mean region, the paper) or zeros.
    #[arg(long, default_value = "mean", value_parser = crate::parse::serde_name::<InitState>)]
    pub init_state: InitState,
    /// The encoder's output stride: 32 (torchvision's backbones) or 16 (the last stage
    /// dilated: twice the feature map's resolution each way).
    #[arg(long, allow_hyphen_values = true, default_value_t = 32)]
    pub feature_stride: usize,
    /// Count the padding after `<EOS>` in the loss (the paper's literal fixed-length setup).
    #[arg(long)]
    pub include_padding: bool,
    /// Seeds the initialization, the shuffles and dropout.
    #[arg(long, allow_hyphen_values = true, default_value_t = 2022)]
    pub seed: u64,
    /// Train on at most this many frames (the first, in the split's order) [default: all].
    #[arg(long, allow_hyphen_values = true, value_parser = crate::parse::positive)]
    pub max_train: Option<usize>,
    /// Validate on at most this many frames each epoch [default: all].
    #[arg(long, allow_hyphen_values = true, value_parser = crate::parse::positive)]
    pub max_val: Option<usize>,
    /// Fail on a listed image that is missing instead of skipping it.
    #[arg(long)]
    pub strict_images: bool,
    /// Train on labels permuted among the training frames (each frame gets another's
    /// reasons, actions and reason masks, by the seed): the data randomization check of
    /// ria audit --sanity-label-randomized (Adebayo et al. 2018). Validation keeps its
    /// true labels.
    #[arg(long)]
    pub permute_labels: bool,
    /// Keep each counterfactual twin (ria generate --twins) in the batch of the frame it
    /// was made from, so that a reason's presence must come from its cause.
    #[arg(long)]
    pub pair_twins: bool,
    /// Overwrite a run folder that holds anything.
    #[arg(long)]
    pub force: bool,
    /// Data-parallel runs: batch norm with the statistics of all ranks' frames
    /// (torch.nn.SyncBatchNorm) instead of each rank's own (DistributedDataParallel's).
    #[arg(long)]
    pub sync_batchnorm: bool,
    /// Also checkpoint every this many steps (0: at the end of each epoch and on
    /// Ctrl-C only).
    #[arg(long, allow_hyphen_values = true, default_value_t = 0)]
    pub checkpoint_every: usize,
}

impl Default for TrainConfig {
    /// The defaults of the flags above.
    fn default() -> Self {
        #[derive(clap::Parser)]
        struct Defaults {
            #[command(flatten)]
            cfg: TrainConfig,
        }
        <Defaults as clap::Parser>::try_parse_from(["ria"]).expect("the settings' defaults parse").cfg
    }
}

impl TrainConfig {
    /// The settings of a job, merged in one place: the defaults, then the JSON file's
    /// settings (every field optional, unknown names refused), then `flags` (a JSON
    /// object of the settings given on the command line, by the same names).
    pub fn merge(file: Option<&Path>, flags: serde_json::Value) -> Result<TrainConfig> {
        match file {
            Some(path) => {
                let text = std::fs::read_to_string(path).map_err(|e| Error::new(format!("{}: {e}", path.display())))?;
                Self::merge_text(Some(&text), &path.display().to_string(), flags)
            }
            None => Self::merge_text(None, "the settings", flags),
        }
    }

    /// [`TrainConfig::merge`] with the file's text held in memory (`source` names it in
    /// errors): what the configuration fuzz target drives.
    pub fn merge_text(text: Option<&str>, source: &str, flags: serde_json::Value) -> Result<TrainConfig> {
        let mut settings = match text {
            Some(text) => {
                serde_json::from_str::<serde_json::Value>(text).map_err(|e| Error::new(format!("{source}: {e}")))?
            }
            None => serde_json::json!({}),
        };
        let source = source.to_string();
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

/// The model a training configuration describes.
pub fn model_config(cfg: &TrainConfig) -> Result<crate::models::ModelConfig> {
    use crate::data::reasons::Vocabulary;
    use crate::models::{EncoderConfig, ModelConfig};
    Ok(ModelConfig {
        encoder: EncoderConfig::from_arch_with_stride(&cfg.arch, cfg.width, cfg.depth, cfg.feature_stride)?,
        hidden: cfg.hidden,
        embed: cfg.embed,
        gate: cfg.gate,
        init_state: cfg.init_state,
        tokens: Vocabulary::new(cfg.reasons).tokens,
        image_h: cfg.image_h,
        image_w: cfg.image_w,
    })
}
