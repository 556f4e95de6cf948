//! `ria explain`: reasons, actions and attention pictures for images, and an HTML report.

use crate::audit::{audit, AuditConfig, AuditReport};
use crate::cli::eval::samples;
use crate::data::bddoia::SplitMode;
use crate::error::{Error, Result};
use crate::explain::html::{report, ReportParts};
use crate::explain::{action_text, explain, Item};
use crate::models::RiaModel;
use std::path::{Path, PathBuf};

/// The shipped demo weights: `weights/demo.safetensors` here, or in the source tree.
pub fn default_weights() -> PathBuf {
    let local = PathBuf::from("weights/demo.safetensors");
    if local.exists() {
        return local;
    }
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("weights/demo.safetensors")
}

/// What to explain and where the report goes.
#[derive(Clone, Debug, Default)]
pub struct ExplainOptions {
    /// A checkpoint; the shipped demo weights when `None`.
    pub weights: Option<PathBuf>,
    pub images: Vec<PathBuf>,
    /// Labelled images from a data set folder: `count` of its `split`.
    pub data: Option<PathBuf>,
    pub split: String,
    pub count: usize,
    pub out: PathBuf,
    pub force: bool,
    pub beam: usize,
    /// Trusted HTML put at the top of the report.
    pub summary_html: String,
    /// Training curves, copied into the report folder.
    pub curves: Option<PathBuf>,
    /// An audit already made (of a larger set); otherwise labelled images are audited here.
    pub audit: Option<AuditReport>,
}

/// Explains, writes the figures and `report.html` into `out`; returns the report's path.
pub fn run(opts: &ExplainOptions) -> Result<PathBuf> {
    let weights = opts.weights.clone().unwrap_or_else(default_weights);
    if opts.beam == 0 {
        return Err(Error::new("--beam must be at least 1 (1 decodes greedily)"));
    }
    if opts.images.is_empty() && opts.data.is_none() {
        return Err(Error::new("nothing to explain: name image files, or --data DIR (with --split and --count)"));
    }
    let report_path = opts.out.join("report.html");
    if report_path.exists() && !opts.force {
        return Err(Error::new(format!("{} exists: pass --force to overwrite it", report_path.display())));
    }
    let (model, mut store) = RiaModel::load(&weights)?;
    let vocab = model.vocabulary()?;
    let mut items: Vec<Item> = opts.images.iter().map(|p| Item { image: p.clone(), ..Item::default() }).collect();
    let labelled = match &opts.data {
        Some(data) => {
            let mut set = samples(data, &opts.split, SplitMode::Official, 2022, &vocab)?;
            set.truncate(opts.count);
            set
        }
        None => Vec::new(),
    };
    items.extend(labelled.iter().map(|s| Item {
        image: s.image.clone(),
        truth: Some(s.reasons.clone()),
        mask: s.mask.clone(),
    }));
    let own_audit = match (&opts.audit, labelled.is_empty()) {
        (None, false) => Some(audit(&model, &mut store, &labelled, &vocab, &AuditConfig::default())?),
        _ => None,
    };
    let audited = opts.audit.as_ref().or(own_audit.as_ref());
    let done = explain(&model, &mut store, &vocab, &items, &opts.out, opts.beam, audited)?;
    for e in &done {
        let sentence = if e.sentence.is_empty() { "(no reason)" } else { &e.sentence };
        println!("{}: {sentence} → {}", e.image.display(), action_text(&vocab, &e.actions));
    }
    let curves = match &opts.curves {
        Some(path) => Some(copy_into(path, &opts.out, "curves.png")?),
        None => None,
    };
    let title = format!("ria: explanations by {}", weights.display());
    let parts =
        ReportParts { title: &title, summary_html: &opts.summary_html, audit: audited, curves: curves.as_deref() };
    crate::io::write_atomic(&report_path, report(&parts, &done, &vocab).as_bytes())?;
    println!("report: {}", report_path.display());
    Ok(report_path)
}

/// Copies a file into the report folder under `name` (the report links nothing outside it).
fn copy_into(path: &Path, folder: &Path, name: &str) -> Result<String> {
    let bytes = std::fs::read(path).map_err(|e| Error::new(format!("{}: {e}", path.display())))?;
    crate::io::write_atomic(&folder.join(name), &bytes)?;
    Ok(name.to_string())
}
