//! The embedded default data set: seeded synthetic driving scenes written in BDD-OIA's
//! layout (see `data::bddoia`), so the loader that reads BDD-OIA reads them too.

pub mod scene;

use crate::data::reasons::SIX_IN_BDD_OIA;
use crate::error::{Error, Result};
use crate::rng::Rng;
use rayon::prelude::*;
use scene::Scene;
use serde_json::json;
use std::path::Path;

/// Shares of the frames in the train, val and test files.
pub const SPLIT_SHARES: [(&str, f64); 3] = [("train", 0.7), ("val", 0.15), ("test", 0.15)];

#[derive(Clone, Debug, PartialEq)]
pub struct GenerateReport {
    pub count: usize,
    /// How many frames carry each of the six reasons.
    pub reason_counts: [usize; 6],
    pub per_split: Vec<(String, usize)>,
}

/// The scene of frame `index` of the data set with this seed: each frame has its own
/// generator, so frames do not depend on the thread count or on one another.
pub fn scene_for(seed: u64, index: usize, width: usize, height: usize) -> Scene {
    let mut rng = Rng::new(ria_kernels::dropout::splitmix64(seed ^ (index as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15)));
    Scene::sample(&mut rng, width, height)
}

/// Writes `count` frames (JPEG), their masks (PNG, bit r for reason r) and the two JSON
/// files of each split into `out`. Refuses a folder that holds anything unless `overwrite`.
pub fn generate(
    out: &Path,
    count: usize,
    seed: u64,
    width: usize,
    height: usize,
    overwrite: bool,
) -> Result<GenerateReport> {
    if count < 3 {
        return Err(Error::new(format!("--count {count}: at least 3 frames (one per split)")));
    }
    if !(32..=4096).contains(&width) || !(32..=4096).contains(&height) {
        return Err(Error::new(format!("--size {height}x{width}: each side must be in 32..=4096")));
    }
    if out.exists() && std::fs::read_dir(out).map(|mut d| d.next().is_some()).unwrap_or(true) && !overwrite {
        return Err(Error::new(format!("{} exists and is not empty: pass --force to overwrite it", out.display())));
    }
    let images = out.join("lastframe").join("data");
    let masks = out.join("masks");
    for d in [&images, &masks] {
        std::fs::create_dir_all(d).map_err(|e| Error::new(format!("{}: {e}", d.display())))?;
    }
    let name = |i: usize| format!("synthetic_{i:06}");
    let labels: Vec<[bool; 6]> = (0..count)
        .into_par_iter()
        .map(|i| -> Result<[bool; 6]> {
            let scene = scene_for(seed, i, width, height);
            let (img, mask) = scene.render();
            let img_path = images.join(format!("{}.jpg", name(i)));
            let file =
                std::fs::File::create(&img_path).map_err(|e| Error::new(format!("{}: {e}", img_path.display())))?;
            let mut enc = image::codecs::jpeg::JpegEncoder::new_with_quality(std::io::BufWriter::new(file), 92);
            enc.encode_image(&img.to_rgb8()).map_err(|e| Error::new(format!("{}: {e}", img_path.display())))?;
            let mask_path = masks.join(format!("{}.png", name(i)));
            mask.to_luma8().save(&mask_path).map_err(|e| Error::new(format!("{}: {e}", mask_path.display())))?;
            Ok(scene.reasons())
        })
        .collect::<Result<_>>()?;

    let mut start = 0;
    let mut per_split = Vec::new();
    for (k, (split, share)) in SPLIT_SHARES.iter().enumerate() {
        let end = if k + 1 == SPLIT_SHARES.len() {
            count
        } else {
            (start + ((count as f64 * share).round() as usize).max(1)).min(count - (SPLIT_SHARES.len() - 1 - k))
        };
        let (mut imgs, mut anns, mut reasons) = (Vec::new(), Vec::new(), Vec::new());
        for (i, r) in labels.iter().enumerate().take(end).skip(start) {
            let file_name = format!("{}.jpg", name(i));
            imgs.push(json!({"id": i, "file_name": file_name, "width": width, "height": height}));
            let cannot_left = r[0] || r[1] || r[2];
            let cannot_right = r[3] || r[4] || r[5];
            anns.push(json!({"id": i, "category": [1, 0, (!cannot_left) as u8, (!cannot_right) as u8]}));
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
        start = end;
    }
    let mut reason_counts = [0; 6];
    for r in &labels {
        for j in 0..6 {
            reason_counts[j] += r[j] as usize;
        }
    }
    Ok(GenerateReport { count, reason_counts, per_split })
}
