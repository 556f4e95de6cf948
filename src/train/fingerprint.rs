//! What a run's data was when it began, kept in its state so that `--resume` continues
//! only on the same data: a digest of each label file (and of scenes.jsonl), and each
//! training and validation frame (and reason mask) with its size and modification time.
//! A resumed run on data that changed would match neither the old run nor a fresh one
//! (an edited label, a frame gone, and the epoch's batches are no longer the ones it was
//! halfway through), so it is refused, naming what changed.

use crate::data::bddoia::{Sample, SPLITS};
use crate::error::{Error, Result};
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::path::Path;

#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct DataFingerprint {
    /// Each label file's name and the FNV-1a digest of its bytes.
    pub labels: BTreeMap<String, String>,
    /// Each training and validation frame's file name and "size mtime-ns" of its image
    /// (and, after a space, of its mask).
    pub frames: BTreeMap<String, String>,
}

/// "size mtime-ns" of a file.
fn stamp(p: &Path) -> Result<String> {
    let meta = std::fs::metadata(p).map_err(|e| Error::new(format!("{}: {e}", p.display())))?;
    let modified = meta.modified().ok().and_then(|t| t.duration_since(std::time::UNIX_EPOCH).ok());
    Ok(format!("{} {}", meta.len(), modified.map_or(0, |d| d.as_nanos())))
}

impl DataFingerprint {
    /// The fingerprint of the data set at `data` and the frames a run trains and
    /// validates on.
    pub fn of(data: &Path, train: &[Sample], val: &[Sample]) -> Result<DataFingerprint> {
        let mut labels = BTreeMap::new();
        let names = SPLITS
            .iter()
            .flat_map(|s| {
                [
                    format!("{s}_25k_images_actions.json"),
                    format!("{s}_25k_images_reasons.json"),
                    format!("gt_4a_21r_{s}.json"),
                ]
            })
            .chain(["scenes.jsonl".to_string()]);
        for name in names {
            if let Ok(bytes) = std::fs::read(data.join(&name)) {
                labels.insert(name, format!("{:016x}", crate::rng::fnv1a64(&bytes)));
            }
        }
        let mut frames = BTreeMap::new();
        for s in train.iter().chain(val) {
            let mut v = stamp(&s.image)?;
            if let Some(m) = &s.mask {
                v = format!("{v} {}", stamp(m)?);
            }
            frames.insert(s.file_name.clone(), v);
        }
        Ok(DataFingerprint { labels, frames })
    }

    /// What differs from `now`, in words; empty when nothing does.
    pub fn changes(&self, now: &DataFingerprint) -> Vec<String> {
        let mut out = Vec::new();
        for (name, digest) in &self.labels {
            match now.labels.get(name) {
                None => out.push(format!("{name} is gone")),
                Some(d) if d != digest => out.push(format!("{name} was edited")),
                Some(_) => {}
            }
        }
        for name in now.labels.keys().filter(|n| !self.labels.contains_key(*n)) {
            out.push(format!("{name} is new"));
        }
        let list = |names: Vec<&String>, what: &str| {
            let first: Vec<&str> = names.iter().take(3).map(|s| s.as_str()).collect();
            let more = names.len().saturating_sub(3);
            format!(
                "{} {what} ({}{})",
                if names.len() == 1 { "1 frame".to_string() } else { format!("{} frames", names.len()) },
                first.join(", "),
                if more > 0 { format!(" and {more} more") } else { String::new() }
            )
        };
        let gone: Vec<&String> = self.frames.keys().filter(|k| !now.frames.contains_key(*k)).collect();
        let added: Vec<&String> = now.frames.keys().filter(|k| !self.frames.contains_key(*k)).collect();
        let changed: Vec<&String> =
            self.frames.iter().filter(|(k, v)| now.frames.get(*k).is_some_and(|n| n != *v)).map(|(k, _)| k).collect();
        for (names, what) in [(gone, "gone"), (added, "new"), (changed, "rewritten (size or time)")] {
            if !names.is_empty() {
                out.push(list(names, what));
            }
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn each_change_is_named() {
        let fp = |labels: &[(&str, &str)], frames: &[(&str, &str)]| DataFingerprint {
            labels: labels.iter().map(|(a, b)| (a.to_string(), b.to_string())).collect(),
            frames: frames.iter().map(|(a, b)| (a.to_string(), b.to_string())).collect(),
        };
        let old = fp(&[("train_25k_images_reasons.json", "1"), ("scenes.jsonl", "2")], &[("a", "1 5"), ("b", "1 5")]);
        assert!(old.changes(&old.clone()).is_empty());
        let now = fp(&[("train_25k_images_reasons.json", "9")], &[("a", "1 6"), ("c", "1 5")]);
        assert_eq!(
            old.changes(&now),
            [
                "scenes.jsonl is gone",
                "train_25k_images_reasons.json was edited",
                "1 frame gone (b)",
                "1 frame new (c)",
                "1 frame rewritten (size or time) (a)"
            ]
        );
    }
}
