//! The training curves as a picture, like the paper's Figure 4: training and validation
//! loss (and validation F1) per epoch, drawn with the scene rasterizer and a 5×7 font.

use crate::data::synthetic::raster::Canvas;
use crate::error::{Error, Result};
use std::path::Path;

/// 5×7 glyphs, one row per byte (the low 5 bits, most significant on the left).
fn glyph(c: char) -> [u8; 7] {
    match c {
        'a' => [0, 0, 14, 1, 15, 17, 15],
        'b' => [16, 16, 22, 25, 17, 17, 30],
        'c' => [0, 0, 14, 16, 16, 17, 14],
        'd' => [1, 1, 13, 19, 17, 17, 15],
        'e' => [0, 0, 14, 17, 31, 16, 14],
        'f' => [6, 9, 8, 28, 8, 8, 8],
        'g' => [0, 15, 17, 17, 15, 1, 14],
        'h' => [16, 16, 22, 25, 17, 17, 17],
        'i' => [4, 0, 12, 4, 4, 4, 14],
        'j' => [2, 0, 6, 2, 2, 18, 12],
        'k' => [16, 16, 18, 20, 24, 20, 18],
        'l' => [12, 4, 4, 4, 4, 4, 14],
        'm' => [0, 0, 26, 21, 21, 17, 17],
        'n' => [0, 0, 22, 25, 17, 17, 17],
        'o' => [0, 0, 14, 17, 17, 17, 14],
        'p' => [0, 0, 30, 17, 30, 16, 16],
        'q' => [0, 0, 13, 19, 15, 1, 1],
        'r' => [0, 0, 22, 25, 16, 16, 16],
        's' => [0, 0, 15, 16, 14, 1, 30],
        't' => [8, 8, 28, 8, 8, 9, 6],
        'u' => [0, 0, 17, 17, 17, 19, 13],
        'v' => [0, 0, 17, 17, 17, 10, 4],
        'w' => [0, 0, 17, 17, 21, 21, 10],
        'x' => [0, 0, 17, 10, 4, 10, 17],
        'y' => [0, 0, 17, 17, 15, 1, 14],
        'z' => [0, 0, 31, 2, 4, 8, 31],
        '0' => [14, 17, 19, 21, 25, 17, 14],
        '1' => [4, 12, 4, 4, 4, 4, 14],
        '2' => [14, 17, 1, 2, 4, 8, 31],
        '3' => [30, 1, 1, 14, 1, 1, 30],
        '4' => [2, 6, 10, 18, 31, 2, 2],
        '5' => [31, 16, 30, 1, 1, 17, 14],
        '6' => [6, 8, 16, 30, 17, 17, 14],
        '7' => [31, 1, 2, 4, 8, 8, 8],
        '8' => [14, 17, 17, 14, 17, 17, 14],
        '9' => [14, 17, 17, 15, 1, 2, 12],
        '.' => [0, 0, 0, 0, 0, 12, 12],
        ',' => [0, 0, 0, 0, 12, 4, 8],
        ';' => [0, 12, 12, 0, 12, 4, 8],
        ':' => [0, 12, 12, 0, 12, 12, 0],
        '-' => [0, 0, 0, 31, 0, 0, 0],
        '_' => [0, 0, 0, 0, 0, 0, 31],
        '/' => [1, 2, 2, 4, 8, 8, 16],
        '%' => [25, 26, 2, 4, 8, 11, 19],
        '(' => [2, 4, 8, 8, 8, 4, 2],
        ')' => [8, 4, 2, 2, 2, 4, 8],
        '<' => [2, 4, 8, 16, 8, 4, 2],
        '>' => [8, 4, 2, 1, 2, 4, 8],
        '=' => [0, 0, 31, 0, 31, 0, 0],
        '+' => [0, 4, 4, 31, 4, 4, 0],
        '?' => [14, 17, 1, 2, 4, 0, 4],
        '!' => [4, 4, 4, 4, 4, 0, 4],
        '\'' => [4, 4, 8, 0, 0, 0, 0],
        'A' => [14, 17, 17, 31, 17, 17, 17],
        'B' => [30, 17, 17, 30, 17, 17, 30],
        'C' => [14, 17, 16, 16, 16, 17, 14],
        'D' => [28, 18, 17, 17, 17, 18, 28],
        'E' => [31, 16, 16, 30, 16, 16, 31],
        'F' => [31, 16, 16, 30, 16, 16, 16],
        'G' => [14, 17, 16, 23, 17, 17, 15],
        'H' => [17, 17, 17, 31, 17, 17, 17],
        'I' => [14, 4, 4, 4, 4, 4, 14],
        'K' => [17, 18, 20, 24, 20, 18, 17],
        'L' => [16, 16, 16, 16, 16, 16, 31],
        'M' => [17, 27, 21, 21, 17, 17, 17],
        'N' => [17, 17, 25, 21, 19, 17, 17],
        'O' => [14, 17, 17, 17, 17, 17, 14],
        'P' => [30, 17, 17, 30, 16, 16, 16],
        'R' => [30, 17, 17, 30, 20, 18, 17],
        'S' => [15, 16, 16, 14, 1, 1, 30],
        'T' => [31, 4, 4, 4, 4, 4, 4],
        'U' => [17, 17, 17, 17, 17, 17, 14],
        'V' => [17, 17, 17, 17, 17, 10, 4],
        'W' => [17, 17, 17, 21, 21, 21, 10],
        'Y' => [17, 17, 10, 4, 4, 4, 4],
        ' ' => [0; 7],
        _ => [31, 17, 17, 17, 17, 17, 31],
    }
}

pub fn text(canvas: &mut Canvas, x: f32, y: f32, s: &str, color: [f32; 3]) {
    for (k, c) in s.chars().enumerate() {
        let g = glyph(c);
        for (row, bits) in g.iter().enumerate() {
            for col in 0..5 {
                if bits >> (4 - col) & 1 == 1 {
                    let (px, py) = (x + (k * 6 + col) as f32, y + row as f32);
                    canvas.rect(px, py, px + 1.0, py + 1.0, color, 1.0);
                }
            }
        }
    }
}

fn line(canvas: &mut Canvas, a: (f32, f32), b: (f32, f32), color: [f32; 3]) {
    let (dx, dy) = (b.0 - a.0, b.1 - a.1);
    let len = (dx * dx + dy * dy).sqrt().max(1e-3);
    let (nx, ny) = (-dy / len, dx / len);
    canvas.polygon(
        &[(a.0 + nx, a.1 + ny), (b.0 + nx, b.1 + ny), (b.0 - nx, b.1 - ny), (a.0 - nx, a.1 - ny)],
        color,
        1.0,
    );
}

/// Series of (epoch, value) drawn over a shared y range; returns the PNG.
/// A named, coloured series of (epoch, value) points.
pub type Series<'a> = (&'a str, [f32; 3], Vec<(f64, f64)>);

pub fn plot_curves(path: &Path, series: &[Series<'_>]) -> Result<()> {
    let (w, h) = (640usize, 400usize);
    let (left, right, top, bottom) = (60.0f32, 150.0f32, 20.0f32, 40.0f32);
    let mut c = Canvas::new(w, h, [1.0, 1.0, 1.0]);
    let points: Vec<&(f64, f64)> = series.iter().flat_map(|s| s.2.iter()).collect();
    if points.is_empty() {
        return Ok(());
    }
    let x_max = points.iter().map(|p| p.0).fold(1.0, f64::max);
    let y_max = points.iter().map(|p| p.1).filter(|v| v.is_finite()).fold(1e-9, f64::max) * 1.05;
    let px = |x: f64| left + (x / x_max) as f32 * (w as f32 - left - right);
    let py = |y: f64| h as f32 - bottom - (y / y_max) as f32 * (h as f32 - top - bottom);
    let axis = [0.2, 0.2, 0.2];
    line(&mut c, (left, top), (left, h as f32 - bottom), axis);
    line(&mut c, (left, h as f32 - bottom), (w as f32 - right, h as f32 - bottom), axis);
    for k in 0..=4 {
        let v = y_max * k as f64 / 4.0;
        text(&mut c, 4.0, py(v) - 3.0, &format!("{v:.2}"), axis);
        line(&mut c, (left - 4.0, py(v)), (left, py(v)), axis);
    }
    for e in 0..=x_max as usize {
        if x_max <= 20.0 || e % 5 == 0 {
            text(&mut c, px(e as f64) - 3.0, h as f32 - bottom + 8.0, &e.to_string(), axis);
        }
    }
    text(&mut c, (w as f32 - right) / 2.0, h as f32 - 14.0, "epoch", axis);
    for (k, (name, color, pts)) in series.iter().enumerate() {
        for pair in pts.windows(2) {
            line(&mut c, (px(pair[0].0), py(pair[0].1)), (px(pair[1].0), py(pair[1].1)), *color);
        }
        for p in pts {
            c.rect(px(p.0) - 2.0, py(p.1) - 2.0, px(p.0) + 2.0, py(p.1) + 2.0, *color, 1.0);
        }
        let ly = top + 10.0 + 14.0 * k as f32;
        c.rect(w as f32 - right + 10.0, ly, w as f32 - right + 22.0, ly + 6.0, *color, 1.0);
        text(&mut c, w as f32 - right + 26.0, ly, name, axis);
    }
    let mut bytes = Vec::new();
    c.to_rgb8()
        .write_to(&mut std::io::Cursor::new(&mut bytes), image::ImageFormat::Png)
        .map_err(|e| Error::new(format!("{}: {e}", path.display())))?;
    crate::io::write_atomic(path, &bytes)
}
