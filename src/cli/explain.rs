//! `ria explain`: reasons, actions and attention pictures for images, and an HTML report.

use crate::cli::eval::{samples, vocabulary_of};
use crate::data::bddoia::SplitMode;
use crate::error::{Error, Result};
use crate::explain::{explain, html::report};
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

#[allow(clippy::too_many_arguments)]
pub fn run(
    weights: Option<&Path>,
    images: &[PathBuf],
    data: Option<&Path>,
    split: &str,
    count: usize,
    out: &Path,
    force: bool,
    summary_html: &str,
    beam: usize,
) -> Result<PathBuf> {
    let weights = weights.map(Path::to_path_buf).unwrap_or_else(default_weights);
    if beam == 0 {
        return Err(Error::new("--beam must be at least 1 (1 decodes greedily)"));
    }
    if images.is_empty() && data.is_none() {
        return Err(Error::new("nothing to explain: name image files, or --data DIR (with --split and --count)"));
    }
    let report_path = out.join("report.html");
    if report_path.exists() && !force {
        return Err(Error::new(format!("{} exists: pass --force to overwrite it", report_path.display())));
    }
    let (model, mut store) = RiaModel::load(&weights)?;
    let vocab = vocabulary_of(&model)?;
    let mut items: Vec<(PathBuf, Option<Vec<bool>>)> = images.iter().map(|p| (p.clone(), None)).collect();
    if let Some(data) = data {
        for s in samples(data, split, SplitMode::Official, 2022, &vocab)?.into_iter().take(count) {
            items.push((s.image, Some(s.reasons)));
        }
    }
    let done = explain(&model, &mut store, &vocab, &items, out, beam)?;
    for e in &done {
        let acts: Vec<&str> =
            vocab.set.action_names().into_iter().zip(&e.actions).filter(|(_, &a)| a).map(|(n, _)| n).collect();
        println!(
            "{}: {} → {}",
            e.image.display(),
            if e.sentence.is_empty() { "(no reason)" } else { &e.sentence },
            if acts.is_empty() { "no restriction".to_string() } else { acts.join(", ") }
        );
    }
    let html = report(&format!("ria: explanations by {}", weights.display()), summary_html, &done, &vocab);
    crate::io::write_atomic(&report_path, html.as_bytes())?;
    println!("report: {}", report_path.display());
    Ok(report_path)
}
