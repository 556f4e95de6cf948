//! BDD-OIA in its published layout (Xu et al., CVPR 2020), and the synthetic data sets
//! `ria generate` writes in the same layout:
//!
//! ```text
//! DIR/lastframe/data/*.jpg                      the frames (1280×720 in BDD-OIA)
//! DIR/{train,val,test}_25k_images_actions.json  COCO-like: {"images": [{id, file_name, width, height}],
//!                                               "annotations": [{id, category}]}, category a 4-long
//!                                               multi-hot (forward, stop, left, right) or 5-long
//!                                               (a 5th "confuse")
//! DIR/{split}_25k_images_reasons.json           [{file_name, reason}], reason a 21-long multi-hot
//! DIR/masks/<stem>.png                          (synthetic only) bit r set where reason r is grounded
//! ```
//!
//! The two lists are matched by file name (an annotation by its `id` to the image with
//! that id); "confuse" frames are skipped and counted. Every reader checks the label
//! files first (checks.rs: each frame once, in one split, inside the folder).

use super::checks::{inside_the_folder, listed_once, splits_disjoint, without_bom};
use super::reasons::ReasonSet;
use crate::error::{Error, Result};
use crate::rng::Rng;
use serde::Deserialize;
use std::collections::HashMap;
use std::path::{Path, PathBuf};

pub use super::checks::SPLITS;

#[derive(Deserialize)]
struct ActionsFile {
    images: Vec<ImageEntry>,
    annotations: Vec<Annotation>,
}

#[derive(Deserialize)]
struct ImageEntry {
    id: i64,
    file_name: String,
}

#[derive(Deserialize)]
struct Annotation {
    id: i64,
    category: Vec<serde_json::Value>,
}

#[derive(Deserialize)]
struct ReasonEntry {
    file_name: String,
    reason: Vec<serde_json::Value>,
}

/// One labelled frame.
#[derive(Clone, Debug, PartialEq)]
pub struct Sample {
    pub file_name: String,
    pub image: PathBuf,
    /// The reasons of the chosen reason set, in its canonical order.
    pub reasons: Vec<bool>,
    /// The dataset's own action labels (forward, stop, left, right).
    pub dataset_actions: Vec<bool>,
    /// The grounding masks (synthetic data), if present.
    pub mask: Option<PathBuf>,
}

/// What to do with an annotation whose image file is missing.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
pub enum MissingImages {
    /// Leave the frame out and count it.
    #[default]
    Skip,
    /// Stop with an error naming the file.
    Fail,
    /// Keep the frame (its image is not looked for: labels only).
    Keep,
}

#[derive(Clone, Debug, PartialEq, Default)]
pub struct SplitStats {
    pub confuse: usize,
    pub missing_images: usize,
    /// Frames with none of the set's reasons (left out of the paper's subset).
    pub without_reason: usize,
}

#[derive(Clone, Debug, PartialEq)]
pub struct Split {
    pub samples: Vec<Sample>,
    pub stats: SplitStats,
}

#[derive(Clone, Debug)]
pub struct LoadOptions {
    pub set: ReasonSet,
    pub missing_images: MissingImages,
    /// Keep only frames with at least one of the set's reasons (the paper's subset).
    pub require_reason: bool,
}

fn read_text(path: &Path) -> Result<String> {
    std::fs::read_to_string(path).map_err(|e| Error::new(format!("{}: {e}", path.display())))
}

/// A multi-hot vector of 0/1 integers, checked.
fn multi_hot(values: &[serde_json::Value], lengths: &[usize], what: &str) -> Result<Vec<bool>> {
    if !lengths.contains(&values.len()) {
        return Err(Error::new(format!(
            "{what}: {} values, expected {}",
            values.len(),
            lengths.iter().map(|l| l.to_string()).collect::<Vec<_>>().join(" or ")
        )));
    }
    values
        .iter()
        .enumerate()
        .map(|(i, v)| match v.as_i64() {
            Some(0) => Ok(false),
            Some(1) => Ok(true),
            _ => Err(Error::new(format!("{what}: value {i} is {v}, expected 0 or 1"))),
        })
        .collect()
}

/// One frame's labels as the two JSON files give them, matched by file name.
#[derive(Clone, Debug, PartialEq)]
pub struct Labels {
    pub file_name: String,
    /// The 4 actions (forward, stop, left, right).
    pub actions: Vec<bool>,
    /// The 21 reasons; empty for a "confuse" frame (its reasons are not read).
    pub reasons: Vec<bool>,
    pub confuse: bool,
}

/// Parses a split's actions and reasons files (their texts; `actions_name` and
/// `reasons_name` name them in errors) and matches them by file name, in the order
/// of the reasons file. Touches no file: this is what the fuzz target drives.
pub fn parse_labels(
    actions_json: &str,
    reasons_json: &str,
    actions_name: &str,
    reasons_name: &str,
) -> Result<Vec<Labels>> {
    let actions: ActionsFile =
        serde_json::from_str(without_bom(actions_json)).map_err(|e| Error::new(format!("{actions_name}: {e}")))?;
    let reasons: Vec<ReasonEntry> =
        serde_json::from_str(without_bom(reasons_json)).map_err(|e| Error::new(format!("{reasons_name}: {e}")))?;
    for r in &reasons {
        inside_the_folder(&r.file_name, reasons_name)?;
    }
    listed_once(reasons.iter().map(|r| (r.file_name.as_str(), &r.reason)), reasons_name)?;

    let file_of: HashMap<i64, &str> = actions.images.iter().map(|i| (i.id, i.file_name.as_str())).collect();
    let mut annotated = Vec::with_capacity(actions.annotations.len());
    for a in &actions.annotations {
        let file = file_of
            .get(&a.id)
            .ok_or_else(|| Error::new(format!("{actions_name}: annotation {} names no image", a.id)))?;
        annotated.push((*file, &a.category));
    }
    listed_once(annotated.iter().map(|(f, c)| (*f, *c)), actions_name)?;
    let mut by_file: HashMap<&str, Vec<bool>> = HashMap::new();
    for (file, category) in annotated {
        let what = format!("{actions_name}: category of {file}");
        by_file.insert(file, multi_hot(category, &[4, 5], &what)?);
    }
    let reason_files: std::collections::HashSet<&str> = reasons.iter().map(|r| r.file_name.as_str()).collect();
    let mut only_actions: Vec<&str> = by_file.keys().filter(|f| !reason_files.contains(*f)).copied().collect();
    let mut only_reasons: Vec<&str> =
        reasons.iter().map(|r| r.file_name.as_str()).filter(|f| !by_file.contains_key(f)).collect();
    if !only_actions.is_empty() || !only_reasons.is_empty() {
        only_actions.sort();
        only_reasons.sort();
        let show = |v: &[&str]| {
            v.iter().take(3).copied().collect::<Vec<_>>().join(", ") + if v.len() > 3 { ", …" } else { "" }
        };
        return Err(Error::new(format!(
            "the actions and reasons lists do not cover the same files: {} only in {actions_name} ({}), {} only in {reasons_name} ({})",
            only_actions.len(),
            show(&only_actions),
            only_reasons.len(),
            show(&only_reasons)
        )));
    }
    reasons
        .iter()
        .map(|r| {
            let category = &by_file[r.file_name.as_str()];
            let confuse = category.len() == 5 && category[4];
            let reasons = if confuse {
                Vec::new()
            } else {
                multi_hot(&r.reason, &[21], &format!("{reasons_name}: reason of {}", r.file_name))?
            };
            Ok(Labels { file_name: r.file_name.clone(), actions: category[..4].to_vec(), reasons, confuse })
        })
        .collect()
}

/// A split's labels alone, without its images: BDD-OIA's two files
/// (`{split}_25k_images_{actions,reasons}.json`), or, where those are missing, the one-file
/// form `gt_4a_21r_{split}.json` (`{frame: {"actions": [4], "reason": [21]}}`, as the
/// public label-only releases hold them). Each frame's reasons are the set's; "confuse"
/// frames are dropped, and with `require_reason` those with none of the set's reasons
/// (both counted).
pub fn load_labels(
    root: &Path,
    split: &str,
    set: ReasonSet,
    require_reason: bool,
) -> Result<(Vec<Vec<bool>>, SplitStats)> {
    splits_disjoint(root)?;
    let one_file = root.join(format!("gt_4a_21r_{split}.json"));
    let labels = if !root.join(format!("{split}_25k_images_reasons.json")).exists() && one_file.exists() {
        parse_one_file_labels(&read_text(&one_file)?, &one_file.display().to_string())?
    } else {
        let (actions_path, reasons_path) = label_files(root, split)?;
        parse_labels(
            &read_text(&actions_path)?,
            &read_text(&reasons_path)?,
            &actions_path.display().to_string(),
            &reasons_path.display().to_string(),
        )
        .map_err(|e| Error::new(format!("{split}: {e}")))?
    };
    let wanted = set.bdd_oia_indices();
    let mut stats = SplitStats::default();
    let mut out = Vec::new();
    for l in labels {
        if l.confuse {
            stats.confuse += 1;
            continue;
        }
        let chosen: Vec<bool> = wanted.iter().map(|&i| l.reasons[i]).collect();
        if require_reason && !chosen.iter().any(|&b| b) {
            stats.without_reason += 1;
            continue;
        }
        out.push(chosen);
    }
    if out.is_empty() {
        return Err(Error::new(format!(
            "{split} split of {}: no frames with labels ({})",
            root.display(),
            stats.words()
        )));
    }
    Ok((out, stats))
}

/// Parses `gt_4a_21r_{split}.json`: frame id → its 4 actions and 21 reasons.
pub fn parse_one_file_labels(text: &str, name: &str) -> Result<Vec<Labels>> {
    #[derive(Deserialize)]
    struct Entry {
        actions: Vec<serde_json::Value>,
        reason: Vec<serde_json::Value>,
    }
    let entries: std::collections::BTreeMap<String, Entry> =
        serde_json::from_str(without_bom(text)).map_err(|e| Error::new(format!("{name}: {e}")))?;
    for id in entries.keys() {
        inside_the_folder(&format!("{id}.jpg"), name)?;
    }
    entries
        .into_iter()
        .map(|(id, e)| {
            Ok(Labels {
                actions: multi_hot(&e.actions, &[4], &format!("{name}: actions of {id}"))?,
                reasons: multi_hot(&e.reason, &[21], &format!("{name}: reason of {id}"))?,
                file_name: format!("{id}.jpg"),
                confuse: false,
            })
        })
        .collect()
}

/// A split's two label files, which must exist.
fn label_files(root: &Path, split: &str) -> Result<(std::path::PathBuf, std::path::PathBuf)> {
    let actions_path = root.join(format!("{split}_25k_images_actions.json"));
    let reasons_path = root.join(format!("{split}_25k_images_reasons.json"));
    for p in [&actions_path, &reasons_path] {
        if !p.exists() {
            return Err(Error::new(format!("{}: missing (a data set folder holds {split}_25k_images_actions.json and {split}_25k_images_reasons.json)", p.display())));
        }
    }
    Ok((actions_path, reasons_path))
}

impl SplitStats {
    /// The counts as words: "2 confuse frames skipped, 1 listed image missing, …".
    pub fn words(&self) -> String {
        let plural = |n: usize, one: &str, many: &str| format!("{n} {}", if n == 1 { one } else { many });
        format!(
            "{} skipped, {}, {} left out",
            plural(self.confuse, "\"confuse\" frame", "\"confuse\" frames"),
            plural(self.missing_images, "listed image missing", "listed images missing"),
            plural(self.without_reason, "frame without any of the reasons", "frames without any of the reasons")
        )
    }
}

/// Loads one split (`train`, `val` or `test`) of a data set folder.
pub fn load_split(root: &Path, split: &str, opts: &LoadOptions) -> Result<Split> {
    let (actions_path, reasons_path) = label_files(root, split)?;
    let labels = parse_labels(
        &read_text(&actions_path)?,
        &read_text(&reasons_path)?,
        &actions_path.display().to_string(),
        &reasons_path.display().to_string(),
    )
    .map_err(|e| Error::new(format!("{split}: {e}")))?;

    let images_dir = root.join("lastframe").join("data");
    let masks_dir = root.join("masks");
    let wanted = opts.set.bdd_oia_indices();
    let mut stats = SplitStats::default();
    let mut samples = Vec::new();
    for l in labels {
        if l.confuse {
            stats.confuse += 1;
            continue;
        }
        let chosen: Vec<bool> = wanted.iter().map(|&i| l.reasons[i]).collect();
        if opts.require_reason && !chosen.iter().any(|&b| b) {
            stats.without_reason += 1;
            continue;
        }
        let image = images_dir.join(&l.file_name);
        if opts.missing_images != MissingImages::Keep && !image.is_file() {
            match opts.missing_images {
                MissingImages::Keep => unreachable!("not looked for"),
                MissingImages::Skip => {
                    stats.missing_images += 1;
                    continue;
                }
                MissingImages::Fail => {
                    return Err(Error::new(format!(
                        "{}: listed in {} but missing",
                        image.display(),
                        reasons_path.display()
                    )))
                }
            }
        }
        let stem = Path::new(&l.file_name).file_stem().map(|s| s.to_string_lossy().into_owned()).unwrap_or_default();
        let mask = Some(masks_dir.join(format!("{stem}.png"))).filter(|m| m.is_file());
        samples.push(Sample { file_name: l.file_name, image, reasons: chosen, dataset_actions: l.actions, mask });
    }
    if samples.is_empty() {
        return Err(Error::new(format!("{split} split of {}: no usable frames ({})", root.display(), stats.words())));
    }
    Ok(Split { samples, stats })
}

/// How train / validation / test sets are drawn from a folder.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum SplitMode {
    /// The data set's own train, val and test files.
    Official,
    /// All frames pooled and split 80/20 (train/test, as the paper) with a seeded
    /// shuffle; a tenth of the training part is held out for validation.
    Seeded,
}

pub struct DataSplits {
    pub train: Split,
    pub val: Split,
    pub test: Split,
}

/// Loads a folder's frames as train, val and test sets.
pub fn load_splits(root: &Path, mode: SplitMode, seed: u64, opts: &LoadOptions) -> Result<DataSplits> {
    splits_disjoint(root)?;
    match mode {
        SplitMode::Official => Ok(DataSplits {
            train: load_split(root, "train", opts)?,
            val: load_split(root, "val", opts)?,
            test: load_split(root, "test", opts)?,
        }),
        SplitMode::Seeded => {
            let mut all = Vec::new();
            let mut stats = SplitStats::default();
            for split in SPLITS {
                if root.join(format!("{split}_25k_images_actions.json")).exists() {
                    let s = load_split(root, split, opts)?;
                    stats.confuse += s.stats.confuse;
                    stats.missing_images += s.stats.missing_images;
                    stats.without_reason += s.stats.without_reason;
                    all.extend(s.samples);
                }
            }
            if all.len() < 3 {
                return Err(Error::new(format!("{}: {} usable frames, too few to split", root.display(), all.len())));
            }
            all.sort_by(|a, b| a.file_name.cmp(&b.file_name));
            Rng::new(seed).shuffle(&mut all);
            let test_len = (all.len() / 5).max(1);
            let test = all.split_off(all.len() - test_len);
            let val_len = (all.len() / 10).max(1);
            let val = all.split_off(all.len() - val_len);
            let part = |samples: Vec<Sample>| Split { samples, stats: SplitStats::default() };
            let mut train = part(all);
            train.stats = stats;
            Ok(DataSplits { train, val: part(val), test: part(test) })
        }
    }
}

/// The split a user names (`train`, `val` or `test`) of a data set folder, drawn as
/// `mode` says, with the reasons of `set`; a listed image that is missing is skipped and
/// counted in the stats, or refused, as `missing_images` says. Only that split's
/// images are looked for (a folder holding the test split's images alone evaluates);
/// with `require_reason`, frames with none of the set's reasons are left out (the
/// paper's subset).
pub fn load_named_split(
    root: &Path,
    split: &str,
    mode: SplitMode,
    seed: u64,
    set: ReasonSet,
    require_reason: bool,
    missing_images: MissingImages,
) -> Result<Split> {
    if !SPLITS.contains(&split) {
        return Err(Error::new(format!("--split {split}: expected train, val or test")));
    }
    let opts = LoadOptions { set, missing_images, require_reason };
    match mode {
        SplitMode::Official => {
            splits_disjoint(root)?;
            load_split(root, split, &opts)
        }
        SplitMode::Seeded => {
            // The seeded split is drawn from every split's labels, then only the named
            // part's images are looked for.
            let all = LoadOptions { missing_images: MissingImages::Keep, ..opts };
            let splits = load_splits(root, mode, seed, &all)?;
            let mut part = match split {
                "train" => splits.train,
                "val" => splits.val,
                _ => splits.test,
            };
            if let (MissingImages::Fail, Some(s)) = (missing_images, part.samples.iter().find(|s| !s.image.is_file())) {
                return Err(Error::new(format!("{}: listed but missing (--strict-images)", s.image.display())));
            }
            if missing_images != MissingImages::Keep {
                let listed = part.samples.len();
                part.samples.retain(|s| s.image.is_file());
                part.stats.missing_images += listed - part.samples.len();
            }
            if part.samples.is_empty() {
                return Err(Error::new(format!(
                    "{split} part of the seeded split of {}: no frame's image exists",
                    root.display()
                )));
            }
            Ok(part)
        }
    }
}
