//! Counterfactual scenes: the same scene with one cause removed, and nothing else, and
//! invariance edits that change no label.
//!
//! Because a scene holds every parameter of its picture (scene.rs) and the renderer
//! draws no random number while painting (render.rs), an edit of one parameter changes
//! the picture only where that parameter is painted:
//!
//! | edit | the labels | the pixels that may change |
//! | --- | --- | --- |
//! | obstacles removed | that obstacle reason off | the removed cars' regions (their masks) |
//! | obstacles moved beyond FAR | that obstacle reason off | the cars' regions before and after |
//! | solid line dashed | that solid-line reason off | the marking's strip (its mask, to depth 1) |
//! | a lane in place of the verge | that no-lane reason off (the new lane is empty and its marking dashed) | the new lane's band (asphalt over the verge, the new edge line, the old edge line now dashed, yellow if the scene's inner markings are), and the sign if it stands on that side (it moves out with the road's edge) |
//! | far cars removed or moved, a car ahead in the ego lane added or removed, buildings, trees and sky recoloured, lighting shifted | none | anywhere |
//!
//! Edits that choose something new (a depth, a colour, a dash phase) draw it from the
//! scene's own `edit_seed`, so an edit of a stored scene is the same every time.

use super::scene::{car_color, sample_building_color, sample_leaves, sample_sky, sample_tint, Car, Scene, Side};
use super::scene::{DASH_PERIOD, FAR};
use crate::draw::MaskCanvas;
use crate::rng::Rng;
use serde::{Deserialize, Serialize};

/// A thing in a scene whose removal is an edit.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Object {
    /// `cars[i]`, taken away.
    Car(usize),
    /// The solid marking between the ego lane and that side, painted dashed.
    Marking(Side),
    /// The verge where the road ends beside the ego lane, replaced by an empty lane.
    Verge(Side),
}

/// A change to a scene.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Edit {
    /// Reason r's cause removed: every obstacle in that lane (r = 0, 3), a lane in place
    /// of the verge (r = 1, 4), the marking dashed (r = 2, 5).
    RemoveCause(usize),
    /// The obstacles of reason r (0 or 3) moved beyond FAR in their lane.
    MoveObstaclesFar(usize),
    /// One object removed.
    RemoveObject(Object),
    /// Invariance: the cars at or beyond FAR outside the ego lane removed.
    RemoveFarCars,
    /// Invariance: those cars moved to other depths beyond FAR.
    MoveFarCars,
    /// Invariance: the cars in the ego lane removed, or one added if there is none (at a
    /// depth the sampler places them, 0.25–0.85).
    ToggleEgoCar,
    /// Invariance: the sky, the buildings and the trees' leaves in new colours.
    Recolour,
    /// Invariance: the lighting's gain moved by 0.15–0.225 (within the sampler's range)
    /// and a new tint.
    Relight,
}

/// The six reasons' short names, for file names and JSON.
const SHORT: [&str; 6] =
    ["obstacles-left", "no-lane-left", "solid-left", "obstacles-right", "no-lane-right", "solid-right"];

fn side_of(reason: usize) -> Side {
    if reason < 3 {
        Side::Left
    } else {
        Side::Right
    }
}

impl Edit {
    /// Every invariance edit, in report order.
    pub const INVARIANCE: [Edit; 5] =
        [Edit::RemoveFarCars, Edit::MoveFarCars, Edit::ToggleEgoCar, Edit::Recolour, Edit::Relight];

    /// A name for files and JSON: `without-obstacles-left`, `recoloured`, …
    pub fn name(&self) -> String {
        match *self {
            Edit::RemoveCause(r) => format!("without-{}", SHORT[r % 6]),
            Edit::MoveObstaclesFar(r) => format!("{}-moved-far", SHORT[r % 6]),
            Edit::RemoveObject(Object::Car(i)) => format!("without-car-{i}"),
            Edit::RemoveObject(Object::Marking(s)) => format!("marking-{}-dashed", s.name()),
            Edit::RemoveObject(Object::Verge(s)) => format!("lane-for-verge-{}", s.name()),
            Edit::RemoveFarCars => "far-cars-removed".into(),
            Edit::MoveFarCars => "far-cars-moved".into(),
            Edit::ToggleEgoCar => "ego-lane-car-toggled".into(),
            Edit::Recolour => "recoloured".into(),
            Edit::Relight => "relit".into(),
        }
    }

    /// What the edit does, as a person reads it.
    pub fn describe(&self) -> String {
        let side = |r: usize| side_of(r).name();
        match *self {
            Edit::RemoveCause(r) => match r % 3 {
                0 => format!("the obstacle in the {} lane removed", side(r)),
                1 => format!("an empty lane where the {} verge was", side(r)),
                _ => format!("the solid line on the {} painted dashed", side(r)),
            },
            Edit::MoveObstaclesFar(r) => format!("the obstacle in the {} lane moved beyond the near range", side(r)),
            Edit::RemoveObject(Object::Car(i)) => format!("car {i} removed"),
            Edit::RemoveObject(Object::Marking(s)) => format!("the solid line on the {} painted dashed", s.name()),
            Edit::RemoveObject(Object::Verge(s)) => format!("an empty lane where the {} verge was", s.name()),
            Edit::RemoveFarCars => "the far cars removed".into(),
            Edit::MoveFarCars => "the far cars moved".into(),
            Edit::ToggleEgoCar => "the car ahead in the ego lane added or removed".into(),
            Edit::Recolour => "sky, buildings and trees recoloured".into(),
            Edit::Relight => "the lighting shifted".into(),
        }
    }

    /// Whether the edit is meant to change no label.
    pub fn is_invariance(&self) -> bool {
        Edit::INVARIANCE.contains(self)
    }

    /// A seed for the choices this edit makes, distinct per edit.
    fn tag(&self) -> u64 {
        let bytes = self.name();
        crate::models::seeded::fnv1a64(bytes.as_bytes())
    }
}

impl Scene {
    /// This scene with `edit` applied, or `None` where the edit does not apply (no such
    /// cause, no far car, …).
    pub fn edited(&self, edit: Edit) -> Option<Scene> {
        let mut rng = Rng::new(ria_kernels::dropout::splitmix64(self.edit_seed ^ edit.tag()));
        let mut s = self.clone();
        let reasons = self.reasons();
        match edit {
            Edit::RemoveCause(r) if r < 6 && reasons[r] => match r % 3 {
                0 => s.cars.retain(|c| !self.is_obstacle(c, side_of(r))),
                1 => s.add_lane(side_of(r), &mut rng),
                _ => s.solid[self.ego_boundary(side_of(r))] = false,
            },
            Edit::MoveObstaclesFar(r) if r % 3 == 0 && r < 6 && reasons[r] => {
                for car in s.cars.iter_mut().filter(|c| self.is_obstacle(c, side_of(r))) {
                    car.depth = rng.uniform(FAR as f64 + 0.02, 0.7) as f32;
                }
            }
            Edit::RemoveObject(object) => match object {
                Object::Car(i) if i < s.cars.len() => {
                    s.cars.remove(i);
                }
                Object::Marking(side) if reasons[side.first_reason() + 2] => s.solid[self.ego_boundary(side)] = false,
                Object::Verge(side) if reasons[side.first_reason() + 1] => s.add_lane(side, &mut rng),
                _ => return None,
            },
            Edit::RemoveFarCars | Edit::MoveFarCars => {
                let far = |c: &Car| c.depth >= FAR && c.lane != self.ego;
                if !self.cars.iter().any(far) {
                    return None;
                }
                if edit == Edit::RemoveFarCars {
                    s.cars.retain(|c| !far(c));
                } else {
                    for car in s.cars.iter_mut().filter(|c| far(c)) {
                        car.depth = rng.uniform(FAR as f64, 0.85) as f32;
                    }
                }
            }
            Edit::ToggleEgoCar => {
                if self.cars.iter().any(|c| c.lane == self.ego) {
                    s.cars.retain(|c| c.lane != self.ego);
                } else {
                    // Where the sampler places cars ahead in the ego lane.
                    let depth = rng.uniform(0.25, 0.85) as f32;
                    s.cars.push(Car { lane: self.ego, depth, color: car_color(&mut rng) });
                }
            }
            Edit::Recolour => {
                s.sky_top = sample_sky(&mut rng);
                for b in &mut s.buildings {
                    b.color = sample_building_color(&mut rng);
                }
                for t in &mut s.trees {
                    t.leaves = sample_leaves(&mut rng);
                }
            }
            Edit::Relight => {
                // Within the sampler's gains, [0.75, 1.2].
                let shift = rng.uniform(0.15, 0.225) as f32;
                s.lighting.gain += if s.lighting.gain > 0.975 { -shift } else { shift };
                s.lighting.tint = sample_tint(&mut rng);
            }
            _ => return None,
        }
        Some(s)
    }

    /// An empty lane beside the ego lane on `side`, where the verge was: the old edge
    /// line becomes a dashed marking between the lanes, and a solid edge line bounds the
    /// new lane. Lane and boundary indices shift by one when the lane is added on the
    /// left, so everything keeps its place in the picture.
    fn add_lane(&mut self, side: Side, rng: &mut Rng) {
        let phase = rng.uniform(0.0, DASH_PERIOD as f64) as f32;
        match side {
            Side::Left => {
                self.ego += 1;
                for car in &mut self.cars {
                    car.lane += 1;
                }
                for shadow in &mut self.shadows {
                    shadow.b0 += 1.0;
                    shadow.b1 += 1.0;
                }
                self.solid.insert(0, true);
                self.dash_phase.insert(0, phase);
                // Where a solid edge counts as the solid line (the bdd-oia preset), the
                // old edge keeps its paint: that reason stays as it was.
                if !self.edge_lines_count {
                    self.solid[1] = false;
                }
                if let Some(&paint) = self.marking_paint.first() {
                    self.marking_paint.insert(0, paint);
                }
            }
            Side::Right => {
                if !self.edge_lines_count {
                    self.solid[self.lanes] = false;
                }
                self.solid.push(true);
                self.dash_phase.push(phase);
                if let Some(&paint) = self.marking_paint.last() {
                    self.marking_paint.push(paint);
                }
            }
        }
        self.lanes += 1;
    }

    /// The causes of this scene's reasons, each an object an edit can remove: the
    /// obstacles (near cars in the lanes beside ego), the solid markings beside the ego
    /// lane, the verges beside it.
    pub fn causes(&self) -> Vec<Object> {
        let reasons = self.reasons();
        let mut objects: Vec<Object> = (0..self.cars.len())
            .filter(|&i| Side::BOTH.iter().any(|&s| self.is_obstacle(&self.cars[i], s)))
            .map(Object::Car)
            .collect();
        for side in Side::BOTH {
            if reasons[side.first_reason() + 2] {
                objects.push(Object::Marking(side));
            }
            if reasons[side.first_reason() + 1] {
                objects.push(Object::Verge(side));
            }
        }
        objects
    }

    /// Where an object lies, as its reason mask would draw it (bit 0): a car's padded
    /// box, the marking's strip, the verge's band.
    pub fn object_mask(&self, object: Object) -> MaskCanvas {
        let mut mask = MaskCanvas::new(self.width, self.height);
        match object {
            Object::Car(i) => {
                if let Some(car) = self.cars.get(i) {
                    let (x0, y0, x1, y1) = self.car_region(car);
                    mask.rect(x0, y0, x1, y1, 0);
                }
            }
            Object::Marking(side) => mask.polygon(&self.marking_region(side), 0),
            Object::Verge(side) => mask.polygon(&self.verge_region(side), 0),
        }
        mask
    }

    /// The counterfactuals of this scene: for each reason that holds, its cause removed;
    /// for each obstacle reason also the obstacles moved beyond FAR.
    pub fn causal_edits(&self) -> Vec<Edit> {
        let reasons = self.reasons();
        let mut edits = Vec::new();
        for r in (0..6).filter(|&r| reasons[r]) {
            edits.push(Edit::RemoveCause(r));
            if r % 3 == 0 {
                edits.push(Edit::MoveObstaclesFar(r));
            }
        }
        edits
    }

    /// The invariance edits that apply to this scene.
    pub fn invariance_edits(&self) -> Vec<Edit> {
        Edit::INVARIANCE.into_iter().filter(|&e| self.edited(e).is_some()).collect()
    }

    /// The pixels an edit may change (bit 0), for the edits that change one object; `None`
    /// for invariance edits, which may change any pixel.
    pub fn changed_region(&self, edit: Edit) -> Option<MaskCanvas> {
        let edited = self.edited(edit)?;
        let mut region = MaskCanvas::new(self.width, self.height);
        let mut cars = |scene: &Scene, pick: &dyn Fn(usize, &Car) -> bool| {
            for (_, car) in scene.cars.iter().enumerate().filter(|(i, c)| pick(*i, c)) {
                let (x0, y0, x1, y1) = scene.car_region(car);
                region.rect(x0, y0, x1, y1, 0);
            }
        };
        match edit {
            Edit::RemoveCause(r) | Edit::MoveObstaclesFar(r) if r % 3 == 0 => {
                let side = side_of(r);
                cars(self, &|_, c| self.is_obstacle(c, side));
                // Moved cars keep their index: draw their new boxes too.
                let moved: Vec<usize> =
                    (0..self.cars.len()).filter(|&i| self.is_obstacle(&self.cars[i], side)).collect();
                if edit == Edit::MoveObstaclesFar(r) {
                    cars(&edited, &|i, _| moved.contains(&i));
                }
            }
            Edit::RemoveObject(Object::Car(i)) => cars(self, &|j, _| j == i),
            Edit::RemoveCause(r) if r % 3 == 2 => self.marking_change(side_of(r), &mut region),
            Edit::RemoveObject(Object::Marking(side)) => self.marking_change(side, &mut region),
            Edit::RemoveCause(r) => self.lane_change(&edited, side_of(r), &mut region),
            Edit::RemoveObject(Object::Verge(side)) => self.lane_change(&edited, side, &mut region),
            _ => return None,
        }
        if self.capture.motion_blur > 0 {
            region = widened(&region, self.capture.motion_blur);
        }
        Some(region)
    }

    fn marking_change(&self, side: Side, region: &mut MaskCanvas) {
        region.polygon(&self.strip(self.ego_boundary(side) as f32, 0.0, 1.0, self.width as f32 * 0.035), 0);
    }

    fn lane_change(&self, edited: &Scene, side: Side, region: &mut MaskCanvas) {
        let edge = match side {
            Side::Left => 0.0,
            Side::Right => self.lanes as f32,
        };
        let (b0, b1) = match side {
            Side::Left => (edge - 1.1, edge + 0.1),
            Side::Right => (edge - 0.1, edge + 1.1),
        };
        region.polygon(&self.band(b0, b1, 0.0, 1.0), 0);
        for (scene, sign) in [(self, &self.sign), (edited, &edited.sign)] {
            if let Some(sign) = sign.as_ref().filter(|s| s.side == side) {
                let (x0, y0, x1, y1) = scene.sign_box(sign);
                region.rect(x0, y0, x1, y1, 0);
            }
        }
    }
}

/// A region grown along rows by k pixels each way: where a motion blur of k pixels can
/// carry a change.
fn widened(region: &MaskCanvas, k: usize) -> MaskCanvas {
    let (w, h) = (region.width, region.height);
    let mut out = MaskCanvas::new(w, h);
    for y in 0..h {
        let row = &region.bits[y * w..(y + 1) * w];
        for x in (0..w).filter(|&x| row[x] & 1 == 1) {
            for o in &mut out.bits[y * w + x.saturating_sub(k)..y * w + (x + k + 1).min(w)] {
                *o |= 1;
            }
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::data::synthetic::{preset_scene_for, scene_for, Preset};

    /// 300 of the default scenes, each of the first 200 followed by a scene of the
    /// bdd-oia preset (unless it is ambiguous: the loader leaves those out).
    fn scenes() -> impl Iterator<Item = Scene> {
        (0..300).flat_map(|i| {
            let preset = preset_scene_for(Preset::BddOia, 12, i, 224, 128);
            std::iter::once(scene_for(11, i, 224, 128)).chain((i < 200 && !preset.is_ambiguous()).then_some(preset))
        })
    }

    #[test]
    fn a_counterfactual_differs_from_its_scene_in_exactly_the_removed_reason() {
        let mut seen = [0usize; 6];
        for scene in scenes() {
            let before = scene.reasons();
            for edit in scene.causal_edits() {
                let (Edit::RemoveCause(r) | Edit::MoveObstaclesFar(r)) = edit else { unreachable!() };
                let after = scene.edited(edit).expect("a causal edit of a reason that holds applies").reasons();
                for k in 0..6 {
                    assert_eq!(after[k], before[k] != (k == r), "{}: reason {k} after {}", edit.name(), edit.name());
                }
                seen[r] += 1;
            }
        }
        assert!(seen.iter().all(|&n| n > 20), "each reason's counterfactual is tried: {seen:?}");
    }

    #[test]
    fn an_invariance_edit_changes_no_label() {
        let mut applied = [0usize; 5];
        for scene in scenes() {
            for edit in scene.invariance_edits() {
                let edited = scene.edited(edit).unwrap();
                assert_eq!(edited.reasons(), scene.reasons(), "{}", edit.name());
                assert_ne!(edited, scene, "{} changes the scene", edit.name());
                applied[Edit::INVARIANCE.iter().position(|&e| e == edit).unwrap()] += 1;
            }
        }
        assert!(applied.iter().all(|&n| n > 20), "every invariance edit is tried: {applied:?}");
    }

    /// Every pixel that an object's edit changes lies inside the region the module's
    /// table names; and the edit changes some pixel.
    #[test]
    fn a_counterfactual_changes_pixels_only_where_the_docs_say() {
        for scene in scenes().take(120) {
            let before = scene.picture();
            let causal = scene.causal_edits();
            let cars = (0..scene.cars.len()).map(|i| Edit::RemoveObject(Object::Car(i)));
            let objects = scene.causes().into_iter().map(Edit::RemoveObject).chain(cars);
            for edit in causal.iter().copied().chain(objects) {
                let after = scene.edited(edit).unwrap().picture();
                let region = scene.changed_region(edit).unwrap();
                let mut changed = 0;
                for (i, (a, b)) in before.pixels.iter().zip(&after.pixels).enumerate() {
                    if a != b {
                        changed += 1;
                        assert_eq!(
                            region.bits[i] & 1,
                            1,
                            "{}: pixel ({}, {}) changed outside the region",
                            edit.name(),
                            i % scene.width,
                            i / scene.width
                        );
                    }
                }
                // A removed car may have been hidden behind a nearer one, or outside the
                // frame; a cause never is.
                let cause = matches!(edit, Edit::RemoveObject(o) if scene.causes().contains(&o));
                assert!(changed > 0 || !(causal.contains(&edit) || cause), "{} changes the picture", edit.name());
            }
        }
    }

    #[test]
    fn an_edit_is_the_same_every_time_and_a_stored_scene_renders_the_same_frame() {
        for scene in scenes().take(40) {
            for edit in Edit::INVARIANCE.into_iter().chain(scene.causal_edits()) {
                assert_eq!(scene.edited(edit), scene.edited(edit));
            }
            let json = serde_json::to_string(&scene).unwrap();
            let back: Scene = serde_json::from_str(&json).unwrap();
            assert_eq!(back, scene);
            assert_eq!(back.picture().pixels, scene.picture().pixels);
        }
    }

    #[test]
    fn every_reason_has_its_causes_and_their_regions_lie_in_its_mask() {
        for scene in scenes().take(60) {
            let masks = scene.masks();
            let mut reasons = [false; 6];
            for object in scene.causes() {
                let m = scene.object_mask(object);
                assert!(m.bits.contains(&1), "{object:?} has a region");
                // A cause's region lies inside its reason's mask (which is the union of
                // its causes' regions).
                let r = match object {
                    Object::Car(i) => {
                        let c = &scene.cars[i];
                        Side::BOTH.into_iter().find(|&s| scene.is_obstacle(c, s)).unwrap().first_reason()
                    }
                    Object::Verge(s) => s.first_reason() + 1,
                    Object::Marking(s) => s.first_reason() + 2,
                };
                reasons[r] = true;
                let inside = m.bits.iter().zip(&masks.bits).filter(|(o, _)| **o == 1).all(|(_, b)| b >> r & 1 == 1);
                assert!(inside, "{object:?}'s region lies inside reason {r}'s mask");
            }
            assert_eq!(reasons, scene.reasons(), "every reason that holds has a cause, and no other");
        }
    }
}
