//! The explanation figures.
//! - `words_figure`, like the paper's Figure 5: the frame under its caption, then one tile
//!   per generated word with the attention it was written with, upsampled and blended
//!   over the frame.
//! - `reasons_figure`: one tile per generated reason with its pooled attention (the mean
//!   of its words' maps), the outline of the reason's ground-truth mask when there is one
//!   (cyan), and the cells the audit masked (white boxes), with what was found below.
//! - `with_warning`: either figure under the warning an image unlike the training frames
//!   gets, so that the figure carries it wherever it goes.

use crate::data::masks::ReasonMasks;
use crate::draw::colormap::{outline, overlay};
use crate::draw::font::{paragraph, text, wrap, LINE_HEIGHT};
use crate::draw::Canvas;
use image::RgbImage;

const INK: [f32; 3] = [0.1, 0.1, 0.1];
const MARGIN: usize = 6;

/// The frame with the caption above (wrapped to the figure's width), then one tile per
/// word; text at `scale` (2 for small frames shown enlarged).
pub fn words_figure(
    frame: &RgbImage,
    words: &[String],
    maps: &[Vec<f32>],
    grid: (usize, usize),
    caption: &str,
    scale: usize,
) -> RgbImage {
    let (fw, fh) = (frame.width() as usize, frame.height() as usize);
    let tile_w = (fw / 2).max(64);
    let tile_h = tile_w * fh / fw;
    let cols = 4.min(words.len().max(1));
    let rows = words.len().div_ceil(cols);
    let label_h = LINE_HEIGHT * scale + 4;
    let width = (cols * (tile_w + MARGIN) + MARGIN).max(fw + 2 * MARGIN);
    let caption_h = wrap(caption, width - 2 * MARGIN, scale).len() * LINE_HEIGHT * scale + 8;
    let height = caption_h + fh + 10 + rows * (tile_h + label_h + MARGIN) + MARGIN;
    let mut canvas = Canvas::new(width, height, [1.0, 1.0, 1.0]);
    paragraph(&mut canvas, MARGIN as f32, MARGIN as f32, caption, width - 2 * MARGIN, INK, scale);
    canvas.blit(frame, MARGIN, caption_h);
    for (k, (word, map)) in words.iter().zip(maps).enumerate() {
        let tile = resize(&overlay(frame, map, grid.0, grid.1), tile_w, tile_h);
        let (x, y) =
            (MARGIN + (k % cols) * (tile_w + MARGIN), caption_h + fh + 10 + (k / cols) * (tile_h + label_h + MARGIN));
        canvas.blit(&tile, x, y);
        let label: String = word.chars().take(tile_w / (crate::draw::font::ADVANCE * scale)).collect();
        text(&mut canvas, x as f32, (y + tile_h + 3) as f32, &label, INK, scale);
    }
    canvas.to_rgb8()
}

/// One generated reason as its tile shows it.
pub struct ReasonTile<'a> {
    pub pooled: &'a [f32],
    /// The frame's masks and the reason's bit, when the reason has a mask.
    pub mask: Option<(&'a ReasonMasks, usize)>,
    /// Cells to box (the audit's masked cells).
    pub cells: &'a [usize],
    /// Lines under the tile: the phrase, then what was measured.
    pub lines: Vec<String>,
}

/// One tile per generated reason, at most `columns` a row (an empty figure says there
/// was none); text at `scale`.
pub fn reasons_figure(
    frame: &RgbImage,
    tiles: &[ReasonTile<'_>],
    grid: (usize, usize),
    scale: usize,
    columns: usize,
) -> RgbImage {
    let (fw, fh) = (frame.width() as usize, frame.height() as usize);
    let (tile_w, tile_h) = (fw.max(160), fw.max(160) * fh / fw);
    let cols = columns.max(1).min(tiles.len().max(1));
    let text_lines = |t: &ReasonTile<'_>| t.lines.iter().map(|l| wrap(l, tile_w, scale).len()).sum::<usize>();
    let label_h = tiles.iter().map(text_lines).max().unwrap_or(1) * LINE_HEIGHT * scale + 6;
    let rows = tiles.len().div_ceil(cols).max(1);
    let width = cols * (tile_w + MARGIN) + MARGIN;
    let height = rows * (tile_h + label_h + MARGIN) + MARGIN;
    let mut canvas = Canvas::new(width, height, [1.0, 1.0, 1.0]);
    if tiles.is_empty() {
        text(&mut canvas, MARGIN as f32, MARGIN as f32, "no reason generated", INK, scale);
    }
    for (k, t) in tiles.iter().enumerate() {
        let mut tile = resize(&overlay(frame, t.pooled, grid.0, grid.1), tile_w, tile_h);
        if let Some((m, bit)) = t.mask {
            outline(&mut tile, m.width, m.height, |x, y| (m.bits[y * m.width + x] >> bit) & 1 == 1, [0, 230, 255]);
        }
        let (x, y) = (MARGIN + (k % cols) * (tile_w + MARGIN), MARGIN + (k / cols) * (tile_h + label_h + MARGIN));
        canvas.blit(&tile, x, y);
        for &cell in t.cells {
            let (gy, gx) = (cell / grid.1, cell % grid.1);
            let (x0, x1) = (x + gx * tile_w / grid.1, x + (gx + 1) * tile_w / grid.1);
            let (y0, y1) = (y + gy * tile_h / grid.0, y + (gy + 1) * tile_h / grid.0);
            canvas.rect_outline(x0 as f32, y0 as f32, x1 as f32, y1 as f32, scale as f32, [1.0, 1.0, 1.0]);
        }
        let mut ty = y + tile_h + 4;
        for line in &t.lines {
            ty += paragraph(&mut canvas, x as f32, ty as f32, line, tile_w, INK, scale);
        }
    }
    canvas.to_rgb8()
}

/// A frame under its title, and below it the reasons' tiles two a row: one side of a
/// counterfactual pair.
pub fn titled_reasons(frame: &RgbImage, title: &str, tiles: &[ReasonTile<'_>], grid: (usize, usize)) -> RgbImage {
    let reasons = reasons_figure(frame, tiles, grid, 1, 2);
    let fw = frame.width() as usize;
    let width = (reasons.width() as usize).max(fw + 2 * MARGIN).max(2 * (fw.max(160) + MARGIN) + MARGIN);
    let title_h = wrap(title, width - 2 * MARGIN, 1).len() * LINE_HEIGHT + 8;
    let height = title_h + frame.height() as usize + MARGIN + reasons.height() as usize;
    let mut canvas = Canvas::new(width, height, [1.0, 1.0, 1.0]);
    paragraph(&mut canvas, MARGIN as f32, MARGIN as f32, title, width - 2 * MARGIN, INK, 1);
    canvas.blit(frame, MARGIN, title_h);
    canvas.blit(&reasons, 0, title_h + frame.height() as usize + MARGIN);
    canvas.to_rgb8()
}

/// A figure with a warning above it: the warning's text in red on a pale band across the
/// figure's width (wrapped to it), text at `scale`.
pub fn with_warning(figure: &RgbImage, warning: &str, scale: usize) -> RgbImage {
    let width = figure.width() as usize;
    let lines = wrap(warning, width - 2 * MARGIN, scale).len();
    let band = lines * LINE_HEIGHT * scale + 2 * MARGIN;
    let mut canvas = Canvas::new(width, band + figure.height() as usize, [1.0, 0.93, 0.93]);
    paragraph(&mut canvas, MARGIN as f32, MARGIN as f32, warning, width - 2 * MARGIN, WARNING_INK, scale);
    canvas.blit(figure, 0, band);
    canvas.to_rgb8()
}

const WARNING_INK: [f32; 3] = [0.75, 0.08, 0.08];

fn resize(img: &RgbImage, w: usize, h: usize) -> RgbImage {
    image::imageops::resize(img, w as u32, h as u32, image::imageops::FilterType::Triangle)
}
