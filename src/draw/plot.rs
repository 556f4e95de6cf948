//! Line plots in panels stacked one above the other, each with its own y axis (losses
//! and scores live on different scales and must not share one), a title and a legend.

use super::canvas::Canvas;
use super::font::{text, text_width, wrap, ADVANCE, LINE_HEIGHT};
use crate::error::{Error, Result};
use std::path::Path;

/// A named, coloured series of (x, y) points, with a shaded band (low, high) around each
/// point when `band` has one per point (e.g. ± one standard deviation over seeds).
#[derive(Clone, Debug)]
pub struct Series {
    pub name: String,
    pub color: [f32; 3],
    pub points: Vec<(f64, f64)>,
    pub band: Vec<(f64, f64)>,
}

/// One panel: its series drawn over a y range of their own, or a fixed one.
#[derive(Clone, Debug)]
pub struct Panel {
    pub title: String,
    pub series: Vec<Series>,
    pub y_range: Option<(f64, f64)>,
}

const WIDTH: usize = 760;
const PANEL_HEIGHT: usize = 280;
const SCALE: usize = 2;
const AXIS: [f32; 3] = [0.2, 0.2, 0.2];
const GRID: [f32; 3] = [0.88, 0.88, 0.88];

/// The panels one above the other, sharing the x axis (`x_label` under the last).
pub fn plot_panels(panels: &[Panel], x_label: &str) -> Canvas {
    let mut c = Canvas::new(WIDTH, PANEL_HEIGHT * panels.len().max(1), [1.0, 1.0, 1.0]);
    let x_max =
        panels.iter().flat_map(|p| p.series.iter().flat_map(|s| s.points.iter().map(|q| q.0))).fold(1.0, f64::max);
    let right = legend_margin(panels);
    for (k, panel) in panels.iter().enumerate() {
        let last = k + 1 == panels.len();
        draw_panel(&mut c, panel, (k * PANEL_HEIGHT) as f32, x_max, right, last.then_some(x_label));
    }
    c
}

/// The room right of the plots for the legend: the longest series name in full (the
/// swatch and gaps take 36 px before it), at least 200 px and at most half the width
/// (a longer name is cut there).
fn legend_margin(panels: &[Panel]) -> usize {
    let longest = panels.iter().flat_map(|p| p.series.iter().map(|s| s.name.chars().count())).max().unwrap_or(0);
    (36 + longest * ADVANCE * SCALE + 8).clamp(200, WIDTH / 2)
}

fn draw_panel(c: &mut Canvas, panel: &Panel, top: f32, x_max: f64, right: usize, x_label: Option<&str>) {
    let line_h = (LINE_HEIGHT * SCALE) as f32;
    let left = 84.0f32;
    let (plot_top, plot_bottom) = (top + line_h + 14.0, top + PANEL_HEIGHT as f32 - 2.0 * line_h - 6.0);
    let plot_right = (WIDTH - right) as f32;
    for (i, line) in wrap(&panel.title, WIDTH - 20, SCALE).iter().take(1).enumerate() {
        text(c, 10.0, top + 6.0 + i as f32 * line_h, line, AXIS, SCALE);
    }
    let values: Vec<f64> = panel
        .series
        .iter()
        .flat_map(|s| s.points.iter().map(|p| p.1).chain(s.band.iter().flat_map(|b| [b.0, b.1])))
        .filter(|v| v.is_finite())
        .collect();
    let (lo, hi) = panel.y_range.unwrap_or_else(|| {
        let hi = values.iter().copied().fold(f64::MIN_POSITIVE, f64::max) * 1.05;
        (values.iter().copied().fold(0.0, f64::min), hi)
    });
    let hi = if hi > lo { hi } else { lo + 1.0 };
    let px = |x: f64| left + (x / x_max) as f32 * (plot_right - left);
    let py = |y: f64| plot_bottom - ((y - lo) / (hi - lo)) as f32 * (plot_bottom - plot_top);
    for t in 0..=4 {
        let v = lo + (hi - lo) * t as f64 / 4.0;
        c.line((left, py(v)), (plot_right, py(v)), 1.0, GRID);
        let label = format!("{v:.2}");
        text(c, left - 8.0 - text_width(&label, SCALE) as f32, py(v) - 6.0, &label, AXIS, SCALE);
    }
    c.line((left, plot_top), (left, plot_bottom), 2.0, AXIS);
    c.line((left, plot_bottom), (plot_right, plot_bottom), 2.0, AXIS);
    let every = (x_max / 10.0).ceil().max(1.0) as usize;
    for e in (0..=x_max as usize).step_by(every) {
        let label = e.to_string();
        text(c, px(e as f64) - text_width(&label, SCALE) as f32 / 2.0, plot_bottom + 6.0, &label, AXIS, SCALE);
    }
    if let Some(label) = x_label {
        let x = (left + plot_right) / 2.0 - text_width(label, SCALE) as f32 / 2.0;
        text(c, x, plot_bottom + 8.0 + line_h, label, AXIS, SCALE);
    }
    for s in panel.series.iter().filter(|s| s.band.len() == s.points.len()) {
        for (p, b) in s.points.windows(2).zip(s.band.windows(2)) {
            let (x0, x1) = (px(p[0].0), px(p[1].0));
            let quad = [(x0, py(b[0].0)), (x1, py(b[1].0)), (x1, py(b[1].1)), (x0, py(b[0].1))];
            c.polygon(&quad, s.color, 0.18);
        }
    }
    for (k, s) in panel.series.iter().enumerate() {
        for pair in s.points.windows(2) {
            c.line((px(pair[0].0), py(pair[0].1)), (px(pair[1].0), py(pair[1].1)), 2.0, s.color);
        }
        for p in &s.points {
            c.rect(px(p.0) - 3.0, py(p.1) - 3.0, px(p.0) + 3.0, py(p.1) + 3.0, s.color, 1.0);
        }
        let ly = plot_top + 4.0 + k as f32 * (line_h + 4.0);
        c.rect(plot_right + 14.0, ly + 3.0, plot_right + 30.0, ly + 11.0, s.color, 1.0);
        let room = (right - 36) / (ADVANCE * SCALE);
        let name: String = s.name.chars().take(room).collect();
        text(c, plot_right + 36.0, ly, &name, AXIS, SCALE);
    }
}

/// Writes a canvas as PNG, atomically.
pub fn save_png(canvas: &Canvas, path: &Path) -> Result<()> {
    let mut bytes = Vec::new();
    canvas
        .to_rgb8()
        .write_to(&mut std::io::Cursor::new(&mut bytes), image::ImageFormat::Png)
        .map_err(|e| Error::new(format!("{}: {e}", path.display())))?;
    crate::io::write_atomic(path, &bytes)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn panel(names: &[&str]) -> Panel {
        let series = names
            .iter()
            .map(|n| Series { name: n.to_string(), color: AXIS, points: vec![(1.0, 0.5)], band: vec![] })
            .collect();
        Panel { title: String::new(), series, y_range: None }
    }

    #[test]
    fn the_legend_has_room_for_the_longest_name_up_to_half_the_width() {
        // 12 px a character at scale 2: "ResNet (no gate)" needs 36 + 16 · 12 = 228 px,
        // and 8 px of margin after it.
        let m = legend_margin(&[panel(&["MobileNet (gate)"]), panel(&["ResNet (no gate)", "ResNet"])]);
        assert_eq!(m, 236);
        assert!((m - 36) / (ADVANCE * SCALE) >= 16);
        assert_eq!(legend_margin(&[panel(&["a"])]), 200);
        assert_eq!(legend_margin(&[panel(&[&"x".repeat(100)])]), WIDTH / 2);
    }
}
