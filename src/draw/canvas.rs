//! A tiny rasterizer: filled polygons, rectangles, ellipses and lines over an RGB canvas
//! of f32 in [0, 1] (the synthetic scenes, the figures, the plots), and over a bit mask
//! (the scenes' reason masks).

/// An RGB image, row-major, values in [0, 1].
pub struct Canvas {
    pub width: usize,
    pub height: usize,
    pub pixels: Vec<[f32; 3]>,
}

/// Grounding masks: bit r of a pixel is set where reason r is grounded.
pub struct MaskCanvas {
    pub width: usize,
    pub height: usize,
    pub bits: Vec<u8>,
}

/// The pixel rows a polygon covers and, per row, its spans: even-odd scanline fill
/// sampled at pixel centers.
fn spans(points: &[(f32, f32)], width: usize, height: usize, mut emit: impl FnMut(usize, usize, usize)) {
    if points.len() < 3 {
        return;
    }
    let (min_y, max_y) =
        points.iter().fold((f32::INFINITY, f32::NEG_INFINITY), |(lo, hi), p| (lo.min(p.1), hi.max(p.1)));
    let y0 = (min_y.floor().max(0.0)) as usize;
    let y1 = (max_y.ceil().min(height as f32)) as usize;
    let mut xs: Vec<f32> = Vec::with_capacity(points.len());
    for y in y0..y1 {
        let cy = y as f32 + 0.5;
        xs.clear();
        for i in 0..points.len() {
            let (a, b) = (points[i], points[(i + 1) % points.len()]);
            if (a.1 <= cy && b.1 > cy) || (b.1 <= cy && a.1 > cy) {
                xs.push(a.0 + (cy - a.1) / (b.1 - a.1) * (b.0 - a.0));
            }
        }
        xs.sort_by(f32::total_cmp);
        for pair in xs.chunks_exact(2) {
            let x0 = (pair[0] - 0.5).ceil().max(0.0) as usize;
            let x1 = ((pair[1] - 0.5).floor() + 1.0).clamp(0.0, width as f32) as usize;
            if x0 < x1 {
                emit(y, x0, x1);
            }
        }
    }
}

impl Canvas {
    pub fn new(width: usize, height: usize, color: [f32; 3]) -> Self {
        Canvas { width, height, pixels: vec![color; width * height] }
    }
    fn blend(&mut self, i: usize, color: [f32; 3], alpha: f32) {
        let p = &mut self.pixels[i];
        for c in 0..3 {
            p[c] = p[c] * (1.0 - alpha) + color[c] * alpha;
        }
    }
    /// Fills a polygon (vertices in pixel coordinates) with a color at opacity `alpha`.
    pub fn polygon(&mut self, points: &[(f32, f32)], color: [f32; 3], alpha: f32) {
        let w = self.width;
        let mut rows = Vec::new();
        spans(points, self.width, self.height, |y, x0, x1| rows.push((y, x0, x1)));
        for (y, x0, x1) in rows {
            for x in x0..x1 {
                self.blend(y * w + x, color, alpha);
            }
        }
    }
    pub fn rect(&mut self, x0: f32, y0: f32, x1: f32, y1: f32, color: [f32; 3], alpha: f32) {
        self.polygon(&[(x0, y0), (x1, y0), (x1, y1), (x0, y1)], color, alpha);
    }
    pub fn ellipse(&mut self, cx: f32, cy: f32, rx: f32, ry: f32, color: [f32; 3], alpha: f32) {
        let pts: Vec<(f32, f32)> = (0..24)
            .map(|k| {
                let a = k as f32 / 24.0 * std::f32::consts::TAU;
                (cx + rx * a.cos(), cy + ry * a.sin())
            })
            .collect();
        self.polygon(&pts, color, alpha);
    }
    /// A vertical gradient from `top` at row y0 to `bottom` at row y1.
    pub fn gradient(&mut self, y0: usize, y1: usize, top: [f32; 3], bottom: [f32; 3]) {
        for y in y0..y1.min(self.height) {
            let t = (y - y0) as f32 / (y1 - y0).max(1) as f32;
            let c = [0, 1, 2].map(|k| top[k] * (1.0 - t) + bottom[k] * t);
            for x in 0..self.width {
                self.pixels[y * self.width + x] = c;
            }
        }
    }
    /// A line of the given width from a to b (a thin filled quadrilateral).
    pub fn line(&mut self, a: (f32, f32), b: (f32, f32), width: f32, color: [f32; 3]) {
        let (dx, dy) = (b.0 - a.0, b.1 - a.1);
        let len = (dx * dx + dy * dy).sqrt().max(1e-3);
        let (nx, ny) = (-dy / len * width / 2.0, dx / len * width / 2.0);
        let quad = [(a.0 + nx, a.1 + ny), (b.0 + nx, b.1 + ny), (b.0 - nx, b.1 - ny), (a.0 - nx, a.1 - ny)];
        self.polygon(&quad, color, 1.0);
    }
    /// The outline of a rectangle, `width` pixels wide, inside its bounds.
    pub fn rect_outline(&mut self, x0: f32, y0: f32, x1: f32, y1: f32, width: f32, color: [f32; 3]) {
        self.rect(x0, y0, x1, y0 + width, color, 1.0);
        self.rect(x0, y1 - width, x1, y1, color, 1.0);
        self.rect(x0, y0, x0 + width, y1, color, 1.0);
        self.rect(x1 - width, y0, x1, y1, color, 1.0);
    }
    /// Sets one pixel, if it lies on the canvas.
    pub fn set(&mut self, x: usize, y: usize, color: [f32; 3]) {
        if x < self.width && y < self.height {
            self.pixels[y * self.width + x] = color;
        }
    }
    /// Copies an 8-bit image onto the canvas with its top-left corner at (x0, y0).
    pub fn blit(&mut self, img: &image::RgbImage, x0: usize, y0: usize) {
        for (x, y, p) in img.enumerate_pixels() {
            self.set(x0 + x as usize, y0 + y as usize, p.0.map(|v| v as f32 / 255.0));
        }
    }
    pub fn to_rgb8(&self) -> image::RgbImage {
        image::RgbImage::from_fn(self.width as u32, self.height as u32, |x, y| {
            let p = self.pixels[y as usize * self.width + x as usize];
            image::Rgb(p.map(|v| to_byte(v.clamp(0.0, 1.0))))
        })
    }
}

impl MaskCanvas {
    pub fn new(width: usize, height: usize) -> Self {
        MaskCanvas { width, height, bits: vec![0; width * height] }
    }
    /// Sets bit `bit` inside the polygon.
    pub fn polygon(&mut self, points: &[(f32, f32)], bit: usize) {
        let w = self.width;
        let mut rows = Vec::new();
        spans(points, self.width, self.height, |y, x0, x1| rows.push((y, x0, x1)));
        for (y, x0, x1) in rows {
            for x in x0..x1 {
                self.bits[y * w + x] |= 1 << bit;
            }
        }
    }
    pub fn rect(&mut self, x0: f32, y0: f32, x1: f32, y1: f32, bit: usize) {
        self.polygon(&[(x0, y0), (x1, y0), (x1, y1), (x0, y1)], bit);
    }
    pub fn to_luma8(&self) -> image::GrayImage {
        image::GrayImage::from_raw(self.width as u32, self.height as u32, self.bits.clone()).expect("mask size")
    }
}

/// v in [0, 1] as a byte: v·255 rounded half away from zero, as `(v * 255.0).round() as
/// u8` gives it, without libm's `roundf` (a call per value on baseline x86-64).
pub(crate) fn to_byte(v: f32) -> u8 {
    let x = v * 255.0;
    let floor = x as u32; // x ≥ 0 (or NaN: 0)
    (if x - floor as f32 >= 0.5 { floor + 1 } else { floor }) as u8
}
