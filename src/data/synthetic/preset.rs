//! The `bdd-oia` preset: scenes whose six reasons are drawn with BDD-OIA's joint
//! distribution and whose pictures are as hard as dash-cam frames, so that a model of the
//! demo's size does not saturate on them.
//!
//! **Labels.** A frame's reason set is drawn from [`BDD_OIA_JOINT`], the count of each of
//! the 64 sets of the six reasons among the 11,299 frames of BDD-OIA's public label files
//! (`input/gt_4a_21r_{train,val,test}.json` of TiezWan/Decision-Explanation-BDDOIA-LXMERT,
//! reasons 15–20 of the 21; a set's index has reason k as bit k), and the scene is built
//! to have it:
//! - "no lane" on a side: the ego lane is the road's outermost there;
//! - "solid line": the marking between ego and that side is solid; where there is no lane,
//!   a solid road edge counts (`Scene::edge_lines_count`: BDD-OIA's annotators mark both
//!   for 2 % of its frames);
//! - "obstacles": one or two cars nearer than NEAR in the lane beside ego. A set with
//!   obstacles *and* no lane on one side (0.35 % of BDD-OIA's frames: a car on the
//!   shoulder) is drawn without the obstacle, the one departure from the table.
//!
//! **Ambiguity.** 6 % of the frames with a lane beside ego get a car there within
//! [`AMBIGUOUS`] of NEAR; such frames are marked "confuse" in the actions file, as BDD-OIA
//! marks its own, and the loader skips them the same way. Other cars beside ego stand as
//! close to the boundary as 0.02 in depth, instead of the default scenes' gap to FAR.
//!
//! **Appearance.** Day (55 %), dusk (20 %) or night (25 %) lighting with sensor noise
//! (more at night); fog, rain and glare (15 % each), motion blur (30 %), JPEG quality
//! 35–80; markings worn to 25–100 % paint; cars in every lane, near ones hiding the
//! markings and the cars behind them; camera height, pitch and field of view varied
//! (horizon at 30–52 % of the height, a lane 30–60 % of the width at the bottom row).
//!
//! **Frames** are 1280×720 (`ria generate --preset bdd-oia`), BDD-OIA's size, and the
//! loader resizes them to the model's input as it does BDD-OIA's (the paper: 180×320;
//! the demo: 128×224).

use super::scene::{car_color, Capture, Car, Scene, Side, AMBIGUOUS, NEAR};
use crate::rng::Rng;

/// Frames of BDD-OIA's public labels per set of the six reasons (reason k as bit k:
/// obstacles left, no lane left, solid left, obstacles right, no lane right, solid right).
pub const BDD_OIA_JOINT: [u32; 64] = [
    3878, 462, 442, 3, 442, 61, 94, 0, //
    727, 1031, 363, 3, 541, 98, 57, 0, //
    592, 416, 318, 2, 328, 25, 5, 0, //
    16, 4, 3, 1, 2, 0, 0, 0, //
    175, 123, 95, 2, 501, 52, 35, 0, //
    39, 39, 20, 1, 105, 45, 11, 0, //
    49, 25, 5, 0, 41, 4, 17, 0, //
    1, 0, 0, 0, 0, 0, 0, 0,
];

/// BDD-OIA's frame size (height, width).
pub const FRAME: (usize, usize) = (720, 1280);

/// Which scenes `ria generate` draws.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, clap::ValueEnum)]
pub enum Preset {
    /// The demo's scenes: reasons roughly balanced, clear pictures.
    #[default]
    Default,
    /// BDD-OIA's reason statistics and dash-cam conditions (this module).
    BddOia,
}

/// A reason set drawn from the table: its six reasons.
pub fn draw_reasons(rng: &mut Rng) -> [bool; 6] {
    let total: u32 = BDD_OIA_JOINT.iter().sum();
    let mut u = rng.range(0, total as usize - 1) as u32;
    let mut bits = 0;
    for (k, &n) in BDD_OIA_JOINT.iter().enumerate() {
        if u < n {
            bits = k;
            break;
        }
        u -= n;
    }
    std::array::from_fn(|k| bits >> k & 1 == 1)
}

/// The reasons a preset scene is built to have: `wanted` with an obstacle dropped where
/// that side has no lane.
pub fn drawable(wanted: [bool; 6]) -> [bool; 6] {
    let mut r = wanted;
    for k in [0, 3] {
        if r[k + 1] {
            r[k] = false;
        }
    }
    r
}

/// A scene of the preset with the reasons `wanted` (after [`drawable`]).
pub fn sample_bdd_oia(rng: &mut Rng, width: usize, height: usize) -> Scene {
    let wanted = drawable(draw_reasons(rng));
    let mut s = Scene::sample(rng, width, height);
    let (w, h) = (width as f32, height as f32);
    // Lanes: the ego lane, a lane beside it on each side that has one, and up to one more.
    let left = if wanted[1] { 0 } else { 1 + rng.range(0, 1) };
    let right = if wanted[4] { 0 } else { 1 + rng.range(0, 1) };
    s.lanes = left + 1 + right;
    s.ego = left;
    s.edge_lines_count = true;
    s.solid = (0..=s.lanes)
        .map(|b| {
            if b == s.ego {
                wanted[2]
            } else if b == s.ego + 1 {
                wanted[5]
            } else if b == 0 || b == s.lanes {
                rng.next_f64() < 0.8
            } else {
                rng.next_f64() < 0.45
            }
        })
        .collect();
    s.dash_phase = (0..=s.lanes).map(|_| rng.uniform(0.0, super::scene::DASH_PERIOD as f64) as f32).collect();
    s.marking_paint = (0..=s.lanes).map(|_| rng.uniform(0.25, 1.0) as f32).collect();
    s.cars = cars(rng, &s, wanted);
    s.camera.horizon = h * rng.uniform(0.30, 0.52) as f32;
    s.camera.vanish_x = w * rng.uniform(0.40, 0.60) as f32;
    s.camera.lane_width = w * rng.uniform(0.30, 0.60) as f32;
    s.camera.ego_offset = w * rng.uniform(-0.10, 0.10) as f32;
    s.camera.curvature = w * rng.uniform(-0.20, 0.20) as f32;
    light(rng, &mut s);
    s.capture = capture(rng, &s);
    s
}

/// The cars: obstacles where wanted, cars beside ego beyond NEAR elsewhere (some just
/// beyond it), now and then an ambiguous one, and cars in the other lanes and ahead.
fn cars(rng: &mut Rng, s: &Scene, wanted: [bool; 6]) -> Vec<Car> {
    let mut cars = Vec::new();
    let clear = NEAR + AMBIGUOUS + 0.005;
    for side in Side::BOTH {
        let Some(lane) = s.lane_beside(side) else { continue };
        if wanted[side.first_reason()] {
            for _ in 0..rng.range(1, 2) {
                let depth = rng.uniform(0.04, (NEAR - AMBIGUOUS - 0.005) as f64) as f32;
                cars.push(Car { lane, depth, color: car_color(rng) });
            }
        }
        for _ in 0..rng.range(0, 2) {
            let depth = if rng.next_f64() < 0.4 {
                rng.uniform(clear as f64, clear as f64 + 0.08)
            } else {
                rng.uniform(clear as f64, 0.85)
            };
            cars.push(Car { lane, depth: depth as f32, color: car_color(rng) });
        }
    }
    let beside: Vec<usize> = Side::BOTH.iter().filter_map(|&d| s.lane_beside(d)).collect();
    if !beside.is_empty() && rng.next_f64() < 0.06 {
        let lane = beside[rng.range(0, beside.len() - 1)];
        let depth = NEAR + rng.uniform(-(AMBIGUOUS as f64) * 0.9, AMBIGUOUS as f64 * 0.9) as f32;
        cars.push(Car { lane, depth, color: car_color(rng) });
    }
    for lane in (0..s.lanes).filter(|l| !beside.contains(l)) {
        let ego = lane == s.ego;
        for _ in 0..rng.range(0, if ego { 1 } else { 2 }) {
            let depth = if ego { rng.uniform(0.2, 0.85) } else { rng.uniform(0.04, 0.85) };
            cars.push(Car { lane, depth: depth as f32, color: car_color(rng) });
        }
    }
    cars
}

/// Day, dusk or night, with sensor noise.
fn light(rng: &mut Rng, s: &mut Scene) {
    let jitter = |rng: &mut Rng| rng.uniform(0.95, 1.05) as f32;
    let u = rng.next_f64();
    let (gain, tint, noise) = if u < 0.55 {
        (rng.uniform(0.8, 1.2), [1.0, 1.0, 1.0], rng.uniform(0.01, 0.05))
    } else if u < 0.75 {
        (rng.uniform(0.5, 0.75), [1.1, 0.9, 0.75], rng.uniform(0.02, 0.06))
    } else {
        (rng.uniform(0.22, 0.4), [0.8, 0.85, 1.15], rng.uniform(0.04, 0.09))
    };
    s.lighting.gain = gain as f32;
    s.lighting.tint = tint.map(|t| t * jitter(rng));
    s.lighting.noise = noise as f32;
}

/// Fog, rain, glare, motion blur and JPEG quality.
fn capture(rng: &mut Rng, s: &Scene) -> Capture {
    let (w, h) = (s.width as f32, s.height as f32);
    let scale = w / 1280.0;
    let mut c = Capture { rain_seed: rng.next_u64(), ..Capture::default() };
    if rng.next_f64() < 0.15 {
        c.fog = rng.uniform(0.5, 0.9) as f32;
    }
    if rng.next_f64() < 0.15 {
        c.rain = rng.range(80, 300);
    }
    if rng.next_f64() < 0.15 {
        let (x, y) = (w * rng.uniform(0.1, 0.9) as f32, s.camera.horizon * rng.uniform(0.5, 1.1) as f32);
        c.glare = Some([x, y, h * rng.uniform(0.1, 0.35) as f32, rng.uniform(0.3, 0.8) as f32]);
    }
    if rng.next_f64() < 0.3 {
        c.motion_blur = ((rng.range(2, 8) as f32 * scale).round() as usize).max(1);
    }
    c.jpeg_quality = Some(rng.range(35, 80) as u8);
    c
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_preset_scene_has_the_reasons_it_was_built_for() {
        let mut ambiguous = 0;
        for i in 0..400u64 {
            let mut rng = Rng::new(i);
            let wanted = drawable(draw_reasons(&mut Rng::new(i)));
            let scene = sample_bdd_oia(&mut rng, 320, 180);
            scene.check().unwrap();
            if scene.is_ambiguous() {
                // Marked "confuse" and skipped by the loader: its label is a judgement call.
                ambiguous += 1;
                continue;
            }
            assert_eq!(scene.reasons(), wanted, "scene {i}");
        }
        assert!((5..=45).contains(&ambiguous), "{ambiguous} of 400 ambiguous (about 6 % of those with a lane beside)");
    }

    #[test]
    fn reason_sets_are_drawn_with_the_tables_frequencies() {
        let total: u32 = BDD_OIA_JOINT.iter().sum();
        assert_eq!(total, 11_299, "the public label files' frame count");
        let mut counts = [0usize; 64];
        let mut rng = Rng::new(5);
        let n = 200_000;
        for _ in 0..n {
            let r = draw_reasons(&mut rng);
            counts[(0..6).map(|k| (r[k] as usize) << k).sum::<usize>()] += 1;
        }
        for (k, (&got, &want)) in counts.iter().zip(&BDD_OIA_JOINT).enumerate() {
            let p = want as f64 / total as f64;
            let sd = (p * (1.0 - p) / n as f64).sqrt();
            assert!((got as f64 / n as f64 - p).abs() < 5.0 * sd + 1e-9, "set {k:06b}: {got} of {n}, table {p:.4}");
        }
    }

    /// `ria baselines --data DIR --split test` on BDD-OIA's public label files (DIR holding
    /// gt_4a_21r_{train,val,test}.json of TiezWan/Decision-Explanation-BDDOIA-LXMERT):
    /// BLEU-4, reasons F1 and mF1, actions F1 and mF1 of all true, best constant, train
    /// mode and prior sampling on its 1,467 test frames of the six reasons' subset.
    const REAL_TEST_BASELINES: [[f64; 5]; 4] = [
        [0.217, 0.429, 0.434, 0.853, 0.876],
        [0.315, 0.450, 0.328, 0.853, 0.876],
        [0.389, 0.382, 0.177, 0.853, 0.876],
        [0.275, 0.262, 0.283, 0.624, 0.704],
    ];
    /// The same on all 7,421 frames of the subset (the three files as one test split; the
    /// constants still chosen on train): the table's own distribution. The real test split
    /// is a sample of it that lies up to 0.024 away (its share of frames with a left
    /// reason is 0.761, all frames' 0.785).
    const REAL_ALL_BASELINES: [[f64; 5]; 4] = [
        [0.219, 0.433, 0.437, 0.861, 0.883],
        [0.317, 0.452, 0.329, 0.861, 0.883],
        [0.399, 0.387, 0.180, 0.861, 0.883],
        [0.277, 0.265, 0.285, 0.630, 0.709],
    ];

    /// The preset's labels, as many frames as BDD-OIA's label files and split as
    /// `ria generate` splits them, give the real labels' blind baselines: within 0.02 of
    /// those on all real frames, within 0.025 of those on the real test split.
    #[test]
    fn the_presets_blind_baselines_are_bdd_oias() {
        use crate::data::reasons::ReasonSet;
        let n = 11_299;
        let labels: Vec<Option<Vec<bool>>> = (0..n)
            .map(|i| {
                let s = super::super::preset_scene_for(Preset::BddOia, 2022, i, 320, 180);
                let r = s.reasons();
                (!s.is_ambiguous() && r.iter().any(|&x| x)).then(|| r.to_vec())
            })
            .collect();
        let ranges = super::super::split_ranges(n);
        let split = |k: usize| -> Vec<Vec<bool>> { labels[ranges[k].clone()].iter().flatten().cloned().collect() };
        let (train, test) = (split(0), split(2));
        let b = crate::eval::baselines::baselines(ReasonSet::Six, &train, &test, 200, 2022);
        let worst = |real: [[f64; 5]; 4]| {
            let mut worst: f64 = 0.0;
            for ((name, figures), real) in b.rows().iter().zip(real) {
                for (k, (got, want)) in figures.five().iter().zip(real).enumerate() {
                    eprintln!("{name} figure {k}: preset {got:.3}, BDD-OIA {want:.3}");
                    worst = worst.max((got - want).abs());
                }
            }
            worst
        };
        let (all, test) = (worst(REAL_ALL_BASELINES), worst(REAL_TEST_BASELINES));
        assert!(all <= 0.02, "the preset's baselines differ from all of BDD-OIA's frames' by up to {all:.3}");
        assert!(test <= 0.025, "the preset's baselines differ from BDD-OIA's test split's by up to {test:.3}");
    }
}
