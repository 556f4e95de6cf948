//! Synthetic driving scenes seen from the driver's seat, and the six reasons that follow
//! from their geometry.
//!
//! A scene is a straight or gently curving road of 1–4 lanes in perspective. The ego car
//! drives in one lane; the lanes beside it exist or not (where none does, the road ends
//! in a curb and verge), and the markings between lanes are solid or dashed. Cars stand in
//! the lanes at various distances. Labels, in the paper's canonical order:
//!   0 obstacles on the left lane   a NEAR car in the lane left of ego (far cars do not count)
//!   1 no lane on the left          ego drives in the leftmost lane
//!   2 solid line on the left       the marking between ego and the left lane is solid
//!   3–5 the same on the right.
//! Each reason has a mask: the near cars' boxes, the verge beside the ego lane, the
//! marking's strip.
//!
//! Distractors that do not change the labels: far cars, cars ahead in the ego lane, sky,
//! buildings, trees, signs, shadows, lighting and colour jitter, noise, small camera
//! pitch and yaw, and curvature.

use crate::draw::{Canvas, MaskCanvas};
use crate::rng::Rng;

/// A car nearer than this (in depth t, 0 at the bottom of the image, 1 at the horizon)
/// is an obstacle; cars are placed either nearer than NEAR or farther than FAR, so no
/// label sits on the boundary.
pub const NEAR: f32 = 0.30;
pub const FAR: f32 = 0.48;
/// Dashed markings: metres from the bottom row to the camera's ground point, and the
/// length and period of a dash on the ground.
const DASH_NEAR: f32 = 4.0;
const DASH_LENGTH: f32 = 3.0;
const DASH_PERIOD: f32 = 9.0;

#[derive(Clone, Debug)]
pub struct Car {
    /// Lane index, 0 = leftmost.
    pub lane: usize,
    /// Depth of the car's rear, in [0, 1).
    pub depth: f32,
    pub color: [f32; 3],
}

#[derive(Clone, Debug)]
pub struct Scene {
    pub width: usize,
    pub height: usize,
    pub lanes: usize,
    /// The ego lane's index.
    pub ego: usize,
    /// For each of the lanes + 1 boundaries, left to right: solid (true) or dashed.
    pub solid: Vec<bool>,
    pub cars: Vec<Car>,
    horizon: f32,
    vanish_x: f32,
    lane_width: f32,
    ego_offset: f32,
    curvature: f32,
    marking_yellow: bool,
    seed: u64,
}

impl Scene {
    /// Draws a scene; the six reasons come out roughly balanced.
    pub fn sample(rng: &mut Rng, width: usize, height: usize) -> Scene {
        let (w, h) = (width as f32, height as f32);
        let lanes = rng.range(1, 4);
        let ego = rng.range(0, lanes - 1);
        let solid: Vec<bool> = (0..=lanes).map(|b| b == 0 || b == lanes || rng.next_f64() < 0.45).collect();
        let mut cars = Vec::new();
        for lane in 0..lanes {
            let adjacent = lane + 1 == ego || lane == ego + 1;
            // Adjacent lanes: a near car half the time; every lane may hold far cars.
            if adjacent && rng.next_f64() < 0.5 {
                cars.push(Car { lane, depth: rng.uniform(0.04, NEAR as f64 - 0.02) as f32, color: car_color(rng) });
            }
            for _ in 0..rng.range(0, 2) {
                if rng.next_f64() < 0.6 {
                    let d = if lane == ego { rng.uniform(0.25, 0.85) } else { rng.uniform(FAR as f64, 0.85) };
                    cars.push(Car { lane, depth: d as f32, color: car_color(rng) });
                }
            }
        }
        cars.sort_by(|a, b| b.depth.total_cmp(&a.depth)); // far first: near cars are drawn over them
        Scene {
            width,
            height,
            lanes,
            ego,
            solid,
            cars,
            horizon: h * rng.uniform(0.38, 0.46) as f32,
            vanish_x: w * rng.uniform(0.44, 0.56) as f32,
            lane_width: w * rng.uniform(0.42, 0.56) as f32,
            ego_offset: w * rng.uniform(-0.05, 0.05) as f32,
            curvature: w * rng.uniform(-0.12, 0.12) as f32,
            marking_yellow: rng.next_f64() < 0.3,
            seed: rng.next_u64(),
        }
    }

    /// The six reasons, in canonical order.
    pub fn reasons(&self) -> [bool; 6] {
        let left = self.ego.checked_sub(1);
        let right = (self.ego + 1 < self.lanes).then_some(self.ego + 1);
        let near_car =
            |lane: Option<usize>| lane.is_some_and(|l| self.cars.iter().any(|c| c.lane == l && c.depth < NEAR));
        [
            near_car(left),
            left.is_none(),
            left.is_some() && self.solid[self.ego],
            near_car(right),
            right.is_none(),
            right.is_some() && self.solid[self.ego + 1],
        ]
    }

    /// Image position of boundary `b` (0 = left edge of lane 0) at depth t.
    fn boundary_x(&self, b: f32, t: f32) -> f32 {
        let bottom = self.width as f32 / 2.0 + self.ego_offset + (b - self.ego as f32 - 0.5) * self.lane_width;
        bottom + t * (self.vanish_x - bottom) + self.curvature * t * t
    }
    fn y_at(&self, t: f32) -> f32 {
        self.height as f32 - t * (self.height as f32 - self.horizon)
    }
    /// A strip along boundary b between depths t0 and t1, `half` pixels wide at t = 0.
    fn strip(&self, b: f32, t0: f32, t1: f32, half: f32) -> Vec<(f32, f32)> {
        let steps = 8;
        let mut left = Vec::new();
        let mut right = Vec::new();
        for k in 0..=steps {
            let t = t0 + (t1 - t0) * k as f32 / steps as f32;
            let hw = half * (1.0 - t).max(0.05);
            let (x, y) = (self.boundary_x(b, t), self.y_at(t));
            left.push((x - hw, y));
            right.push((x + hw, y));
        }
        right.reverse();
        left.extend(right);
        left
    }
    /// The area between boundaries b0 and b1 from depth t0 to t1.
    fn band(&self, b0: f32, b1: f32, t0: f32, t1: f32) -> Vec<(f32, f32)> {
        let steps = 8;
        let mut pts: Vec<(f32, f32)> = (0..=steps)
            .map(|k| t0 + (t1 - t0) * k as f32 / steps as f32)
            .map(|t| (self.boundary_x(b0, t), self.y_at(t)))
            .collect();
        pts.extend(
            (0..=steps)
                .rev()
                .map(|k| t0 + (t1 - t0) * k as f32 / steps as f32)
                .map(|t| (self.boundary_x(b1, t), self.y_at(t))),
        );
        pts
    }
    /// A car's box in the image: (x0, y0, x1, y1).
    fn car_box(&self, car: &Car) -> (f32, f32, f32, f32) {
        let t = car.depth;
        let cx = (self.boundary_x(car.lane as f32, t) + self.boundary_x(car.lane as f32 + 1.0, t)) / 2.0;
        let lane_w = self.boundary_x(car.lane as f32 + 1.0, t) - self.boundary_x(car.lane as f32, t);
        let cw = lane_w * 0.72;
        let ch = cw * 0.78;
        let bottom = self.y_at(t);
        (cx - cw / 2.0, bottom - ch, cx + cw / 2.0, bottom)
    }

    /// Renders the frame and the reasons' masks. The painters run in this order from one
    /// generator, so a scene always paints the same frame.
    pub fn render(&self) -> (Canvas, MaskCanvas) {
        let mut rng = Rng::new(self.seed);
        let mut img = Canvas::new(self.width, self.height, [0.3, 0.5, 0.3]);
        self.paint_surroundings(&mut img, &mut rng);
        self.paint_road(&mut img, &mut rng);
        self.paint_markings(&mut img, &mut rng);
        self.paint_sign(&mut img, &mut rng);
        self.paint_cars(&mut img);
        self.paint_lighting(&mut img, &mut rng);
        (img, self.masks())
    }

    /// Sky, ground, buildings and trees along the horizon.
    fn paint_surroundings(&self, img: &mut Canvas, rng: &mut Rng) {
        let (w, h) = (self.width as f32, self.height as f32);
        let hz = self.horizon;
        // Sky and ground.
        let sky_top = [rng.uniform(0.35, 0.6) as f32, rng.uniform(0.5, 0.7) as f32, rng.uniform(0.75, 0.95) as f32];
        img.gradient(0, hz as usize + 1, sky_top, [0.85, 0.88, 0.9]);
        let verge = [rng.uniform(0.25, 0.45) as f32, rng.uniform(0.4, 0.6) as f32, rng.uniform(0.2, 0.35) as f32];
        img.gradient(hz as usize + 1, self.height, [verge[0] * 0.8, verge[1] * 0.8, verge[2] * 0.8], verge);
        // Buildings and trees along the horizon, on both sides.
        for _ in 0..rng.range(3, 8) {
            let bw = w * rng.uniform(0.05, 0.16) as f32;
            let left_side = rng.next_f64() < 0.5;
            let x0 = if left_side { rng.uniform(0.0, 0.35) as f32 * w } else { rng.uniform(0.6, 0.95) as f32 * w };
            let bh = h * rng.uniform(0.06, 0.22) as f32;
            let g = rng.uniform(0.35, 0.75) as f32;
            img.rect(
                x0,
                hz - bh,
                x0 + bw,
                hz + 2.0,
                [g, g * rng.uniform(0.9, 1.05) as f32, g * rng.uniform(0.85, 1.1) as f32],
                1.0,
            );
        }
        for _ in 0..rng.range(0, 4) {
            let x = if rng.next_f64() < 0.5 { rng.uniform(0.0, 0.2) } else { rng.uniform(0.8, 1.0) } as f32 * w;
            let r = h * rng.uniform(0.04, 0.09) as f32;
            img.rect(x - r * 0.12, hz - r, x + r * 0.12, hz + r * 0.6, [0.35, 0.25, 0.15], 1.0);
            img.ellipse(x, hz - r * 1.3, r, r * 0.9, [0.12, rng.uniform(0.35, 0.55) as f32, 0.15], 1.0);
        }
    }

    /// The asphalt over all lanes, and shadows across it.
    fn paint_road(&self, img: &mut Canvas, rng: &mut Rng) {
        // The road: asphalt over all lanes, with a little shoulder.
        let lanes = self.lanes as f32;
        let grey = rng.uniform(0.28, 0.45) as f32;
        img.polygon(&self.band(-0.08, lanes + 0.08, 0.0, 1.0), [grey, grey, grey * 1.03], 1.0);
        // Shadows across the road.
        for _ in 0..rng.range(0, 3) {
            let t0 = rng.uniform(0.0, 0.7) as f32;
            let t1 = (t0 + rng.uniform(0.05, 0.2) as f32).min(0.95);
            let b0 = rng.uniform(-0.5, lanes as f64) as f32;
            img.polygon(&self.band(b0, b0 + rng.uniform(0.3, 1.5) as f32, t0, t1), [0.05, 0.05, 0.08], 0.35);
        }
    }

    /// Solid or dashed markings on every boundary.
    fn paint_markings(&self, img: &mut Canvas, rng: &mut Rng) {
        let w = self.width as f32;
        // White, or yellow for the boundaries between lanes.
        let white = [0.95, 0.95, 0.92];
        let yellow = [0.95, 0.8, 0.2];
        let half = w * 0.009;
        for b in 0..=self.lanes {
            let color = if self.marking_yellow && b > 0 && b < self.lanes { yellow } else { white };
            if self.solid[b] {
                img.polygon(&self.strip(b as f32, 0.0, 0.97, half), color, 1.0);
            } else {
                // Dashes of constant length on the ground: in depth t (a flat road, the
                // bottom row DASH_NEAR metres ahead) a point d metres ahead sits at
                // t = 1 − DASH_NEAR / d, so near dashes look long and far ones short.
                let mut d = DASH_NEAR + rng.uniform(0.0, DASH_PERIOD as f64) as f32 - DASH_PERIOD;
                while d < 200.0 {
                    let (t0, t1) = (
                        (1.0 - DASH_NEAR / d.max(DASH_NEAR)).max(0.0),
                        (1.0 - DASH_NEAR / (d + DASH_LENGTH).max(DASH_NEAR)).min(0.97),
                    );
                    if t1 > t0 {
                        img.polygon(&self.strip(b as f32, t0, t1, half), color, 1.0);
                    }
                    d += DASH_PERIOD;
                }
            }
        }
    }

    /// A sign beside the road, half the time.
    fn paint_sign(&self, img: &mut Canvas, rng: &mut Rng) {
        let (h, lanes) = (self.height as f32, self.lanes as f32);
        if rng.next_f64() < 0.5 {
            let t = rng.uniform(0.2, 0.6) as f32;
            let side = if rng.next_f64() < 0.5 { -0.35 } else { lanes + 0.35 };
            let (x, y) = (self.boundary_x(side, t), self.y_at(t));
            let s = (1.0 - t) * h * 0.12;
            img.rect(x - s * 0.06, y - s * 1.6, x + s * 0.06, y, [0.5, 0.5, 0.5], 1.0);
            img.rect(x - s * 0.4, y - s * 2.2, x + s * 0.4, y - s * 1.5, [0.1, 0.3, 0.75], 1.0);
        }
    }

    /// Cars, far to near, each with its shadow.
    fn paint_cars(&self, img: &mut Canvas) {
        for car in &self.cars {
            let (x0, y0, x1, y1) = self.car_box(car);
            let cw = x1 - x0;
            img.ellipse((x0 + x1) / 2.0, y1, cw * 0.6, cw * 0.08, [0.02, 0.02, 0.02], 0.6);
            img.rect(x0, y0 + (y1 - y0) * 0.3, x1, y1 - (y1 - y0) * 0.08, car.color, 1.0);
            img.rect(x0 + cw * 0.12, y0, x1 - cw * 0.12, y0 + (y1 - y0) * 0.35, car.color.map(|c| c * 0.85), 1.0);
            img.rect(
                x0 + cw * 0.18,
                y0 + (y1 - y0) * 0.05,
                x1 - cw * 0.18,
                y0 + (y1 - y0) * 0.3,
                [0.15, 0.18, 0.22],
                1.0,
            );
            img.rect(
                x0 + cw * 0.04,
                y0 + (y1 - y0) * 0.45,
                x0 + cw * 0.18,
                y0 + (y1 - y0) * 0.58,
                [0.85, 0.1, 0.1],
                1.0,
            );
            img.rect(
                x1 - cw * 0.18,
                y0 + (y1 - y0) * 0.45,
                x1 - cw * 0.04,
                y0 + (y1 - y0) * 0.58,
                [0.85, 0.1, 0.1],
                1.0,
            );
            img.rect(x0 + cw * 0.05, y1 - (y1 - y0) * 0.1, x0 + cw * 0.22, y1, [0.05, 0.05, 0.05], 1.0);
            img.rect(x1 - cw * 0.22, y1 - (y1 - y0) * 0.1, x1 - cw * 0.05, y1, [0.05, 0.05, 0.05], 1.0);
        }
    }

    /// Lighting, colour jitter and noise over the whole frame.
    fn paint_lighting(&self, img: &mut Canvas, rng: &mut Rng) {
        // Lighting, colour jitter and noise.
        let gain = rng.uniform(0.75, 1.2) as f32;
        let tint = [0, 1, 2].map(|_| rng.uniform(0.92, 1.08) as f32);
        let noise = rng.uniform(0.0, 0.04) as f32;
        for p in &mut img.pixels {
            for c in 0..3 {
                p[c] = p[c] * gain * tint[c] + noise * (2.0 * rng.next_f64() as f32 - 1.0);
            }
        }
    }

    /// The masks, bit r where reason r is grounded.
    fn masks(&self) -> MaskCanvas {
        let w = self.width as f32;
        // Masks, bit r for reason r.
        let mut mask = MaskCanvas::new(self.width, self.height);
        let e = self.ego as f32;
        let reasons = self.reasons();
        for (side, lane, boundary, verge_from, verge_to) in [
            (0usize, self.ego.checked_sub(1), e, -3.0, e),
            (3, (self.ego + 1 < self.lanes).then_some(self.ego + 1), e + 1.0, e + 1.0, e + 4.0),
        ] {
            if reasons[side] {
                for car in self.cars.iter().filter(|c| Some(c.lane) == lane && c.depth < NEAR) {
                    let (x0, y0, x1, y1) = self.car_box(car);
                    let pad = (x1 - x0) * 0.1;
                    mask.rect(x0 - pad, y0 - pad, x1 + pad, y1 + pad, side);
                }
            }
            if reasons[side + 1] {
                mask.polygon(&self.band(verge_from, verge_to, 0.0, 0.6), side + 1);
            }
            if reasons[side + 2] {
                mask.polygon(&self.strip(boundary, 0.0, 0.75, w * 0.035), side + 2);
            }
        }
        mask
    }
}

fn car_color(rng: &mut Rng) -> [f32; 3] {
    const PALETTE: [[f32; 3]; 7] = [
        [0.8, 0.1, 0.1],
        [0.1, 0.2, 0.7],
        [0.9, 0.9, 0.9],
        [0.15, 0.15, 0.15],
        [0.6, 0.6, 0.62],
        [0.1, 0.5, 0.2],
        [0.85, 0.65, 0.1],
    ];
    let c = PALETTE[rng.range(0, PALETTE.len() - 1)];
    c.map(|v| (v * rng.uniform(0.85, 1.1) as f32).min(1.0))
}
