//! What a data set's label files must be before their frames are trusted, checked by
//! every command that reads them (`train`, `eval`, `baselines`, `audit`, `explain
//! --data`, `reproduce`, `gradcheck --weights`):
//! - each frame listed once in a split: a frame listed twice counts twice in training
//!   and in every figure, and one listed twice with different labels has no truth;
//! - no frame in two splits: a test frame seen in training inflates every Table 2 figure;
//! - every listed file inside the data folder (`lastframe/data/`): no absolute path, no
//!   `..`;
//! - a UTF-8 byte-order mark at the start of a label file is accepted (some editors write
//!   one), as JSON parsers in the field do.
//!
//! Each refusal names the frames (the first three, and how many) and the files.

use crate::error::{Error, Result};
use serde::Deserialize;
use std::collections::{BTreeMap, BTreeSet};
use std::path::{Component, Path, PathBuf};

/// `text` without a leading UTF-8 byte-order mark.
pub fn without_bom(text: &str) -> &str {
    text.strip_prefix('\u{feff}').unwrap_or(text)
}

/// A listed file name must name a file inside the frames' folder.
pub fn inside_the_folder(file_name: &str, listed_in: &str) -> Result<()> {
    let plain = !file_name.is_empty()
        && Path::new(file_name).components().all(|c| matches!(c, Component::Normal(_) | Component::CurDir));
    if plain {
        return Ok(());
    }
    Err(Error::new(format!(
        "{listed_in}: frame {file_name:?} lies outside the data folder (a listed frame is a path inside lastframe/data/, without \"..\" or a leading \"/\")"
    )))
}

/// The first three of `names`, and how many more.
fn shown(names: &[&str]) -> String {
    let first: Vec<&str> = names.iter().take(3).copied().collect();
    let more = names.len().saturating_sub(3);
    first.join(", ") + &if more > 0 { format!(" and {more} more") } else { String::new() }
}

/// Each frame listed once, with one set of labels: `entries` are (file name, labels) in
/// the order of the file `listed_in`.
pub fn listed_once<'a, L: PartialEq + std::fmt::Debug + 'a>(
    entries: impl IntoIterator<Item = (&'a str, &'a L)>,
    listed_in: &str,
) -> Result<()> {
    let mut seen: BTreeMap<&str, &L> = BTreeMap::new();
    let (mut twice, mut contradicted) = (BTreeSet::new(), Vec::new());
    for (name, labels) in entries {
        match seen.get(name) {
            None => {
                seen.insert(name, labels);
            }
            Some(first) if *first == labels => {
                twice.insert(name);
            }
            Some(first) => contradicted.push(format!("{name} ({first:?} and {labels:?})")),
        }
    }
    if let Some(first) = contradicted.first() {
        return Err(Error::new(format!(
            "{listed_in}: {} listed twice with different labels, first {first}: which is right cannot be told; list each frame once",
            if contradicted.len() == 1 { "a frame is".to_string() } else { format!("{} frames are", contradicted.len()) }
        )));
    }
    if !twice.is_empty() {
        let names: Vec<&str> = twice.into_iter().collect();
        return Err(Error::new(format!(
            "{listed_in}: {} listed twice ({}): a frame listed twice counts twice in training and in every figure; list each frame once",
            if names.len() == 1 { "1 frame is".to_string() } else { format!("{} frames are", names.len()) },
            shown(&names)
        )));
    }
    Ok(())
}

/// BDD-OIA's splits, in the order their label files are read.
pub const SPLITS: [&str; 3] = ["train", "val", "test"];

#[derive(Deserialize)]
struct Named {
    file_name: String,
}

/// The frames each split's label file lists (the reasons file, or the one-file form),
/// for the splits that have one.
fn listed(root: &Path) -> Result<Vec<(&'static str, PathBuf, BTreeSet<String>)>> {
    let mut out = Vec::new();
    for split in SPLITS {
        let reasons = root.join(format!("{split}_25k_images_reasons.json"));
        let one_file = root.join(format!("gt_4a_21r_{split}.json"));
        let read = |p: &Path| std::fs::read_to_string(p).map_err(|e| Error::new(format!("{}: {e}", p.display())));
        let bad = |p: &Path, e: serde_json::Error| Error::new(format!("{}: {e}", p.display()));
        if reasons.exists() {
            let text = read(&reasons)?;
            let names: Vec<Named> = serde_json::from_str(without_bom(&text)).map_err(|e| bad(&reasons, e))?;
            out.push((split, reasons, names.into_iter().map(|n| n.file_name).collect()));
        } else if one_file.exists() {
            let text = read(&one_file)?;
            let entries: BTreeMap<String, serde_json::Value> =
                serde_json::from_str(without_bom(&text)).map_err(|e| bad(&one_file, e))?;
            out.push((split, one_file, entries.into_keys().map(|id| format!("{id}.jpg")).collect()));
        }
    }
    Ok(out)
}

/// No frame in two splits of the data set at `root`.
pub fn splits_disjoint(root: &Path) -> Result<()> {
    let splits = listed(root)?;
    for (i, (a, file_a, names_a)) in splits.iter().enumerate() {
        for (b, file_b, names_b) in &splits[i + 1..] {
            let both: Vec<&str> = names_a.intersection(names_b).map(|s| s.as_str()).collect();
            if !both.is_empty() {
                return Err(Error::new(format!(
                    "the {a} and {b} splits share {} ({}; {} and {}): a frame in both is {} on what the model {}; each frame in one split",
                    if both.len() == 1 { "1 frame".to_string() } else { format!("{} frames", both.len()) },
                    shown(&both),
                    file_a.display(),
                    file_b.display(),
                    if *b == "test" { "tested" } else { "validated" },
                    if *a == "train" { "was trained on" } else { "was chosen by" },
                )));
            }
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_frame_listed_twice_or_with_two_labels_is_refused_by_name() {
        let (a, b) = (vec![1, 0], vec![0, 1]);
        assert!(listed_once([("x.jpg", &a), ("y.jpg", &a)], "r.json").is_ok());
        let e = listed_once([("x.jpg", &a), ("y.jpg", &a), ("x.jpg", &a)], "r.json").unwrap_err().to_string();
        assert!(e.starts_with("r.json: 1 frame is listed twice (x.jpg): a frame listed twice counts twice"), "{e}");
        let e = listed_once([("x.jpg", &a), ("x.jpg", &b)], "r.json").unwrap_err().to_string();
        assert!(e.contains("a frame is listed twice with different labels, first x.jpg ([1, 0] and [0, 1])"), "{e}");
    }

    #[test]
    fn only_paths_inside_the_folder_are_frames() {
        for good in ["a.jpg", "cams/front/a.jpg", "cam#1 é.jpg", "./a.jpg"] {
            assert!(inside_the_folder(good, "r.json").is_ok(), "{good}");
        }
        for bad in ["../../photos/bus.jpg", "/etc/passwd", "a/../../b.jpg", ""] {
            let e = inside_the_folder(bad, "r.json").unwrap_err().to_string();
            assert!(e.contains("lies outside the data folder"), "{bad}: {e}");
        }
        assert_eq!(without_bom("\u{feff}[1]"), "[1]");
        assert_eq!(without_bom("[1]"), "[1]");
    }
}
