//! The embedded default data set: seeded synthetic driving scenes written in BDD-OIA's
//! layout (see `data::bddoia`), so the loader that reads BDD-OIA reads them too, with
//! each frame's scene parameters beside the labels (`scenes.jsonl`), so that any later
//! command can re-render a frame and its counterfactuals (edit.rs) exactly.

mod capture;
pub mod edit;
pub mod preset;
mod render;
pub mod scene;
pub mod shift;

pub use edit::{Edit, Object};
pub use preset::Preset;
pub use scene::{Scene, Side};
pub use shift::Shift;

use crate::data::reasons::SIX_IN_BDD_OIA;
use crate::error::{Error, Result};
use crate::rng::Rng;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};
use serde_json::json;
use std::collections::HashMap;
use std::path::Path;

/// Shares of the frames in the train, val and test files.
pub const SPLIT_SHARES: [(&str, f64); 3] = [("train", 0.7), ("val", 0.15), ("test", 0.15)];

/// The file beside the labels holding every frame's scene, one JSON object a line.
pub const SCENES_FILE: &str = "scenes.jsonl";

/// The renderer's version, stored with every scene: a scene re-rendered by another
/// version could paint another frame, so such a file is refused (`load_scenes`).
pub const GENERATOR: u32 = 2;

/// JPEG quality of the written frames.
pub const JPEG_QUALITY: u8 = 92;

#[derive(Clone, Debug, PartialEq)]
pub struct GenerateReport {
    pub count: usize,
    /// How many frames carry each of the six reasons.
    pub reason_counts: [usize; 6],
    pub per_split: Vec<(String, usize)>,
    /// Counterfactual and invariance images written (with `counterfactuals`).
    pub counterfactuals: usize,
    /// Frames marked "confuse" (`Scene::is_ambiguous`; not counted in `reason_counts`).
    pub confuse: usize,
}

/// What to write.
#[derive(Clone, Debug, PartialEq)]
pub struct GenerateConfig {
    pub count: usize,
    pub seed: u64,
    pub width: usize,
    pub height: usize,
    pub overwrite: bool,
    /// Also write every frame's counterfactuals and invariance edits as images
    /// (`counterfactuals/`), for a person to look at.
    pub counterfactuals: bool,
    /// Counterfactual pairs as training data: every second training frame is the frame
    /// before it with one of its causes removed (or, for a scene without a reason, an
    /// invariance edit), recorded as its twin in `scenes.jsonl` (`ria train
    /// --pair-twins` keeps each pair in one batch).
    pub twins: bool,
    /// Which scenes (preset.rs).
    pub preset: Preset,
    /// Every frame filmed by its own camera, drawn at random (shift.rs, `vary_camera`):
    /// another resolution resized, brightness, contrast, blur, JPEG quality. The scenes
    /// are those of the same seed without it.
    pub vary_camera: bool,
    /// Every frame filmed under this shift too (shift.rs; after its own camera).
    pub shift: Option<Shift>,
}

/// One line of `scenes.jsonl`.
#[derive(Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct SceneLine {
    file_name: String,
    generator: u32,
    scene: Scene,
    /// A twin: the frame it was made from, and the edit that made it.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    twin_of: Option<String>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    edit: Option<Edit>,
}

/// The twin of a scene: one of its causes removed (`RemoveCause`, chosen by the scene's
/// own edit seed), or for a scene without a reason one of its invariance edits.
pub fn twin(scene: &Scene) -> Option<(Edit, Scene)> {
    let causes: Vec<Edit> = scene.causal_edits().into_iter().filter(|e| matches!(e, Edit::RemoveCause(_))).collect();
    let edits = if causes.is_empty() { scene.invariance_edits() } else { causes };
    let edit = *edits.get(Rng::new(scene.edit_seed ^ 0x7477_696E).range(0, edits.len().max(1) - 1))?;
    Some((edit, scene.edited(edit)?))
}

/// The scene of frame `index` of the data set with this seed: each frame has its own
/// generator, so frames do not depend on the thread count or on one another.
pub fn scene_for(seed: u64, index: usize, width: usize, height: usize) -> Scene {
    preset_scene_for(Preset::Default, seed, index, width, height)
}

/// The generator of frame `index`'s camera under `--vary-camera`: its own stream, so the
/// scenes are those the seed draws without it.
fn camera_rng(seed: u64, index: usize) -> Rng {
    let mixed = seed ^ (index as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15) ^ 0x6361_6D65_7261;
    Rng::new(ria_kernels::dropout::splitmix64(ria_kernels::dropout::splitmix64(mixed)))
}

/// [`scene_for`] of a preset.
pub fn preset_scene_for(preset: Preset, seed: u64, index: usize, width: usize, height: usize) -> Scene {
    let mut rng = Rng::new(ria_kernels::dropout::splitmix64(seed ^ (index as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15)));
    match preset {
        Preset::Default => Scene::sample(&mut rng, width, height),
        Preset::BddOia => preset::sample_bdd_oia(&mut rng, width, height),
    }
}

/// A scene's frame as the data set stores it: rendered, then JPEG at its capture's
/// quality ([`JPEG_QUALITY`] unless it says otherwise).
pub fn frame_jpeg(scene: &Scene) -> Result<Vec<u8>> {
    let mut bytes = Vec::new();
    let quality = scene.capture.jpeg_quality.unwrap_or(JPEG_QUALITY);
    let mut enc = image::codecs::jpeg::JpegEncoder::new_with_quality(&mut bytes, quality);
    enc.encode_image(&scene.frame()).map_err(|e| Error::new(format!("encoding a scene's JPEG: {e}")))?;
    Ok(bytes)
}

/// A scene's frame as the model reads it from the data set: the JPEG decoded.
pub fn frame_rgb(scene: &Scene) -> Result<image::RgbImage> {
    crate::data::image::decode_rgb(&frame_jpeg(scene)?, "a rendered scene")
}

/// Writes `count` frames (JPEG), their masks (PNG, bit r for reason r), their scenes
/// (`scenes.jsonl`) and the two JSON files of each split into `out`. Refuses a folder
/// that holds anything unless `overwrite`.
pub fn generate(
    out: &Path,
    count: usize,
    seed: u64,
    width: usize,
    height: usize,
    overwrite: bool,
) -> Result<GenerateReport> {
    let cfg = GenerateConfig {
        count,
        seed,
        width,
        height,
        overwrite,
        counterfactuals: false,
        twins: false,
        preset: Preset::Default,
        vary_camera: false,
        shift: None,
    };
    generate_into(out, &cfg)
}

/// [`generate`] with every setting.
pub fn generate_into(out: &Path, cfg: &GenerateConfig) -> Result<GenerateReport> {
    let (count, width, height) = (cfg.count, cfg.width, cfg.height);
    if count < 3 {
        return Err(Error::new(format!("--count {count}: at least 3 frames (one per split)")));
    }
    if !(32..=4096).contains(&width) || !(32..=4096).contains(&height) {
        return Err(Error::new(format!("--size {height}x{width}: each side must be in 32..=4096")));
    }
    if out.exists() && std::fs::read_dir(out).map(|mut d| d.next().is_some()).unwrap_or(true) && !cfg.overwrite {
        return Err(Error::new(format!("{} exists and is not empty: pass --force to overwrite it", out.display())));
    }
    let images = out.join("lastframe").join("data");
    let masks = out.join("masks");
    let edits_dir = out.join("counterfactuals");
    if cfg.overwrite {
        clear_generated(out)?;
    }
    let mut dirs = vec![&images, &masks];
    if cfg.counterfactuals {
        dirs.push(&edits_dir);
    }
    for d in dirs {
        std::fs::create_dir_all(d).map_err(|e| Error::new(format!("{}: {e}", d.display())))?;
    }
    let name = |i: usize| format!("synthetic_{i:06}");
    let ranges = split_ranges(count);
    let scene_of = |i: usize| frame_scene(cfg, &ranges, i);
    let written: Vec<(Scene, Option<Edit>, Vec<String>)> = (0..count)
        .into_par_iter()
        .map(|i| -> Result<(Scene, Option<Edit>, Vec<String>)> {
            let (scene, edit) = scene_of(i);
            write_frame(&scene, &images.join(format!("{}.jpg", name(i))), &masks.join(format!("{}.png", name(i))))?;
            let edits =
                if cfg.counterfactuals { write_counterfactuals(&scene, &edits_dir, &name(i))? } else { Vec::new() };
            Ok((scene, edit, edits))
        })
        .collect::<Result<_>>()?;

    write_scene_lines(out, &written, name)?;
    if cfg.counterfactuals {
        let index: String = written.iter().flat_map(|(_, _, e)| e.iter().map(|l| l.clone() + "\n")).collect();
        crate::io::write_atomic(&edits_dir.join("index.jsonl"), index.as_bytes())?;
    }
    let labels: Vec<([bool; 6], bool)> = written.iter().map(|(s, _, _)| (s.reasons(), s.is_ambiguous())).collect();
    let per_split = write_splits(out, &labels, &ranges, width, height, name)?;
    let mut reason_counts = [0; 6];
    let confuse = labels.iter().filter(|(_, c)| *c).count();
    for (r, _) in labels.iter().filter(|(_, c)| !c) {
        for j in 0..6 {
            reason_counts[j] += r[j] as usize;
        }
    }
    let counterfactuals = written.iter().map(|(_, _, e)| e.len()).sum();
    Ok(GenerateReport { count, reason_counts, per_split, counterfactuals, confuse })
}

/// Frame i's scene and, for a twin, the edit that made it from its predecessor: with
/// twins, an odd frame of the training split is its predecessor's twin. A twin is
/// filmed by its original's camera, so the pair differs in one object.
fn frame_scene(cfg: &GenerateConfig, ranges: &[std::ops::Range<usize>], i: usize) -> (Scene, Option<Edit>) {
    let (width, height) = (cfg.width, cfg.height);
    let original = preset_scene_for(cfg.preset, cfg.seed, i, width, height);
    let (scene, edit) = match cfg.twins && ranges[0].contains(&i) && (i - ranges[0].start) % 2 == 1 {
        true => match twin(&preset_scene_for(cfg.preset, cfg.seed, i - 1, width, height)) {
            Some((edit, twin)) => (twin, Some(edit)),
            None => (original, None),
        },
        false => (original, None),
    };
    let filmed = if edit.is_some() { i - 1 } else { i };
    let scene = match cfg.vary_camera {
        true => shift::vary_camera(&scene, &mut camera_rng(cfg.seed, filmed)),
        false => scene,
    };
    (cfg.shift.map_or(scene.clone(), |s| s.apply(&scene)), edit)
}

/// scenes.jsonl: every frame's scene, in frame order.
fn write_scene_lines(
    out: &Path,
    written: &[(Scene, Option<Edit>, Vec<String>)],
    name: impl Fn(usize) -> String,
) -> Result<()> {
    let mut lines = String::new();
    for (i, (scene, edit, _)) in written.iter().enumerate() {
        let line = SceneLine {
            file_name: format!("{}.jpg", name(i)),
            generator: GENERATOR,
            scene: scene.clone(),
            twin_of: edit.map(|_| format!("{}.jpg", name(i - 1))),
            edit: *edit,
        };
        lines += &serde_json::to_string(&line).expect("a scene serializes");
        lines.push('\n');
    }
    crate::io::write_atomic(&out.join(SCENES_FILE), lines.as_bytes())
}

/// Removes what an earlier `generate` wrote into `out` (frames, masks, counterfactuals,
/// scenes and split files, by their names), so that an overwrite with fewer frames
/// leaves none of the old ones beside the new labels. Files of other names are left.
fn clear_generated(out: &Path) -> Result<()> {
    let remove = |path: &Path| match std::fs::remove_file(path) {
        Err(e) if e.kind() != std::io::ErrorKind::NotFound => Err(Error::new(format!("{}: {e}", path.display()))),
        _ => Ok(()),
    };
    let generated = |name: &str| name.starts_with("synthetic_") || name == "index.jsonl";
    for dir in [out.join("lastframe").join("data"), out.join("masks"), out.join("counterfactuals")] {
        let Ok(entries) = std::fs::read_dir(&dir) else { continue };
        for entry in entries.flatten() {
            if entry.file_name().to_str().is_some_and(generated) {
                remove(&entry.path())?;
            }
        }
    }
    remove(&out.join(SCENES_FILE))?;
    for split in ["train", "val", "test"] {
        for kind in ["actions", "reasons"] {
            remove(&out.join(format!("{split}_25k_images_{kind}.json")))?;
        }
    }
    Ok(())
}

/// A scene's frame and its mask.
fn write_frame(scene: &Scene, image: &Path, mask: &Path) -> Result<()> {
    std::fs::write(image, frame_jpeg(scene)?).map_err(|e| Error::new(format!("{}: {e}", image.display())))?;
    scene.masks().to_luma8().save(mask).map_err(|e| Error::new(format!("{}: {e}", mask.display())))
}

/// Every causal and invariance edit of a scene as `<stem>__<edit>.jpg` and its mask;
/// returns their index lines.
fn write_counterfactuals(scene: &Scene, dir: &Path, stem: &str) -> Result<Vec<String>> {
    let mut lines = Vec::new();
    for edit in scene.causal_edits().into_iter().chain(scene.invariance_edits()) {
        let edited = scene.edited(edit).expect("listed edits apply");
        let file = format!("{stem}__{}", edit.name());
        write_frame(&edited, &dir.join(format!("{file}.jpg")), &dir.join(format!("{file}.png")))?;
        let line = json!({"file_name": format!("{file}.jpg"), "of": format!("{stem}.jpg"), "edit": edit, "reasons": edited.reasons()});
        lines.push(line.to_string());
    }
    Ok(lines)
}

/// The frames of each split, in order: cut by [`SPLIT_SHARES`], each split at least one.
fn split_ranges(count: usize) -> Vec<std::ops::Range<usize>> {
    let mut start = 0;
    let mut ranges = Vec::new();
    for (k, (_, share)) in SPLIT_SHARES.iter().enumerate() {
        let end = if k + 1 == SPLIT_SHARES.len() {
            count
        } else {
            (start + ((count as f64 * share).round() as usize).max(1)).min(count - (SPLIT_SHARES.len() - 1 - k))
        };
        ranges.push(start..end);
        start = end;
    }
    ranges
}

/// The actions and reasons files of each split.
fn write_splits(
    out: &Path,
    labels: &[([bool; 6], bool)],
    ranges: &[std::ops::Range<usize>],
    width: usize,
    height: usize,
    name: impl Fn(usize) -> String,
) -> Result<Vec<(String, usize)>> {
    let mut per_split = Vec::new();
    for ((split, _), range) in SPLIT_SHARES.iter().zip(ranges) {
        let (start, end) = (range.start, range.end);
        let (mut imgs, mut anns, mut reasons) = (Vec::new(), Vec::new(), Vec::new());
        for (i, (r, confuse)) in labels.iter().enumerate().take(end).skip(start) {
            let file_name = format!("{}.jpg", name(i));
            imgs.push(json!({"id": i, "file_name": file_name, "width": width, "height": height}));
            let cannot_left = r[0] || r[1] || r[2];
            let cannot_right = r[3] || r[4] || r[5];
            let mut category = vec![1, 0, (!cannot_left) as u8, (!cannot_right) as u8];
            if *confuse {
                category.push(1); // BDD-OIA's fifth entry: "confuse", skipped by the loader
            }
            anns.push(json!({"id": i, "category": category}));
            let mut reason = [0u8; 21];
            for (j, &idx) in SIX_IN_BDD_OIA.iter().enumerate() {
                reason[idx] = r[j] as u8;
            }
            reason[1] = 1; // "road is clear": the synthetic ego lane has no near car ahead
            reasons.push(json!({"file_name": file_name, "reason": reason.to_vec()}));
        }
        let actions = json!({"images": imgs, "annotations": anns});
        crate::io::write_atomic(&out.join(format!("{split}_25k_images_actions.json")), actions.to_string().as_bytes())?;
        crate::io::write_atomic(
            &out.join(format!("{split}_25k_images_reasons.json")),
            serde_json::Value::from(reasons).to_string().as_bytes(),
        )?;
        per_split.push((split.to_string(), end - start));
    }
    Ok(per_split)
}

/// The twin pairs of a data set folder's `scenes.jsonl`: (original, twin) file names.
pub fn load_twins(root: &Path) -> Result<Vec<(String, String)>> {
    let path = root.join(SCENES_FILE);
    let text = std::fs::read_to_string(&path).map_err(|e| {
        Error::new(format!("{}: {e} (twins are recorded there; ria generate --twins writes them)", path.display()))
    })?;
    let mut pairs = Vec::new();
    for (k, line) in text.lines().enumerate().filter(|(_, l)| !l.trim().is_empty()) {
        let parsed: SceneLine =
            serde_json::from_str(line).map_err(|e| Error::new(format!("{} line {}: {e}", path.display(), k + 1)))?;
        if let Some(original) = parsed.twin_of {
            pairs.push((original, parsed.file_name));
        }
    }
    Ok(pairs)
}

/// The scenes of a data set folder by file name, or `None` when it has no
/// `scenes.jsonl` (BDD-OIA, or a synthetic set written before scenes were stored). Every
/// line is checked: its JSON, the generator version, the scene's parameters.
pub fn load_scenes(root: &Path) -> Result<Option<HashMap<String, Scene>>> {
    let path = root.join(SCENES_FILE);
    if !path.exists() {
        return Ok(None);
    }
    let text = std::fs::read_to_string(&path).map_err(|e| Error::new(format!("{}: {e}", path.display())))?;
    parse_scenes(&text, &path.display().to_string()).map(Some)
}

/// The scenes of a `scenes.jsonl` held in memory (`name` names it in errors), every
/// line checked: what the stored-scenes fuzz target drives.
pub fn parse_scenes(text: &str, name: &str) -> Result<HashMap<String, Scene>> {
    let mut scenes = HashMap::new();
    for (k, line) in text.lines().enumerate().filter(|(_, l)| !l.trim().is_empty()) {
        let at = || format!("{name} line {}", k + 1);
        let parsed: SceneLine = serde_json::from_str(line).map_err(|e| Error::new(format!("{}: {e}", at())))?;
        if parsed.generator != GENERATOR {
            return Err(Error::new(format!(
                "{}: a scene of generator version {}, this ria renders version {GENERATOR}: regenerate the data set (ria generate)",
                at(),
                parsed.generator
            )));
        }
        parsed.scene.check().map_err(|e| Error::new(format!("{}: {e}", at())))?;
        scenes.insert(parsed.file_name, parsed.scene);
    }
    Ok(scenes)
}
