//! A scene's picture and its reason masks, as pure functions of its parameters.
//!
//! Painters, in order: sky and verge, buildings and trees along the horizon, the asphalt
//! and shadows across it, the markings, the sign, the cars (far to near, each with its
//! shadow), then lighting and noise over the whole frame. Nothing here draws a random
//! number except the pixel noise, whose generator is the scene's own
//! (`Lighting::noise_seed`) and draws once per pixel and channel whatever the picture
//! shows: a pixel that no edited parameter paints is the same in both pictures.

use super::scene::{Scene, Side, DASH_LENGTH, DASH_NEAR, DASH_PERIOD};
use crate::draw::{Canvas, MaskCanvas};
use crate::rng::Rng;

impl Scene {
    /// Renders the frame and the reasons' masks.
    pub fn render(&self) -> (Canvas, MaskCanvas) {
        (self.picture(), self.masks())
    }

    /// The frame alone.
    pub fn picture(&self) -> Canvas {
        let mut img = Canvas::new(self.width, self.height, [0.3, 0.5, 0.3]);
        self.paint_surroundings(&mut img);
        self.paint_road(&mut img);
        self.paint_markings(&mut img);
        self.paint_sign(&mut img);
        self.paint_cars(&mut img);
        self.paint_lighting(&mut img);
        self.paint_capture(&mut img);
        img
    }

    /// Sky, ground, buildings and trees along the horizon.
    fn paint_surroundings(&self, img: &mut Canvas) {
        let hz = self.camera.horizon;
        img.gradient(0, hz as usize + 1, self.sky_top, [0.85, 0.88, 0.9]);
        let v = self.verge;
        img.gradient(hz as usize + 1, self.height, [v[0] * 0.8, v[1] * 0.8, v[2] * 0.8], v);
        for b in &self.buildings {
            img.rect(b.x0, hz - b.height, b.x0 + b.width, hz + 2.0, b.color, 1.0);
        }
        for t in &self.trees {
            let r = t.radius;
            img.rect(t.x - r * 0.12, hz - r, t.x + r * 0.12, hz + r * 0.6, [0.35, 0.25, 0.15], 1.0);
            img.ellipse(t.x, hz - r * 1.3, r, r * 0.9, t.leaves, 1.0);
        }
    }

    /// The asphalt over all lanes (with a little shoulder), and shadows across it.
    fn paint_road(&self, img: &mut Canvas) {
        let (lanes, g) = (self.lanes as f32, self.road_grey);
        img.polygon(&self.band(-0.08, lanes + 0.08, 0.0, 1.0), [g, g, g * 1.03], 1.0);
        for s in &self.shadows {
            img.polygon(&self.band(s.b0, s.b1, s.t0, s.t1), [0.05, 0.05, 0.08], 0.35);
        }
    }

    /// Solid or dashed markings on every boundary: white, or yellow between lanes.
    fn paint_markings(&self, img: &mut Canvas) {
        let white = [0.95, 0.95, 0.92];
        let yellow = [0.95, 0.8, 0.2];
        let half = self.width as f32 * 0.009;
        for b in 0..=self.lanes {
            let color = if self.marking_yellow && b > 0 && b < self.lanes { yellow } else { white };
            let paint = self.marking_paint.get(b).copied().unwrap_or(1.0);
            if self.solid[b] {
                img.polygon(&self.strip(b as f32, 0.0, 0.97, half), color, paint);
                continue;
            }
            // Dashes of constant length on the ground: in depth t (a flat road, the
            // bottom row DASH_NEAR metres ahead) a point d metres ahead sits at
            // t = 1 − DASH_NEAR / d, so near dashes look long and far ones short.
            let mut d = DASH_NEAR + self.dash_phase[b] - DASH_PERIOD;
            while d < 200.0 {
                let (t0, t1) = (
                    (1.0 - DASH_NEAR / d.max(DASH_NEAR)).max(0.0),
                    (1.0 - DASH_NEAR / (d + DASH_LENGTH).max(DASH_NEAR)).min(0.97),
                );
                if t1 > t0 {
                    img.polygon(&self.strip(b as f32, t0, t1, half), color, paint);
                }
                d += DASH_PERIOD;
            }
        }
    }

    /// The sign beside the road, if the scene has one.
    fn paint_sign(&self, img: &mut Canvas) {
        if let Some(sign) = &self.sign {
            let (x, y, s) = self.sign_anchor(sign);
            img.rect(x - s * 0.06, y - s * 1.6, x + s * 0.06, y, [0.5, 0.5, 0.5], 1.0);
            img.rect(x - s * 0.4, y - s * 2.2, x + s * 0.4, y - s * 1.5, [0.1, 0.3, 0.75], 1.0);
        }
    }

    /// Cars, far to near (a tie in the order placed), each with its shadow.
    fn paint_cars(&self, img: &mut Canvas) {
        let mut order: Vec<usize> = (0..self.cars.len()).collect();
        order.sort_by(|&a, &b| self.cars[b].depth.total_cmp(&self.cars[a].depth).then(a.cmp(&b)));
        for car in order.into_iter().map(|i| &self.cars[i]) {
            let (x0, y0, x1, y1) = self.car_box(car);
            let (cw, ch) = (x1 - x0, y1 - y0);
            img.ellipse((x0 + x1) / 2.0, y1, cw * 0.6, cw * 0.08, [0.02, 0.02, 0.02], 0.6);
            img.rect(x0, y0 + ch * 0.3, x1, y1 - ch * 0.08, car.color, 1.0);
            img.rect(x0 + cw * 0.12, y0, x1 - cw * 0.12, y0 + ch * 0.35, car.color.map(|c| c * 0.85), 1.0);
            img.rect(x0 + cw * 0.18, y0 + ch * 0.05, x1 - cw * 0.18, y0 + ch * 0.3, [0.15, 0.18, 0.22], 1.0);
            let lamp = [0.85, 0.1, 0.1];
            img.rect(x0 + cw * 0.04, y0 + ch * 0.45, x0 + cw * 0.18, y0 + ch * 0.58, lamp, 1.0);
            img.rect(x1 - cw * 0.18, y0 + ch * 0.45, x1 - cw * 0.04, y0 + ch * 0.58, lamp, 1.0);
            let tyre = [0.05, 0.05, 0.05];
            img.rect(x0 + cw * 0.05, y1 - ch * 0.1, x0 + cw * 0.22, y1, tyre, 1.0);
            img.rect(x1 - cw * 0.22, y1 - ch * 0.1, x1 - cw * 0.05, y1, tyre, 1.0);
        }
    }

    /// Lighting, colour jitter and noise over the whole frame.
    fn paint_lighting(&self, img: &mut Canvas) {
        let l = &self.lighting;
        let mut rng = Rng::new(l.noise_seed);
        for p in &mut img.pixels {
            for (v, tint) in p.iter_mut().zip(l.tint) {
                *v = *v * l.gain * tint + l.noise * (2.0 * rng.next_f64() as f32 - 1.0);
            }
        }
    }

    /// The masks, bit r where reason r is grounded: the obstacles' regions, the verge
    /// beside the ego lane, the marking's strip.
    pub fn masks(&self) -> MaskCanvas {
        let mut mask = MaskCanvas::new(self.width, self.height);
        let reasons = self.reasons();
        for side in Side::BOTH {
            let k = side.first_reason();
            if reasons[k] {
                for car in self.cars.iter().filter(|c| self.is_obstacle(c, side)) {
                    let (x0, y0, x1, y1) = self.car_region(car);
                    mask.rect(x0, y0, x1, y1, k);
                }
            }
            if reasons[k + 1] {
                mask.polygon(&self.verge_region(side), k + 1);
            }
            if reasons[k + 2] {
                mask.polygon(&self.marking_region(side), k + 2);
            }
        }
        mask
    }
}
