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
//! The frame is then clamped to [0, 1]. JPEG quality applies when the frame is stored.

use super::scene::Scene;
use crate::draw::Canvas;
use crate::rng::Rng;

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
