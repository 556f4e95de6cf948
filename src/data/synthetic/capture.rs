//! How the camera saw a frame (`Capture`, the `bdd-oia` preset's dash-cam conditions),
//! painted over the lit frame in this order:
//! - fog: each pixel blended toward the fog colour [0.78, 0.8, 0.82] by `fog` · d,
//!   d the row's depth (0 at the bottom row, 1 at and above the horizon);
//! - rain: `rain` thin streaks, each 3–7 % of the frame high, slanted, pale, at 35 %
//!   opacity, their places drawn from `rain_seed`;
//! - glare: brightness added as strength · (1 − r / radius)² within the radius;
//! - motion blur: each row averaged over a window of 2·`motion_blur` + 1 pixels (the
//!   window clipped at the frame's edges).
//!
//! The frame is then clamped to [0, 1]. Then the frame as the camera delivers it
//! ([`Scene::frame`]):
//! - filmed at `render_scale` times the frame's size (the scene scaled to it,
//!   [`Scene::at_size`], painted as above), then resized to the frame with the loader's
//!   filter (`data::image::to_tensor`'s) on its 8-bit pixels: what the loader makes of a
//!   frame filmed at a higher resolution;
//! - Gaussian blur of standard deviation `blur` (frame pixels), separable, its kernel cut
//!   at 3σ and the frame's edge pixels repeated beyond it;
//! - brightness: p ← p · b; contrast: p ← ½ + c · (p − ½); clamped to [0, 1].
//!
//! Each step acts on a pixel's neighbourhood at most, so an edit still changes the frame
//! only near where it paints (`Scene::changed_region` widens its regions by the reach).
//! JPEG quality applies when the frame is stored.

use super::scene::Scene;
use crate::draw::Canvas;
use crate::rng::Rng;
use image::imageops::FilterType;
use image::RgbImage;

const FOG: [f32; 3] = [0.78, 0.8, 0.82];

impl Scene {
    pub(super) fn paint_capture(&self, img: &mut Canvas) {
        let c = &self.capture;
        if c.is_none() {
            return;
        }
        let (w, h) = (img.width, img.height);
        if c.fog > 0.0 {
            let hz = self.camera.horizon;
            for y in 0..h {
                let d = if (y as f32) <= hz { 1.0 } else { ((h as f32 - y as f32) / (h as f32 - hz)).clamp(0.0, 1.0) };
                let a = (c.fog * d).clamp(0.0, 1.0);
                for p in &mut img.pixels[y * w..(y + 1) * w] {
                    for (v, f) in p.iter_mut().zip(FOG) {
                        *v += a * (f - *v);
                    }
                }
            }
        }
        let mut rng = Rng::new(c.rain_seed);
        for _ in 0..c.rain {
            let (x, y) = (rng.uniform(0.0, w as f64) as f32, rng.uniform(0.0, h as f64) as f32);
            let len = h as f32 * rng.uniform(0.03, 0.07) as f32;
            let (dx, half) = (len * 0.25, (w as f32 / 1280.0).max(0.5));
            let quad = [(x - half, y), (x + half, y), (x + dx + half, y + len), (x + dx - half, y + len)];
            img.polygon(&quad, [0.85, 0.87, 0.9], 0.35);
        }
        if let Some([gx, gy, radius, strength]) = c.glare {
            for y in 0..h {
                for x in 0..w {
                    let r = ((x as f32 - gx).powi(2) + (y as f32 - gy).powi(2)).sqrt();
                    if r < radius {
                        let add = strength * (1.0 - r / radius).powi(2);
                        img.pixels[y * w + x].iter_mut().for_each(|v| *v += add);
                    }
                }
            }
        }
        if c.motion_blur > 0 {
            let k = c.motion_blur;
            let mut row = vec![[0.0f32; 3]; w];
            for y in 0..h {
                let line = &mut img.pixels[y * w..(y + 1) * w];
                // Prefix sums along the row, so each window costs O(1).
                let mut sum = vec![[0.0f64; 3]; w + 1];
                for x in 0..w {
                    for ch in 0..3 {
                        sum[x + 1][ch] = sum[x][ch] + line[x][ch] as f64;
                    }
                }
                for (x, out) in row.iter_mut().enumerate() {
                    let (a, b) = (x.saturating_sub(k), (x + k + 1).min(w));
                    for ch in 0..3 {
                        out[ch] = ((sum[b][ch] - sum[a][ch]) / (b - a) as f64) as f32;
                    }
                }
                line.copy_from_slice(&row);
            }
        }
        for p in &mut img.pixels {
            p.iter_mut().for_each(|v| *v = v.clamp(0.0, 1.0));
        }
    }
}

impl Scene {
    /// The frame as the camera delivers it (module docs): 8-bit RGB at the scene's size.
    /// Without a render scale, blur, brightness or contrast it is the picture itself.
    pub fn frame(&self) -> RgbImage {
        let c = &self.capture;
        let mut canvas = match c.render_scale.filter(|&k| k != 1.0) {
            Some(k) => {
                let (w, h) = ((self.width as f32 * k).round() as usize, (self.height as f32 * k).round() as usize);
                let filmed = self.at_size(h, w).picture().to_rgb8();
                let resized =
                    image::imageops::resize(&filmed, self.width as u32, self.height as u32, FilterType::Triangle);
                let mut canvas = Canvas::new(self.width, self.height, [0.0; 3]);
                canvas.blit(&resized, 0, 0);
                canvas
            }
            None => self.picture(),
        };
        if c.blur > 0.0 {
            gaussian_blur(&mut canvas, c.blur);
        }
        let (b, k) = (c.brightness.unwrap_or(1.0), c.contrast.unwrap_or(1.0));
        if b != 1.0 || k != 1.0 {
            for v in canvas.pixels.iter_mut().flatten() {
                *v = (0.5 + k * (*v * b - 0.5)).clamp(0.0, 1.0);
            }
        }
        canvas.to_rgb8()
    }

    /// The scene as a camera of `height` × `width` pixels films it: every parameter in
    /// pixels scaled by the ratio of the sides (rows by the heights', columns by the
    /// widths'), the rest (depths, lanes, colours, seeds) kept. Rendered at the scene's
    /// own size it is the scene.
    pub fn at_size(&self, height: usize, width: usize) -> Scene {
        let (sx, sy) = (width as f32 / self.width as f32, height as f32 / self.height as f32);
        let mut s = self.clone();
        s.width = width;
        s.height = height;
        let c = &mut s.camera;
        c.horizon *= sy;
        c.vanish_x *= sx;
        c.lane_width *= sx;
        c.ego_offset *= sx;
        c.curvature *= sx;
        for b in &mut s.buildings {
            b.x0 *= sx;
            b.width *= sx;
            b.height *= sy;
        }
        for t in &mut s.trees {
            t.x *= sx;
            t.radius *= sy;
        }
        if let Some([x, y, radius, _]) = s.capture.glare.as_mut() {
            *x *= sx;
            *y *= sy;
            *radius *= sy;
        }
        if s.capture.motion_blur > 0 {
            s.capture.motion_blur = ((s.capture.motion_blur as f32 * sx).round() as usize).max(1);
        }
        s
    }
}

/// The pixels on either side of a Gaussian blur's centre that its kernel reaches.
pub(super) fn blur_reach(sigma: f32) -> usize {
    (3.0 * sigma).ceil() as usize
}

/// Separable Gaussian blur of standard deviation `sigma` pixels, the kernel cut at 3σ and
/// normalized, edge pixels repeated beyond the frame.
fn gaussian_blur(img: &mut Canvas, sigma: f32) {
    let reach = blur_reach(sigma) as isize;
    let weights: Vec<f32> = (-reach..=reach).map(|d| (-(d * d) as f32 / (2.0 * sigma * sigma)).exp()).collect();
    let total: f32 = weights.iter().sum();
    let weights: Vec<f32> = weights.iter().map(|w| w / total).collect();
    let (w, h) = (img.width as isize, img.height as isize);
    let pass = |src: &[[f32; 3]], at: &dyn Fn(isize, isize) -> usize, along: isize, across: isize| {
        let mut out = vec![[0.0f32; 3]; src.len()];
        for j in 0..across {
            for i in 0..along {
                let mut acc = [0.0f32; 3];
                for (k, wt) in weights.iter().enumerate() {
                    let p = src[at((i + k as isize - reach).clamp(0, along - 1), j)];
                    for ch in 0..3 {
                        acc[ch] += wt * p[ch];
                    }
                }
                out[at(i, j)] = acc;
            }
        }
        out
    };
    let rows = pass(&img.pixels, &|x, y| (y * w + x) as usize, w, h);
    img.pixels = pass(&rows, &|y, x| (y * w + x) as usize, h, w);
}
