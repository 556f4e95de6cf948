//! Shifts: a scene filmed under other conditions than its data set's, for `ria audit
//! --shifts` (the robustness section) and for the varied cameras of `ria generate
//! --vary-camera`. A shift changes how the scene is filmed, never what it holds, so the
//! labels, the causes and the counterfactual edits of a shifted scene are the scene's.
//!
//! | shift | what changes |
//! | --- | --- |
//! | `size=HxW` | the scene filmed at H × W pixels ([`Scene::at_size`]); the loader resizes the frame to the model's input |
//! | `brightness=B` | every value × B |
//! | `contrast=C` | every value's distance from mid-grey × C |
//! | `blur=S` | Gaussian blur of S pixels (the frame's) on top of the scene's own |
//! | `jpeg=Q` | stored at JPEG quality Q |
//! | `noise=N` | the sensor noise's amplitude raised by N (uniform in [−N, N) per value) |
//! | `pitch=P` | the camera pitched down by P of the frame's height: the horizon that much lower |

use super::scene::Scene;
use crate::error::{Error, Result};
use crate::rng::Rng;

/// One change of filming conditions.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Shift {
    Size { height: usize, width: usize },
    Brightness(f32),
    Contrast(f32),
    Blur(f32),
    Jpeg(u8),
    Noise(f32),
    Pitch(f32),
}

impl Shift {
    /// Parses one shift as the table writes it (`size=720x1280`, `blur=1.5`, …).
    pub fn parse(text: &str) -> Result<Shift> {
        let bad = |why: &str| Error::new(format!("shift {text:?}: {why}"));
        let (kind, value) = text.split_once('=').ok_or_else(|| {
            bad("expected KIND=VALUE, one of size=HxW, brightness=B, contrast=C, blur=S, jpeg=Q, noise=N, pitch=P")
        })?;
        let number = |lo: f32, hi: f32| -> Result<f32> {
            let v: f32 = value.trim().parse().map_err(|_| bad("the value is not a number"))?;
            if !(v.is_finite() && (lo..=hi).contains(&v)) {
                return Err(bad(&format!("the value must be a finite number in {lo}..={hi}")));
            }
            Ok(v)
        };
        let shift = match kind.trim() {
            "size" => {
                let (h, w) = value
                    .split_once('x')
                    .and_then(|(h, w)| Some((h.trim().parse::<usize>().ok()?, w.trim().parse::<usize>().ok()?)))
                    .ok_or_else(|| bad("expected size=HEIGHTxWIDTH, such as size=720x1280"))?;
                if !(16..=4096).contains(&h) || !(16..=4096).contains(&w) {
                    return Err(bad("each side must be in 16..=4096"));
                }
                Shift::Size { height: h, width: w }
            }
            "brightness" => Shift::Brightness(number(0.05, 4.0)?),
            "contrast" => Shift::Contrast(number(0.05, 4.0)?),
            "blur" => Shift::Blur(number(0.0, 16.0)?),
            "jpeg" => Shift::Jpeg(number(1.0, 100.0)? as u8).check_integer(value, bad)?,
            "noise" => Shift::Noise(number(0.0, 1.0)?),
            "pitch" => Shift::Pitch(number(-0.3, 0.3)?),
            other => return Err(bad(&format!("unknown kind {other:?}"))),
        };
        Ok(shift)
    }

    fn check_integer(self, value: &str, bad: impl Fn(&str) -> Error) -> Result<Shift> {
        if value.trim().parse::<u8>().is_err() {
            return Err(bad("the JPEG quality is a whole number in 1..=100"));
        }
        Ok(self)
    }

    /// Parses a comma-separated list of shifts (`--shifts`), refusing an empty one and
    /// any shift named twice.
    pub fn parse_list(text: &str) -> Result<Vec<Shift>> {
        let shifts: Vec<Shift> =
            text.split(',').filter(|s| !s.trim().is_empty()).map(Shift::parse).collect::<Result<_>>()?;
        if shifts.is_empty() {
            return Err(Error::new(format!("--shifts {text:?}: no shift given")));
        }
        for (k, s) in shifts.iter().enumerate() {
            if shifts[..k].contains(s) {
                return Err(Error::new(format!("--shifts: {} is given twice", s.name())));
            }
        }
        Ok(shifts)
    }

    /// The shift as the table and the JSON name it: `size=720x1280`, `blur=1.5`.
    pub fn name(&self) -> String {
        match *self {
            Shift::Size { height, width } => format!("size={height}x{width}"),
            Shift::Brightness(v) => format!("brightness={v}"),
            Shift::Contrast(v) => format!("contrast={v}"),
            Shift::Blur(v) => format!("blur={v}"),
            Shift::Jpeg(q) => format!("jpeg={q}"),
            Shift::Noise(v) => format!("noise={v}"),
            Shift::Pitch(v) => format!("pitch={v}"),
        }
    }

    /// The scene filmed under this shift (the module's table).
    pub fn apply(&self, scene: &Scene) -> Scene {
        let mut s = scene.clone();
        let c = &mut s.capture;
        match *self {
            Shift::Size { height, width } => return scene.at_size(height, width),
            Shift::Brightness(b) => c.brightness = Some(c.brightness.unwrap_or(1.0) * b),
            Shift::Contrast(k) => c.contrast = Some(c.contrast.unwrap_or(1.0) * k),
            // Gaussian blurs compose by adding their variances.
            Shift::Blur(sigma) => c.blur = (c.blur * c.blur + sigma * sigma).sqrt(),
            Shift::Jpeg(q) => c.jpeg_quality = Some(q),
            Shift::Noise(n) => s.lighting.noise += n,
            Shift::Pitch(p) => s.camera.horizon += p * s.height as f32,
        }
        s
    }
}

/// The ranges `ria generate --vary-camera` draws each frame's camera from: a quarter of
/// the frames filmed at the frame's size, the rest at 1 to 5.625 times it (a log-uniform
/// scale: 128 × 224 to 720 × 1280 for the demo's frames); brightness 0.7–1.35, contrast
/// 0.7–1.25, a blur of 0.3–1.5 pixels for 40 % of the frames, sensor noise raised by up
/// to 0.06 for 40 %, JPEG quality 30–95.
pub const VARIED_NATIVE: f64 = 0.25;
pub const VARIED_SCALE: (f64, f64) = (1.0, 5.625);
pub const VARIED_BRIGHTNESS: (f64, f64) = (0.7, 1.35);
pub const VARIED_CONTRAST: (f64, f64) = (0.7, 1.25);
pub const VARIED_BLUR: (f64, f64, f64) = (0.4, 0.3, 1.5);
pub const VARIED_NOISE: (f64, f64) = (0.4, 0.06);
pub const VARIED_JPEG: (usize, usize) = (30, 95);

/// A scene filmed by a camera drawn from `rng` in the ranges above (what it holds
/// unchanged; the sensor noise is the lighting's, whose own seed draws it).
pub fn vary_camera(scene: &Scene, rng: &mut Rng) -> Scene {
    let mut s = scene.clone();
    let c = &mut s.capture;
    let native = rng.next_f64() < VARIED_NATIVE;
    let scale = rng.uniform(VARIED_SCALE.0.ln(), VARIED_SCALE.1.ln()).exp() as f32;
    c.render_scale = (!native && scale > 1.0).then_some(scale);
    c.brightness = Some(rng.uniform(VARIED_BRIGHTNESS.0, VARIED_BRIGHTNESS.1) as f32);
    c.contrast = Some(rng.uniform(VARIED_CONTRAST.0, VARIED_CONTRAST.1) as f32);
    let blurred = rng.next_f64() < VARIED_BLUR.0;
    let sigma = rng.uniform(VARIED_BLUR.1, VARIED_BLUR.2) as f32;
    c.blur = if blurred { sigma } else { 0.0 };
    c.jpeg_quality = Some(rng.range(VARIED_JPEG.0, VARIED_JPEG.1) as u8);
    let noisier = rng.next_f64() < VARIED_NOISE.0;
    let extra = rng.uniform(0.0, VARIED_NOISE.1) as f32;
    if noisier {
        s.lighting.noise += extra;
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::data::synthetic::scene_for;

    #[test]
    fn shifts_parse_as_they_are_named_and_bad_ones_are_refused_by_name() {
        for text in
            ["size=720x1280", "brightness=0.6", "contrast=1.5", "blur=1.5", "jpeg=30", "noise=0.05", "pitch=-0.04"]
        {
            assert_eq!(Shift::parse(text).unwrap().name(), text);
        }
        let list = Shift::parse_list("size=180x320, blur=2").unwrap();
        assert_eq!(list, vec![Shift::Size { height: 180, width: 320 }, Shift::Blur(2.0)]);
        for (bad, says) in [
            ("blur", "KIND=VALUE"),
            ("blur=nan", "finite"),
            ("brightness=inf", "finite"),
            ("jpeg=30.5", "whole number"),
            ("jpeg=0", "1..=100"),
            ("size=720", "HEIGHTxWIDTH"),
            ("size=8x8", "16..=4096"),
            ("zoom=2", "unknown kind"),
        ] {
            let e = Shift::parse(bad).unwrap_err().to_string();
            assert!(e.contains(bad) && e.contains(says), "{bad}: {e}");
        }
        assert!(Shift::parse_list("blur=1,blur=1").unwrap_err().to_string().contains("twice"));
        assert!(Shift::parse_list(" , ").unwrap_err().to_string().contains("no shift"));
    }

    /// A shift changes how a scene is filmed, never what it holds: the labels and the
    /// causes stay, and the frame changes.
    #[test]
    fn a_shifted_scene_keeps_its_labels_and_changes_its_frame() {
        let shifts =
            Shift::parse_list("size=180x320,brightness=0.6,contrast=0.5,blur=1.5,jpeg=30,noise=0.05,pitch=0.05")
                .unwrap();
        for i in 0..20 {
            let scene = scene_for(3, i, 224, 128);
            for shift in &shifts {
                let shifted = shift.apply(&scene);
                shifted.check().unwrap();
                assert_eq!(shifted.reasons(), scene.reasons(), "{}", shift.name());
                assert_eq!(shifted.causes(), scene.causes(), "{}", shift.name());
                let (a, b) = (
                    crate::data::synthetic::frame_rgb(&scene).unwrap(),
                    crate::data::synthetic::frame_rgb(&shifted).unwrap(),
                );
                assert!(a.dimensions() != b.dimensions() || a != b, "{} changes the frame", shift.name());
            }
        }
    }

    /// A scene filmed at twice its size has its geometry twice as large: the masks of the
    /// scaled scene, pooled 2 × 2, are the scene's masks wherever the four agree.
    #[test]
    fn a_scene_at_another_size_is_the_same_scene_scaled() {
        for i in 0..10 {
            let scene = scene_for(5, i, 224, 128);
            let big = scene.at_size(256, 448);
            let (small, large) = (scene.masks(), big.masks());
            let (mut agree, mut total) = (0, 0);
            for y in 0..128 {
                for x in 0..224 {
                    let at = |dx, dy| large.bits[(2 * y + dy) * 448 + 2 * x + dx];
                    let four = [at(0, 0), at(1, 0), at(0, 1), at(1, 1)];
                    if four.iter().all(|&b| b == four[0]) {
                        total += 1;
                        agree += (four[0] == small.bits[y * 224 + x]) as usize;
                    }
                }
            }
            assert!(agree as f64 >= 0.995 * total as f64, "scene {i}: {agree} of {total} uniform 2×2 blocks agree");
            assert_eq!(big.at_size(128, 224).camera, scene.camera, "scaling back is the scene again");
        }
    }

    /// A frame filmed larger and resized is what the loader makes of the larger frame:
    /// the two differ by at most the 8-bit rounding of the resize's input.
    #[test]
    fn a_render_scale_films_the_scaled_scene_and_resizes_it() {
        let scene = scene_for(8, 1, 224, 128);
        let mut filmed = scene.clone();
        filmed.capture.render_scale = Some(2.5);
        let big = scene.at_size(320, 560).frame();
        let resized = image::imageops::resize(&big, 224, 128, image::imageops::FilterType::Triangle);
        assert_eq!(filmed.frame(), resized);
        assert_ne!(filmed.frame(), scene.frame(), "filmed larger, the frame is smoother");
    }

    #[test]
    fn a_varied_camera_stays_in_its_ranges_and_keeps_the_scene() {
        let mut rng = Rng::new(4);
        let (mut blurred, mut noisier, mut native) = (0, 0, 0);
        for i in 0..200 {
            let scene = scene_for(6, i, 224, 128);
            let v = vary_camera(&scene, &mut rng);
            v.check().unwrap();
            let c = &v.capture;
            assert!(c.render_scale.is_none_or(|k| (1.0..=5.625).contains(&k)));
            assert!((0.7..=1.35).contains(&c.brightness.unwrap()) && (0.7..=1.25).contains(&c.contrast.unwrap()));
            assert!((30..=95).contains(&c.jpeg_quality.unwrap()));
            blurred += (c.blur > 0.0) as usize;
            native += c.render_scale.is_none() as usize;
            let extra = v.lighting.noise - scene.lighting.noise;
            assert!((0.0..=0.06).contains(&extra), "sensor noise raised by {extra}");
            noisier += (extra > 0.0) as usize;
            let mut back = v.clone();
            back.capture = scene.capture.clone();
            back.lighting.noise = scene.lighting.noise;
            assert_eq!(back, scene, "only the capture and the sensor noise change");
        }
        assert!((50..=110).contains(&blurred), "{blurred} of 200 blurred (40 %)");
        assert!((50..=110).contains(&noisier), "{noisier} of 200 noisier (40 %)");
        assert!((30..=70).contains(&native), "{native} of 200 filmed at the frame's size (25 %)");
    }
}
