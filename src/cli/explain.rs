//! `ria explain`: reasons, actions and attention pictures for images, and an HTML report.

use crate::audit::{audit, AuditConfig, AuditInputs};
use crate::data::bddoia::{load_named_split, MissingImages, SplitMode};
use crate::error::{Error, Result};
use crate::explain::{action_text, write_report, Item, ReportConfig};
use crate::models::RiaModel;
use std::path::PathBuf;

/// The shipped demo weights: `weights/demo.safetensors` here, or in the source tree.
pub fn default_weights() -> PathBuf {
    shipped("demo.safetensors")
}

/// A file of `weights/`: here, or in the source tree.
pub fn shipped(name: &str) -> PathBuf {
    let local = PathBuf::from("weights").join(name);
    if local.exists() {
        return local;
    }
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("weights").join(name)
}

/// Reasons, actions and per-word attention pictures for images, with an HTML report.
#[derive(clap::Args, Debug)]
pub struct ExplainArgs {
    /// A ria checkpoint (default: the shipped weights/demo.safetensors).
    #[arg(long)]
    pub weights: Option<PathBuf>,
    /// Labelled images from a data set folder, marked right or wrong and audited in the report.
    #[arg(long)]
    pub data: Option<PathBuf>,
    /// With --data: the split the frames come from (train, val or test).
    #[arg(long, default_value = "test")]
    pub split: String,
    /// With --data: how many of the split's frames, from its first.
    #[arg(long, default_value_t = 12)]
    pub count: usize,
    /// Where the figures and report.html go.
    #[arg(long, default_value = "explain")]
    pub out: PathBuf,
    /// Replace what --out holds.
    #[arg(long)]
    pub force: bool,
    /// Beam width (1: greedy decoding).
    #[arg(long, default_value_t = 1, value_parser = super::positive)]
    pub beam: usize,
    /// What the maps show: attention (the model's own), gradcam, input-x-gradient or
    /// integrated-gradients (post-hoc, per word, with the same overlays).
    #[arg(long, default_value = "attention", value_parser = crate::attribution::Method::parse)]
    pub method: crate::attribution::Method,
    /// Image files (JPEG or PNG).
    pub images: Vec<PathBuf>,
}

pub fn run(args: &ExplainArgs) -> Result<()> {
    let weights = args.weights.clone().unwrap_or_else(default_weights);
    if args.images.is_empty() && args.data.is_none() {
        return Err(Error::new("nothing to explain: name image files, or --data DIR (with --split and --count)"));
    }
    if args.out.join("report.html").exists() && !args.force {
        return Err(Error::new(format!(
            "{} exists: pass --force to overwrite it",
            args.out.join("report.html").display()
        )));
    }
    let (model, mut store) = RiaModel::load(&weights)?;
    let vocab = model.vocabulary()?;
    let familiarity = crate::familiarity::Familiarity::of_checkpoint(&RiaModel::checkpoint_file(&weights)?)?;
    if familiarity.is_none() {
        eprintln!(
            "note: {} holds no statistics of its training frames, so whether an image is like them is not checked",
            weights.display()
        );
    }
    let mut items: Vec<Item> = args.images.iter().map(|p| Item { image: p.clone(), ..Item::default() }).collect();
    let mut labelled = match &args.data {
        Some(data) => {
            load_named_split(data, &args.split, SplitMode::Official, 2022, vocab.set, false, MissingImages::Skip)?
                .samples
        }
        None => Vec::new(),
    };
    labelled.truncate(args.count);
    items.extend(labelled.iter().map(|s| Item {
        image: s.image.clone(),
        truth: Some(s.reasons.clone()),
        mask: s.mask.clone(),
    }));
    // The labelled images are audited: the report opens with the audit's figures.
    let audited = if labelled.is_empty() {
        None
    } else {
        let scenes = match &args.data {
            Some(data) => crate::data::synthetic::load_scenes(data)?,
            None => None,
        };
        let inputs = AuditInputs {
            scenes: scenes.as_ref(),
            data: args.data.as_deref(),
            familiarity: familiarity.as_ref(),
            ..AuditInputs::default()
        };
        Some(audit(&model, &mut store, &labelled, &vocab, &AuditConfig::default(), inputs)?)
    };
    let cfg = ReportConfig {
        out: args.out.clone(),
        title: if args.method == crate::attribution::Method::Attention {
            format!("ria: explanations by {}", weights.display())
        } else {
            format!("ria: explanations by {}, maps by {}", weights.display(), args.method.flag())
        },
        beam: args.beam,
        method: args.method,
        familiarity,
        ..ReportConfig::default()
    };
    let (path, done) = write_report(&model, &mut store, &vocab, &items, audited.as_ref(), &cfg)?;
    for e in &done {
        let sentence = if e.sentence.is_empty() { "(no reason)" } else { &e.sentence };
        if let Some(w) = &e.warning {
            println!("{}: {w}", e.image.display());
        }
        println!("{}: {sentence} → {}", e.image.display(), action_text(&vocab, &e.actions));
        if let Some(odd) = e.odd_phrases() {
            println!("{}: {odd}", e.image.display());
        }
    }
    println!("report: {}", path.display());
    Ok(())
}
