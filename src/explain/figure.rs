//! A picture like the paper's Figure 5: the frame, and for every generated word the
//! attention map it was written with, upsampled and blended over the frame.

use crate::data::synthetic::raster::Canvas;
use crate::train::plot::text;
use image::RgbImage;

/// A blue → green → yellow → red colour ramp for attention in [0, 1].
fn heat(v: f32) -> [f32; 3] {
    let v = v.clamp(0.0, 1.0);
    let stops = [[0.0, 0.0, 0.5], [0.0, 0.4, 1.0], [0.0, 0.9, 0.4], [1.0, 0.9, 0.0], [1.0, 0.1, 0.0]];
    let x = v * (stops.len() - 1) as f32;
    let i = (x as usize).min(stops.len() - 2);
    let t = x - i as f32;
    [0, 1, 2].map(|c| stops[i][c] * (1.0 - t) + stops[i + 1][c] * t)
}

/// The attention map (grid_h × grid_w, row-major) at pixel (x, y) of a w × h image,
/// bilinear between cell centres.
fn sample(map: &[f32], grid_h: usize, grid_w: usize, x: f32, y: f32, w: usize, h: usize) -> f32 {
    let gx = ((x + 0.5) / w as f32 * grid_w as f32 - 0.5).clamp(0.0, (grid_w - 1) as f32);
    let gy = ((y + 0.5) / h as f32 * grid_h as f32 - 0.5).clamp(0.0, (grid_h - 1) as f32);
    let (x0, y0) = (gx.floor() as usize, gy.floor() as usize);
    let (x1, y1) = ((x0 + 1).min(grid_w - 1), (y0 + 1).min(grid_h - 1));
    let (tx, ty) = (gx - x0 as f32, gy - y0 as f32);
    let at = |r: usize, c: usize| map[r * grid_w + c];
    (at(y0, x0) * (1.0 - tx) + at(y0, x1) * tx) * (1.0 - ty) + (at(y1, x0) * (1.0 - tx) + at(y1, x1) * tx) * ty
}

/// The frame blended with one attention map (scaled so its peak is 1).
pub fn overlay(frame: &RgbImage, map: &[f32], grid_h: usize, grid_w: usize) -> RgbImage {
    let (w, h) = (frame.width() as usize, frame.height() as usize);
    let peak = map.iter().cloned().fold(f32::MIN_POSITIVE, f32::max);
    RgbImage::from_fn(w as u32, h as u32, |x, y| {
        let a = sample(map, grid_h, grid_w, x as f32, y as f32, w, h) / peak;
        let c = heat(a);
        let p = frame.get_pixel(x, y).0;
        let mix = 0.55 * a.sqrt();
        image::Rgb([0, 1, 2].map(|k| {
            ((p[k] as f32 / 255.0) * (1.0 - mix) + c[k] * mix).clamp(0.0, 1.0).mul_add(255.0, 0.0).round() as u8
        }))
    })
}

/// The figure: the frame with the sentence above, then one tile per word.
pub fn figure(
    frame: &RgbImage,
    words: &[String],
    maps: &[Vec<f32>],
    grid_h: usize,
    grid_w: usize,
    caption: &str,
) -> RgbImage {
    let (fw, fh) = (frame.width() as usize, frame.height() as usize);
    let tile_w = (fw / 2).max(64);
    let tile_h = tile_w * fh / fw;
    let cols = 4.min(words.len().max(1));
    let rows = words.len().div_ceil(cols);
    let label_h = 14;
    let width = (cols * (tile_w + 6) + 6).max(fw + 12);
    let height = 24 + fh + 10 + rows * (tile_h + label_h + 6) + 6;
    let mut canvas = Canvas::new(width, height, [1.0, 1.0, 1.0]);
    text(&mut canvas, 6.0, 6.0, &ascii(caption), [0.1, 0.1, 0.1]);
    blit(&mut canvas, frame, 6, 24);
    for (k, (word, map)) in words.iter().zip(maps).enumerate() {
        let tile = image::imageops::resize(
            &overlay(frame, map, grid_h, grid_w),
            tile_w as u32,
            tile_h as u32,
            image::imageops::FilterType::Triangle,
        );
        let (x, y) = (6 + (k % cols) * (tile_w + 6), 24 + fh + 10 + (k / cols) * (tile_h + label_h + 6));
        blit(&mut canvas, &tile, x, y);
        text(&mut canvas, x as f32, (y + tile_h + 3) as f32, &ascii(word), [0.1, 0.1, 0.1]);
    }
    canvas.to_rgb8()
}

/// The font draws ASCII letters, digits and a little punctuation; others become '?'.
fn ascii(s: &str) -> String {
    s.chars().map(|c| if c.is_ascii_graphic() || c == ' ' { c } else { '?' }).collect()
}

fn blit(canvas: &mut Canvas, img: &RgbImage, x0: usize, y0: usize) {
    for (x, y, p) in img.enumerate_pixels() {
        let (x, y) = (x0 + x as usize, y0 + y as usize);
        if x < canvas.width && y < canvas.height {
            canvas.pixels[y * canvas.width + x] = p.0.map(|v| v as f32 / 255.0);
        }
    }
}
