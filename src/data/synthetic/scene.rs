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
//!
//! A [`Scene`] holds every parameter of its picture explicitly (no generator is consumed
//! while painting, except the pixel noise's own seed), so an edit of one parameter
//! (edit.rs: a counterfactual) changes the picture only where that parameter is drawn,
//! and a scene stored as JSON (`scenes.jsonl`) re-renders to the same frame.

use crate::rng::Rng;
use serde::{Deserialize, Serialize};

/// A car nearer than this (in depth t, 0 at the bottom of the image, 1 at the horizon)
/// is an obstacle; cars are placed either nearer than NEAR or farther than FAR, so no
/// label sits on the boundary.
pub const NEAR: f32 = 0.30;
pub const FAR: f32 = 0.48;
/// Cars beside ego within this depth of NEAR make a frame ambiguous (`is_ambiguous`).
pub const AMBIGUOUS: f32 = 0.015;
/// Dashed markings: metres from the bottom row to the camera's ground point, and the
/// length and period of a dash on the ground.
pub(super) const DASH_NEAR: f32 = 4.0;
pub(super) const DASH_LENGTH: f32 = 3.0;
pub(super) const DASH_PERIOD: f32 = 9.0;

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Car {
    /// Lane index, 0 = leftmost.
    pub lane: usize,
    /// Depth of the car's rear, in [0, 1).
    pub depth: f32,
    pub color: [f32; 3],
}

/// Where the road lies in the picture (pixels).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Camera {
    /// The horizon's row.
    pub horizon: f32,
    /// The vanishing point's column.
    pub vanish_x: f32,
    /// A lane's width at the bottom row.
    pub lane_width: f32,
    /// The ego lane's centre at the bottom row, from the frame's centre.
    pub ego_offset: f32,
    /// Sideways bend of the road at the horizon (quadratic in depth).
    pub curvature: f32,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Building {
    pub x0: f32,
    pub width: f32,
    pub height: f32,
    pub color: [f32; 3],
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Tree {
    pub x: f32,
    pub radius: f32,
    pub leaves: [f32; 3],
}

/// A shadow across the road between depths t0 and t1, from boundary coordinate b0 to b1
/// (lane units, 0 = the left edge of lane 0).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Shadow {
    pub t0: f32,
    pub t1: f32,
    pub b0: f32,
    pub b1: f32,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Side {
    Left,
    Right,
}

impl Side {
    pub const BOTH: [Side; 2] = [Side::Left, Side::Right];
    /// The first of the side's three reasons (obstacles, no lane, solid line).
    pub fn first_reason(self) -> usize {
        match self {
            Side::Left => 0,
            Side::Right => 3,
        }
    }
    pub fn name(self) -> &'static str {
        match self {
            Side::Left => "left",
            Side::Right => "right",
        }
    }
}

/// A sign beside the road, a third of a lane beyond the road's edge on its side.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Sign {
    pub side: Side,
    pub depth: f32,
}

/// Lighting, colour jitter and noise over the whole frame: p ← p · gain · tint + noise · u,
/// u uniform in [−1, 1) from the generator seeded with `noise_seed`, one draw per pixel
/// and channel in row-major order.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Lighting {
    pub gain: f32,
    pub tint: [f32; 3],
    pub noise: f32,
    pub noise_seed: u64,
}

/// How the camera saw the frame (all off by default): fog thickening with depth, rain
/// streaks, a glare spot, horizontal motion blur (the `bdd-oia` preset), painted after the
/// lighting in that order; then the frame as a camera delivers it: filmed at another
/// resolution and resized, blurred, brighter or darker, more or less contrasted (`ria
/// generate --vary-camera`, `ria audit --shifts`), and the JPEG quality it is stored at
/// (capture.rs).
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Capture {
    /// Share of the fog colour at the horizon (0: none); below it falls with depth.
    pub fog: f32,
    /// Rain streaks drawn, and the seed of their places.
    pub rain: usize,
    pub rain_seed: u64,
    /// A glare spot: centre (pixels), radius, added brightness at the centre.
    pub glare: Option<[f32; 4]>,
    /// Box blur along rows, in pixels (0: none).
    pub motion_blur: usize,
    /// JPEG quality the frame is stored at (None: the data set's default).
    pub jpeg_quality: Option<u8>,
    /// The scene filmed at this many times the frame's size (each side rounded), then
    /// resized to the frame with the loader's filter, as the loader resizes a larger
    /// frame (None: filmed at the frame's size).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub render_scale: Option<f32>,
    /// Gaussian blur of the frame, its standard deviation in the frame's pixels (0: none).
    #[serde(default, skip_serializing_if = "is_zero")]
    pub blur: f32,
    /// Every value multiplied by this (None: 1).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub brightness: Option<f32>,
    /// Every value's distance from mid-grey multiplied by this (None: 1).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub contrast: Option<f32>,
}

fn is_zero(v: &f32) -> bool {
    *v == 0.0
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Scene {
    pub width: usize,
    pub height: usize,
    pub lanes: usize,
    /// The ego lane's index.
    pub ego: usize,
    /// For each of the lanes + 1 boundaries, left to right: solid (true) or dashed.
    pub solid: Vec<bool>,
    /// For each boundary: where its dashes start, in metres, in [0, DASH_PERIOD) (used
    /// where the boundary is dashed).
    pub dash_phase: Vec<f32>,
    /// In the order they were placed; painted far to near.
    pub cars: Vec<Car>,
    pub camera: Camera,
    /// The markings between lanes are yellow (the road's edges stay white).
    pub marking_yellow: bool,
    pub sky_top: [f32; 3],
    pub verge: [f32; 3],
    pub road_grey: f32,
    pub buildings: Vec<Building>,
    pub trees: Vec<Tree>,
    pub shadows: Vec<Shadow>,
    pub sign: Option<Sign>,
    pub lighting: Lighting,
    /// Worn markings: each boundary's paint strength in (0, 1] (empty: all 1).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub marking_paint: Vec<f32>,
    /// The label rule of the `bdd-oia` preset: a solid road edge beside the ego lane
    /// counts as "solid line" on that side, as BDD-OIA's annotators often marked it
    /// (there "no lane" and "solid line" come together); by default only a marking
    /// between lanes does.
    #[serde(default, skip_serializing_if = "std::ops::Not::not")]
    pub edge_lines_count: bool,
    #[serde(default, skip_serializing_if = "Capture::is_none")]
    pub capture: Capture,
    /// Seeds the choices an edit makes (a new car's colour, a new lighting), so each
    /// edit of a scene is the same every time.
    pub edit_seed: u64,
}

impl Capture {
    pub fn is_none(&self) -> bool {
        *self == Capture::default()
    }
}

pub(super) fn car_color(rng: &mut Rng) -> [f32; 3] {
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

fn uniform3(rng: &mut Rng, lo: [f64; 3], hi: [f64; 3]) -> [f32; 3] {
    [0, 1, 2].map(|k| rng.uniform(lo[k], hi[k]) as f32)
}

pub(super) fn sample_sky(rng: &mut Rng) -> [f32; 3] {
    uniform3(rng, [0.35, 0.5, 0.75], [0.6, 0.7, 0.95])
}

pub(super) fn sample_building_color(rng: &mut Rng) -> [f32; 3] {
    let g = rng.uniform(0.35, 0.75) as f32;
    [g, g * rng.uniform(0.9, 1.05) as f32, g * rng.uniform(0.85, 1.1) as f32]
}

pub(super) fn sample_leaves(rng: &mut Rng) -> [f32; 3] {
    [0.12, rng.uniform(0.35, 0.55) as f32, 0.15]
}

pub(super) fn sample_tint(rng: &mut Rng) -> [f32; 3] {
    [0, 1, 2].map(|_| rng.uniform(0.92, 1.08) as f32)
}

/// The cars of every lane: a near car half the time in the lanes beside the ego lane,
/// and far cars in any lane.
fn sample_cars(rng: &mut Rng, lanes: usize, ego: usize) -> Vec<Car> {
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
    cars
}

fn sample_buildings(rng: &mut Rng, w: f32, h: f32) -> Vec<Building> {
    (0..rng.range(3, 8))
        .map(|_| {
            let width = w * rng.uniform(0.05, 0.16) as f32;
            let x0 = if rng.next_f64() < 0.5 { rng.uniform(0.0, 0.35) } else { rng.uniform(0.6, 0.95) } as f32 * w;
            let height = h * rng.uniform(0.06, 0.22) as f32;
            Building { x0, width, height, color: sample_building_color(rng) }
        })
        .collect()
}

fn sample_trees(rng: &mut Rng, w: f32, h: f32) -> Vec<Tree> {
    (0..rng.range(0, 4))
        .map(|_| {
            let x = if rng.next_f64() < 0.5 { rng.uniform(0.0, 0.2) } else { rng.uniform(0.8, 1.0) } as f32 * w;
            Tree { x, radius: h * rng.uniform(0.04, 0.09) as f32, leaves: sample_leaves(rng) }
        })
        .collect()
}

fn sample_shadows(rng: &mut Rng, lanes: usize) -> Vec<Shadow> {
    (0..rng.range(0, 3))
        .map(|_| {
            let t0 = rng.uniform(0.0, 0.7) as f32;
            let t1 = (t0 + rng.uniform(0.05, 0.2) as f32).min(0.95);
            let b0 = rng.uniform(-0.5, lanes as f64) as f32;
            Shadow { t0, t1, b0, b1: b0 + rng.uniform(0.3, 1.5) as f32 }
        })
        .collect()
}

impl Scene {
    /// Draws a scene; the six reasons come out roughly balanced. The draws run in a fixed
    /// order that defines the data set (reordering them, here or in the `sample_*`
    /// helpers it calls in turn, would change every stored scene).
    pub fn sample(rng: &mut Rng, width: usize, height: usize) -> Scene {
        let (w, h) = (width as f32, height as f32);
        let lanes = rng.range(1, 4);
        let ego = rng.range(0, lanes - 1);
        let solid: Vec<bool> = (0..=lanes).map(|b| b == 0 || b == lanes || rng.next_f64() < 0.45).collect();
        let dash_phase = (0..=lanes).map(|_| rng.uniform(0.0, DASH_PERIOD as f64) as f32).collect();
        let cars = sample_cars(rng, lanes, ego);
        let camera = Camera {
            horizon: h * rng.uniform(0.38, 0.46) as f32,
            vanish_x: w * rng.uniform(0.44, 0.56) as f32,
            lane_width: w * rng.uniform(0.42, 0.56) as f32,
            ego_offset: w * rng.uniform(-0.05, 0.05) as f32,
            curvature: w * rng.uniform(-0.12, 0.12) as f32,
        };
        let marking_yellow = rng.next_f64() < 0.3;
        let sky_top = sample_sky(rng);
        let verge = uniform3(rng, [0.25, 0.4, 0.2], [0.45, 0.6, 0.35]);
        let buildings = sample_buildings(rng, w, h);
        let trees = sample_trees(rng, w, h);
        let road_grey = rng.uniform(0.28, 0.45) as f32;
        let shadows = sample_shadows(rng, lanes);
        let sign = (rng.next_f64() < 0.5).then(|| {
            let depth = rng.uniform(0.2, 0.6) as f32;
            Sign { side: if rng.next_f64() < 0.5 { Side::Left } else { Side::Right }, depth }
        });
        let lighting = Lighting {
            gain: rng.uniform(0.75, 1.2) as f32,
            tint: sample_tint(rng),
            noise: rng.uniform(0.0, 0.04) as f32,
            noise_seed: rng.next_u64(),
        };
        Scene {
            width,
            height,
            lanes,
            ego,
            solid,
            dash_phase,
            cars,
            camera,
            marking_yellow,
            sky_top,
            verge,
            road_grey,
            buildings,
            trees,
            shadows,
            sign,
            lighting,
            marking_paint: Vec::new(),
            edge_lines_count: false,
            capture: Capture::default(),
            edit_seed: rng.next_u64(),
        }
    }

    /// The lane beside the ego lane on `side`, if there is one.
    pub fn lane_beside(&self, side: Side) -> Option<usize> {
        match side {
            Side::Left => self.ego.checked_sub(1),
            Side::Right => (self.ego + 1 < self.lanes).then_some(self.ego + 1),
        }
    }

    /// The boundary between the ego lane and `side`.
    pub fn ego_boundary(&self, side: Side) -> usize {
        match side {
            Side::Left => self.ego,
            Side::Right => self.ego + 1,
        }
    }

    /// Whether a car counts as an obstacle on `side`: near, in the lane beside ego there.
    pub fn is_obstacle(&self, car: &Car, side: Side) -> bool {
        self.lane_beside(side) == Some(car.lane) && car.depth < NEAR
    }

    /// The six reasons, in canonical order.
    pub fn reasons(&self) -> [bool; 6] {
        let mut r = [false; 6];
        for side in Side::BOTH {
            let k = side.first_reason();
            let lane = self.lane_beside(side);
            r[k] = self.cars.iter().any(|c| self.is_obstacle(c, side));
            r[k + 1] = lane.is_none();
            r[k + 2] = (lane.is_some() || self.edge_lines_count) && self.solid[self.ego_boundary(side)];
        }
        r
    }

    /// A frame BDD-OIA would mark "confuse": a car in a lane beside ego within
    /// [`AMBIGUOUS`] of the NEAR boundary, where whether it is an obstacle is a judgement
    /// call. The loader skips such frames as it skips BDD-OIA's.
    pub fn is_ambiguous(&self) -> bool {
        self.cars.iter().any(|c| {
            Side::BOTH.iter().any(|&s| self.lane_beside(s) == Some(c.lane)) && (c.depth - NEAR).abs() < AMBIGUOUS
        })
    }

    /// Parameters a stored scene must satisfy before it is rendered (scenes.jsonl is a
    /// user's file): sizes, lane counts and every list's length consistent, every number
    /// finite.
    pub fn check(&self) -> std::result::Result<(), String> {
        if !(1..=4096).contains(&self.width) || !(1..=4096).contains(&self.height) {
            return Err(format!("frame size {}×{} outside 1..=4096", self.height, self.width));
        }
        if self.lanes == 0 || self.lanes > 16 || self.ego >= self.lanes {
            return Err(format!("{} lanes with the ego car in lane {}", self.lanes, self.ego));
        }
        if self.solid.len() != self.lanes + 1 || self.dash_phase.len() != self.lanes + 1 {
            return Err(format!(
                "{} lanes need {} boundaries; solid has {}, dash_phase {}",
                self.lanes,
                self.lanes + 1,
                self.solid.len(),
                self.dash_phase.len()
            ));
        }
        if let Some(car) = self.cars.iter().find(|c| c.lane >= self.lanes || !(0.0..1.0).contains(&c.depth)) {
            return Err(format!(
                "a car in lane {} at depth {} (lanes 0..{}, depth in [0, 1))",
                car.lane, car.depth, self.lanes
            ));
        }
        if !self.marking_paint.is_empty() && self.marking_paint.len() != self.lanes + 1 {
            return Err(format!("{} boundaries but {} marking_paint values", self.lanes + 1, self.marking_paint.len()));
        }
        let c = &self.capture;
        if c.rain > 10_000 || c.motion_blur > 64 || c.jpeg_quality.is_some_and(|q| !(1..=100).contains(&q)) {
            return Err(
                "capture: rain over 10000 streaks, motion blur over 64 pixels or JPEG quality outside 1..=100".into()
            );
        }
        if let Some(k) = c.render_scale {
            let side = |n: usize| (n as f32 * k).round();
            if !(k > 0.0 && side(self.width) >= 1.0 && side(self.height) >= 1.0)
                || side(self.width) > 4096.0
                || side(self.height) > 4096.0
            {
                return Err(format!("capture: render scale {k} films the frame outside 1..=4096 pixels a side"));
            }
        }
        if !(0.0..=32.0).contains(&c.blur) {
            return Err(format!("capture: blur {} outside 0..=32 pixels", c.blur));
        }
        if [c.brightness, c.contrast].iter().flatten().any(|v| !(0.0..=16.0).contains(v)) {
            return Err("capture: brightness or contrast outside 0..=16".into());
        }
        if self.cars.len() > 64 || self.buildings.len() > 64 || self.trees.len() > 64 || self.shadows.len() > 64 {
            return Err("more than 64 cars, buildings, trees or shadows".into());
        }
        let c = &self.camera;
        let mut numbers = vec![c.horizon, c.vanish_x, c.lane_width, c.ego_offset, c.curvature, self.road_grey];
        numbers.extend(self.dash_phase.iter().copied());
        numbers.extend([self.lighting.gain, self.lighting.noise]);
        numbers.extend(self.lighting.tint.iter().chain(&self.sky_top).chain(&self.verge).copied());
        for car in &self.cars {
            numbers.extend(car.color);
        }
        for b in &self.buildings {
            numbers.extend([b.x0, b.width, b.height]);
            numbers.extend(b.color);
        }
        for t in &self.trees {
            numbers.extend([t.x, t.radius]);
            numbers.extend(t.leaves);
        }
        for s in &self.shadows {
            numbers.extend([s.t0, s.t1, s.b0, s.b1]);
        }
        numbers.extend(self.sign.iter().map(|s| s.depth));
        numbers.extend(self.marking_paint.iter().copied());
        numbers.push(self.capture.fog);
        numbers.extend(self.capture.glare.iter().flatten().copied());
        if numbers.iter().any(|v| !v.is_finite() || v.abs() > 1e6) {
            return Err("a number that is not finite or over 10⁶ in magnitude".into());
        }
        Ok(())
    }

    /// Image column of boundary `b` (0 = left edge of lane 0) at depth t.
    pub(super) fn boundary_x(&self, b: f32, t: f32) -> f32 {
        let c = &self.camera;
        let bottom = self.width as f32 / 2.0 + c.ego_offset + (b - self.ego as f32 - 0.5) * c.lane_width;
        bottom + t * (c.vanish_x - bottom) + c.curvature * t * t
    }
    /// Image row of depth t.
    pub(super) fn y_at(&self, t: f32) -> f32 {
        self.height as f32 - t * (self.height as f32 - self.camera.horizon)
    }
    /// A strip along boundary b between depths t0 and t1, `half` pixels wide at t = 0.
    pub(super) fn strip(&self, b: f32, t0: f32, t1: f32, half: f32) -> Vec<(f32, f32)> {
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
    pub(super) fn band(&self, b0: f32, b1: f32, t0: f32, t1: f32) -> Vec<(f32, f32)> {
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
    pub(super) fn car_box(&self, car: &Car) -> (f32, f32, f32, f32) {
        let t = car.depth;
        let (left, right) = (self.boundary_x(car.lane as f32, t), self.boundary_x(car.lane as f32 + 1.0, t));
        let cx = (left + right) / 2.0;
        let cw = (right - left) * 0.72;
        let ch = cw * 0.78;
        let bottom = self.y_at(t);
        (cx - cw / 2.0, bottom - ch, cx + cw / 2.0, bottom)
    }
    /// The region a car's reason mask covers: its box padded by a tenth of its width,
    /// which holds everything painted for it (its shadow too).
    pub(super) fn car_region(&self, car: &Car) -> (f32, f32, f32, f32) {
        let (x0, y0, x1, y1) = self.car_box(car);
        let pad = (x1 - x0) * 0.1;
        (x0 - pad, y0 - pad, x1 + pad, y1 + pad)
    }
    /// The verge beside the ego lane on `side` (a reason mask: to depth 0.6).
    pub(super) fn verge_region(&self, side: Side) -> Vec<(f32, f32)> {
        let e = self.ego as f32;
        match side {
            Side::Left => self.band(-3.0, e, 0.0, 0.6),
            Side::Right => self.band(e + 1.0, e + 4.0, 0.0, 0.6),
        }
    }
    /// The marking between ego and `side` (a reason mask: a strip 3.5 % of the width
    /// either side of the line at the bottom, to depth 0.75).
    pub(super) fn marking_region(&self, side: Side) -> Vec<(f32, f32)> {
        self.strip(self.ego_boundary(side) as f32, 0.0, 0.75, self.width as f32 * 0.035)
    }
    /// A sign's post and plate: (x0, y0, x1, y1) around both.
    pub(super) fn sign_box(&self, sign: &Sign) -> (f32, f32, f32, f32) {
        let (x, y, s) = self.sign_anchor(sign);
        (x - s * 0.4, y - s * 2.2, x + s * 0.4, y)
    }
    /// The sign's foot and size.
    pub(super) fn sign_anchor(&self, sign: &Sign) -> (f32, f32, f32) {
        let b = match sign.side {
            Side::Left => -0.35,
            Side::Right => self.lanes as f32 + 0.35,
        };
        let t = sign.depth;
        (self.boundary_x(b, t), self.y_at(t), (1.0 - t) * self.height as f32 * 0.12)
    }
}
