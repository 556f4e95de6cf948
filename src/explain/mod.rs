//! Explanations a person reads: for each image, the generated reasons, the actions they
//! imply, and a picture of where each word looked; one HTML report for a run.

pub mod figure;
pub mod html;

use crate::data::image::{load_rgb, to_tensor};
use crate::data::reasons::Vocabulary;
use crate::error::{Error, Result};
use crate::models::decode::{decode_batch, DecodeConfig};
use crate::models::{Attend, RiaModel};
use crate::params::ParamStore;
use crate::tape::Tape;
use crate::tensor::Tensor;
use std::path::{Path, PathBuf};

/// One explained image.
#[derive(Clone, Debug)]
pub struct Explained {
    pub image: PathBuf,
    pub sentence: String,
    pub reasons: Vec<bool>,
    pub actions: Vec<bool>,
    /// The labelled reasons, when known.
    pub truth: Option<Vec<bool>>,
    /// The figure's file name inside the output folder.
    pub figure: String,
}

/// Explains each image (with its labels when given) and writes `<stem>.png` figures into
/// `out`. Returns what it wrote, in order.
pub fn explain(
    model: &RiaModel,
    store: &mut ParamStore<f32>,
    vocab: &Vocabulary,
    images: &[(PathBuf, Option<Vec<bool>>)],
    out: &Path,
    beam: usize,
) -> Result<Vec<Explained>> {
    std::fs::create_dir_all(out).map_err(|e| Error::new(format!("{}: {e}", out.display())))?;
    let cfg = &model.cfg;
    let (grid_h, grid_w) = cfg.feature_size();
    let decode =
        DecodeConfig { sos: vocab.sos(), eos: vocab.eos(), max_len: vocab.sentence_len() + 4, attend: Attend::Model };
    let mut done = Vec::new();
    for (k, (path, truth)) in images.iter().enumerate() {
        let rgb = load_rgb(path)?;
        let x = to_tensor(&rgb, cfg.image_h, cfg.image_w);
        let shown = image::imageops::resize(
            &rgb,
            cfg.image_w as u32,
            cfg.image_h as u32,
            image::imageops::FilterType::Triangle,
        );
        let sentence = {
            let mut tape = Tape::inference(store);
            let v = tape.input(Tensor::from_vec([1, 3, cfg.image_h, cfg.image_w], x.data));
            let regions = model.encoder.regions(&mut tape, v, false);
            decode_batch(&model.decoder, &mut tape, regions, &decode, beam).remove(0)
        };
        let parsed = vocab.decode(&sentence.tokens);
        let words: Vec<String> = sentence
            .tokens
            .iter()
            .map(|&t| if t == vocab.delimiter() { ";".to_string() } else { vocab.tokens[t].clone() })
            .collect();
        let text = vocab.sentence(&sentence.tokens);
        let actions = vocab.set.actions(&parsed.reasons);
        let action_text: Vec<&str> =
            vocab.set.action_names().into_iter().zip(&actions).filter(|(_, &a)| a).map(|(n, _)| n).collect();
        let caption = format!(
            "{} | {}",
            if text.is_empty() { "(no reason)" } else { &text },
            if action_text.is_empty() { "no restriction".to_string() } else { action_text.join(", ") }
        );
        let fig = figure::figure(&shown, &words, &sentence.attention, grid_h, grid_w, &caption);
        let stem = path.file_stem().map(|s| s.to_string_lossy().into_owned()).unwrap_or_else(|| format!("image{k}"));
        let name = format!("{k:04}_{stem}.png");
        let mut bytes = Vec::new();
        fig.write_to(&mut std::io::Cursor::new(&mut bytes), image::ImageFormat::Png)
            .map_err(|e| Error::new(format!("{name}: {e}")))?;
        crate::io::write_atomic(&out.join(&name), &bytes)?;
        done.push(Explained {
            image: path.clone(),
            sentence: text,
            reasons: parsed.reasons,
            actions,
            truth: truth.clone(),
            figure: name,
        });
    }
    Ok(done)
}
