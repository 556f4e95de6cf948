//! Explanations a person reads: for each image, the generated reasons, the actions they
//! imply, a picture of where each word looked, and one of where each reason looked
//! (with its mask and what the audit found); one self-contained HTML report for a run.

pub mod audit_html;
pub mod figure;
pub mod html;
mod markup;

use crate::attribution::{word_maps, Method};
use crate::audit::{generated_reasons, AuditReport, ReasonAudit};
use crate::data::image::{load_rgb, to_tensor};
use crate::data::masks::{mask_bit, ReasonMasks};
use crate::data::reasons::Vocabulary;
use crate::describe::{DescribeOptions, Explanation};
use crate::error::{Error, Result};
use crate::eval::grounding::ground;
use crate::familiarity::Familiarity;
use crate::models::decode::Sentence;
use crate::models::RiaModel;
use crate::params::ParamStore;
use crate::pool::BufferPool;
use crate::tape::Tape;
use crate::tensor::Tensor;
use figure::{reasons_figure, titled_reasons, with_warning, words_figure, ReasonTile};
use std::path::{Path, PathBuf};

/// Points of integrated gradients' path when a report draws them.
pub const IG_STEPS: usize = 32;

/// An image to explain, with its labels and reason masks when known.
#[derive(Clone, Debug, Default)]
pub struct Item {
    pub image: PathBuf,
    pub truth: Option<Vec<bool>>,
    pub mask: Option<PathBuf>,
}

/// One explained image.
#[derive(Clone, Debug)]
pub struct Explained {
    pub image: PathBuf,
    pub sentence: String,
    pub reasons: Vec<bool>,
    pub actions: Vec<bool>,
    /// The labelled reasons, when known.
    pub truth: Option<Vec<bool>>,
    /// The figures' file names inside the output folder: per word, and per reason.
    pub figure: String,
    pub reasons_figure: String,
    /// Said when the image is unlike the training frames (`crate::familiarity`).
    pub warning: Option<String>,
    /// Pieces of the sentence that are no reason, and reasons it writes again.
    pub malformed: Vec<String>,
    pub repeated: Vec<String>,
}

impl Explained {
    /// What the sentence holds besides its reasons, in words ("not a reason: …",
    /// "repeated: …"), or None.
    pub fn odd_phrases(&self) -> Option<String> {
        let quoted = |v: &[String]| v.iter().map(|p| format!("\"{p}\"")).collect::<Vec<_>>().join(", ");
        let mut parts = Vec::new();
        if !self.malformed.is_empty() {
            parts.push(format!("not a reason: {} (counted as no reason)", quoted(&self.malformed)));
        }
        if !self.repeated.is_empty() {
            parts.push(format!("repeated: {} (counted once)", quoted(&self.repeated)));
        }
        (!parts.is_empty()).then(|| parts.join("; "))
    }
}

/// Explains each image and writes `<k>_<stem>.png` (per word) and `<k>_<stem>_reasons.png`
/// (per reason) into `out`, the maps drawn by `method` (the attention, or a post-hoc
/// method's per-word maps, pooled per reason by their mean as the attention's are).
/// With an audit of these images, the reason tiles say what masking their cells did.
/// Returns what it wrote, in order.
#[allow(clippy::too_many_arguments)]
pub fn explain(
    model: &RiaModel,
    store: &mut ParamStore<f32>,
    vocab: &Vocabulary,
    items: &[Item],
    out: &Path,
    beam: usize,
    method: Method,
    audit: Option<&AuditReport>,
    familiarity: Option<&Familiarity>,
) -> Result<Vec<Explained>> {
    std::fs::create_dir_all(out).map_err(|e| Error::new(format!("{}: {e}", out.display())))?;
    let opts = DescribeOptions { beam, ..DescribeOptions::default() };
    let mut done = Vec::new();
    let mut pool = BufferPool::for_inference();
    for (k, item) in items.iter().enumerate() {
        let cfg = &model.cfg;
        let rgb = load_rgb(&item.image)?;
        let x = to_tensor(&rgb, cfg.image_h, cfg.image_w);
        let frame = Tensor::from_vec([1, 3, cfg.image_h, cfg.image_w], x.data);
        let mut explanation = {
            let mut tape = Tape::inference(store);
            tape.set_pool(pool.hand_over());
            let v = tape.input(frame.clone());
            let e = model.describe(&mut tape, v, vocab, &opts).remove(0);
            pool = tape.into_pool();
            e
        };
        // Both checks on the model's own explanation, before any post-hoc maps replace
        // its attention.
        let seed = crate::stability::seed_of(&item.image);
        let warning = crate::stability::warnings(
            model,
            store,
            vocab,
            familiarity,
            &frame,
            std::slice::from_ref(&explanation),
            &[seed],
        )
        .remove(0);
        if method != Method::Attention {
            explanation.sentence.attention = word_maps(model, store, &frame, &explanation.sentence, method, IG_STEPS);
        }
        let audit = audit.filter(|_| method == Method::Attention);
        done.push(draw_explanation(model, vocab, item, &rgb, explanation, (k, warning), out, audit)?);
    }
    Ok(done)
}

/// Writes the two figures of image `k`, each with its warning drawn above it (a figure
/// shared alone still carries it).
#[allow(clippy::too_many_arguments)]
fn draw_explanation(
    model: &RiaModel,
    vocab: &Vocabulary,
    item: &Item,
    rgb: &image::RgbImage,
    e: Explanation,
    (k, warning): (usize, Option<String>),
    out: &Path,
    audit: Option<&AuditReport>,
) -> Result<Explained> {
    let (cfg, grid) = (&model.cfg, model.cfg.feature_size());
    // Small frames are shown enlarged, with text to match, so the figures can be read.
    let zoom = (448 / cfg.image_w).clamp(1, 4);
    let (w, h) = ((cfg.image_w * zoom) as u32, (cfg.image_h * zoom) as u32);
    let shown = image::imageops::resize(rgb, w, h, image::imageops::FilterType::Triangle);
    let stem = item.image.file_stem().map(|s| s.to_string_lossy().into_owned()).unwrap_or_else(|| format!("image{k}"));
    let words: Vec<String> = e
        .sentence
        .tokens
        .iter()
        .map(|&t| if t == vocab.delimiter() { ";".to_string() } else { vocab.tokens[t].clone() })
        .collect();
    let text = if e.text.is_empty() { "(no reason)" } else { &e.text };
    let caption = format!("{text} → {}", action_text(vocab, &e.actions));
    let name = format!("{k:04}_{stem}.png");
    let warned = |figure: image::RgbImage| match &warning {
        Some(w) => with_warning(&figure, w, zoom),
        None => figure,
    };
    let words_png = words_figure(&shown, &words, &e.sentence.attention, grid, &caption, zoom);
    write_png(&out.join(&name), &warned(words_png))?;
    let file_name = item.image.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default();
    let audited = audit.and_then(|a| a.per_image.iter().find(|i| i.file_name == file_name)).map(|a| &a.reasons[..]);
    let masks = item.mask.as_deref().map(ReasonMasks::load).transpose()?;
    let reasons_name = format!("{k:04}_{stem}_reasons.png");
    let tiles = reason_tiles(vocab, &e.sentence, item, masks.as_ref(), audited, grid, (&shown, zoom));
    write_png(&out.join(&reasons_name), &warned(tiles))?;
    Ok(Explained {
        image: item.image.clone(),
        sentence: e.text,
        reasons: e.reasons,
        actions: e.actions,
        truth: item.truth.clone(),
        figure: name,
        reasons_figure: reasons_name,
        warning,
        malformed: e.malformed,
        repeated: e.repeated,
    })
}

/// Where a report goes and what heads it.
#[derive(Clone, Debug, Default)]
pub struct ReportConfig {
    /// The report folder: `report.html` and every figure it shows.
    pub out: PathBuf,
    pub title: String,
    /// Trusted HTML (ria's own summary of an evaluation) under the title.
    pub summary_html: String,
    /// Training curves, copied into the report folder.
    pub curves: Option<PathBuf>,
    /// 1: greedy decoding; k > 1: beam search of width k.
    pub beam: usize,
    /// What the figures draw: the attention (the default) or a post-hoc method's maps.
    pub method: Method,
    /// The checkpoint's statistics of its training frames, when it holds them: each
    /// image unlike them gets a warning.
    pub familiarity: Option<Familiarity>,
}

/// Explains `items` and writes the self-contained report (figures, curves, the audit's
/// figures when given) into `cfg.out`; returns the path of `report.html` and what was
/// explained.
pub fn write_report(
    model: &RiaModel,
    store: &mut ParamStore<f32>,
    vocab: &Vocabulary,
    items: &[Item],
    audit: Option<&AuditReport>,
    cfg: &ReportConfig,
) -> Result<(PathBuf, Vec<Explained>)> {
    let familiarity = cfg.familiarity.as_ref();
    let done = explain(model, store, vocab, items, &cfg.out, cfg.beam.max(1), cfg.method, audit, familiarity)?;
    let curves = match &cfg.curves {
        Some(path) => {
            let bytes = std::fs::read(path).map_err(|e| Error::new(format!("{}: {e}", path.display())))?;
            crate::io::write_atomic(&cfg.out.join("curves.png"), &bytes)?;
            Some("curves.png")
        }
        None => None,
    };
    let audit_figures = match audit {
        Some(a) => draw_audit_figures(model, vocab, a, &cfg.out)?,
        None => audit_html::AuditFigures::default(),
    };
    let parts = html::ReportParts {
        title: &cfg.title,
        summary_html: &cfg.summary_html,
        audit,
        curves,
        audit_figures: &audit_figures,
    };
    let path = cfg.out.join("report.html");
    crate::io::write_atomic(&path, html::report(&parts, &done, vocab).as_bytes())?;
    Ok((path, done))
}

/// The audit's figures for the report: each shown counterfactual beside its frame (the
/// generated reasons' pooled attention and masks on each), and the sanity checks'
/// similarity by stage against the reference band.
fn draw_audit_figures(
    model: &RiaModel,
    vocab: &Vocabulary,
    audit: &AuditReport,
    out: &Path,
) -> Result<audit_html::AuditFigures> {
    let (cfg, grid) = (&model.cfg, model.cfg.feature_size());
    let mut figures = audit_html::AuditFigures::default();
    for (k, c) in audit.shown_counterfactuals.iter().enumerate() {
        let frame = to_model_size(&load_rgb(&c.image)?, cfg.image_h, cfg.image_w);
        let edited = to_model_size(&crate::data::synthetic::frame_rgb(&c.scene)?, cfg.image_h, cfg.image_w);
        let masks = c.mask.as_deref().map(ReasonMasks::load).transpose()?;
        let canvas = c.scene.masks();
        let edited_masks = ReasonMasks { width: canvas.width, height: canvas.height, bits: canvas.bits };
        let original = Item { image: c.image.clone(), truth: Some(c.truth.clone()), mask: c.mask.clone() };
        let twin = Item { image: c.image.clone(), truth: Some(c.scene.reasons().to_vec()), mask: None };
        let text = |t: &str| if t.is_empty() { "(no reason)".to_string() } else { t.to_string() };
        let sides = [
            (format!("the frame: {}", text(&c.original.text)), &frame, &c.original.sentence, &original, masks.as_ref()),
            (
                format!("{}: {}", c.edit.describe(), text(&c.explanation.text)),
                &edited,
                &c.explanation.sentence,
                &twin,
                Some(&edited_masks),
            ),
        ];
        let mut files = Vec::new();
        for (side, (title, img, sentence, item, masks)) in sides.into_iter().enumerate() {
            let figure = reason_tiles_drawn(vocab, sentence, item, masks, grid, |tiles| {
                titled_reasons(img, &title, tiles, grid)
            });
            let name = format!("cf_{k:02}_{}.png", ["frame", "counterfactual"][side]);
            write_png(&out.join(&name), &figure)?;
            files.push(name);
        }
        let caption = format!("{}: {}", c.file_name, c.edit.describe());
        figures.pairs.push((files[0].clone(), files[1].clone(), caption));
    }
    if let Some(s) = &audit.sanity {
        use crate::draw::plot::{plot_panels, save_png, Panel, Series};
        let rows: Vec<_> = s.randomized.iter().collect();
        let mut series = vec![Series {
            name: "randomized".into(),
            color: [0.8, 0.15, 0.1],
            points: rows.iter().enumerate().map(|(k, r)| ((k + 1) as f64, r.spearman.value)).collect(),
            band: Vec::new(),
        }];
        let n = rows.len() as f64;
        if let Some(low) = s.band_low {
            let high =
                s.references.iter().map(|r| r.spearman.ci95.map_or(r.spearman.value, |c| c[1])).fold(low, f64::max);
            series.push(Series {
                name: "reference band".into(),
                color: [0.1, 0.45, 0.8],
                points: vec![(1.0, (low + high) / 2.0), (n, (low + high) / 2.0)],
                band: vec![(low, high); 2],
            });
        }
        let panel = Panel {
            title: "Spearman with the trained model's maps, by stage".into(),
            series,
            y_range: Some((-0.5, 1.0)),
        };
        save_png(&plot_panels(&[panel], "stage"), &out.join("sanity.png"))?;
        figures.sanity_plot = Some("sanity.png".into());
    }
    Ok(figures)
}

/// An image at the model's input size, as the model sees it (before normalization).
fn to_model_size(img: &image::RgbImage, h: usize, w: usize) -> image::RgbImage {
    if (img.width() as usize, img.height() as usize) == (w, h) {
        return img.clone();
    }
    image::imageops::resize(img, w as u32, h as u32, image::imageops::FilterType::Triangle)
}

/// The actions as a person reads them.
pub fn action_text(vocab: &Vocabulary, actions: &[bool]) -> String {
    let names: Vec<&str> =
        vocab.set.action_names().into_iter().zip(actions).filter(|(_, &a)| a).map(|(n, _)| n).collect();
    if names.is_empty() {
        "no restriction".to_string()
    } else {
        names.join(", ")
    }
}

/// The per-reason figure of one image: pooled attention, mask outline, audited cells.
fn reason_tiles(
    vocab: &Vocabulary,
    sentence: &Sentence,
    item: &Item,
    masks: Option<&ReasonMasks>,
    audited: Option<&[ReasonAudit]>,
    grid: (usize, usize),
    (shown, zoom): (&image::RgbImage, usize),
) -> image::RgbImage {
    let reasons = generated_reasons(vocab, sentence);
    let tiles = tiles_of(vocab, &reasons, item, masks, audited, grid);
    reasons_figure(shown, &tiles, grid, zoom, 3)
}

/// `draw` of the tiles of a sentence's generated reasons, without audit marks.
fn reason_tiles_drawn(
    vocab: &Vocabulary,
    sentence: &Sentence,
    item: &Item,
    masks: Option<&ReasonMasks>,
    grid: (usize, usize),
    draw: impl FnOnce(&[ReasonTile<'_>]) -> image::RgbImage,
) -> image::RgbImage {
    let reasons = generated_reasons(vocab, sentence);
    draw(&tiles_of(vocab, &reasons, item, masks, None, grid))
}

/// One tile per generated reason: its pooled map, its mask, and what was measured.
fn tiles_of<'a>(
    vocab: &Vocabulary,
    reasons: &'a [crate::audit::GeneratedReason],
    item: &Item,
    masks: Option<&'a ReasonMasks>,
    audited: Option<&'a [ReasonAudit]>,
    grid: (usize, usize),
) -> Vec<ReasonTile<'a>> {
    reasons
        .iter()
        .map(|g| {
            let mask = masks.zip(mask_bit(vocab.set, g.reason)).filter(|(m, bit)| m.has(*bit));
            let phrase = vocab.set.phrases()[g.reason];
            let mut lines = vec![match &item.truth {
                Some(t) if t[g.reason] => format!("{phrase} ✓ true"),
                Some(_) => format!("{phrase} ✗ not in the label"),
                None => phrase.to_string(),
            }];
            if let Some((m, bit)) = mask {
                let (mass, hit) = ground(&g.pooled, &m.cell_shares(bit, grid.0, grid.1));
                lines.push(format!("peak on the mask {} · {:.0} % of the attention inside", mark(hit), 100.0 * mass));
            }
            let audit = audited.and_then(|a| a.iter().find(|r| r.index == g.reason));
            if let Some(a) = audit {
                lines.push(format!(
                    "masking its {} boxed cells: {} · as many random cells: {}",
                    a.attended_cells.len(),
                    if a.removed_by_masking { "reason gone" } else { "reason kept" },
                    if a.removed_by_random_cells { "gone" } else { "kept" }
                ));
            }
            ReasonTile { pooled: &g.pooled, mask, cells: audit.map_or(&[][..], |a| &a.attended_cells), lines }
        })
        .collect()
}

fn mark(ok: bool) -> &'static str {
    if ok {
        "✓"
    } else {
        "✗"
    }
}

fn write_png(path: &Path, img: &image::RgbImage) -> Result<()> {
    let mut bytes = Vec::new();
    img.write_to(&mut std::io::Cursor::new(&mut bytes), image::ImageFormat::Png)
        .map_err(|e| Error::new(format!("{}: {e}", path.display())))?;
    crate::io::write_atomic(path, &bytes)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::data::reasons::ReasonSet;
    use crate::draw::font::missing_glyphs;

    /// What a sentence holds besides its reasons is said, and nothing when it holds none.
    #[test]
    fn odd_phrases_are_said() {
        let mut e = Explained {
            image: "a.png".into(),
            sentence: String::new(),
            reasons: vec![],
            actions: vec![],
            truth: None,
            figure: String::new(),
            reasons_figure: String::new(),
            warning: None,
            malformed: vec![],
            repeated: vec![],
        };
        assert_eq!(e.odd_phrases(), None);
        e.malformed = vec!["solid line on the right lane".into()];
        e.repeated = vec!["solid line on the left".into()];
        assert_eq!(
            e.odd_phrases().unwrap(),
            "not a reason: \"solid line on the right lane\" (counted as no reason); repeated: \"solid line on the left\" (counted once)"
        );
    }

    /// Every text the figures and the curves write: the words of both vocabularies, the
    /// reasons, the actions and the fixed labels. None may fall back to '?'.
    #[test]
    fn every_glyph_the_figures_write_is_in_the_font() {
        let mut texts: Vec<String> = vec![
            "(no reason) → no restriction".into(),
            "✓ true ✗ not in the label".into(),
            "peak on the mask ✓ ✗ · 12 % of the attention inside".into(),
            "masking its 3 boxed cells: reason gone · as many random cells: kept".into(),
            "no reason generated".into(),
            "loss per epoch (training objective) validation scores (greedy decoding) epoch".into(),
            "train loss val loss val F1 val BLEU-4 0.25 1.00".into(),
        ];
        for set in [ReasonSet::Six, ReasonSet::TwentyOne] {
            let v = Vocabulary::new(set);
            texts.extend(v.tokens.iter().cloned());
            texts.extend(set.phrases().iter().map(|p| p.to_string()));
            texts.extend(set.action_names().iter().map(|a| a.to_string()));
        }
        for t in &texts {
            assert_eq!(missing_glyphs(t), Vec::<char>::new(), "in {t:?}");
        }
    }
}
