//! Train / validation split by scene.
//!
//! A `splits.json` (`{"train": [scene names], "val": [scene names]}`) decides when present;
//! otherwise each scene goes to validation when a hash of its name (FNV-1a, 64 bit) falls in
//! the validation fraction: deterministic, and a scene keeps its side when others are added.

use std::collections::HashSet;
use std::path::Path;

use lidar2map::{Error, Result};
use serde::Deserialize;

/// Scene names per split part.
#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub struct SceneSplit {
    /// Training scenes.
    pub train: Vec<String>,
    /// Validation scenes.
    pub val: Vec<String>,
}

#[derive(Deserialize)]
struct SplitsFile {
    train: Vec<String>,
    val: Vec<String>,
    #[serde(default)]
    held_out_towns: Vec<String>,
}

/// FNV-1a, 64 bit.
fn fnv1a(s: &str) -> u64 {
    s.bytes().fold(0xcbf2_9ce4_8422_2325u64, |h, b| (h ^ u64::from(b)).wrapping_mul(0x0000_0100_0000_01b3))
}

/// Splits by name hash: a scene is in validation when `hash % 10000 < val_fraction * 10000`.
/// With two or more scenes, both parts get at least one (the scene with the smallest hash
/// moves to validation, or the largest to training). Order follows `scenes`.
pub fn split_by_hash(scenes: &[String], val_fraction: f64) -> Result<SceneSplit> {
    if !(0.0..=1.0).contains(&val_fraction) {
        return Err(Error::InvalidArgument(format!("val_fraction must be in [0, 1], found {val_fraction}")));
    }
    let threshold = (val_fraction * 10_000.0).round() as u64;
    let mut val: Vec<bool> = scenes.iter().map(|s| fnv1a(s) % 10_000 < threshold).collect();
    if scenes.len() >= 2 {
        let key = |i: &usize| (fnv1a(&scenes[*i]) % 10_000, scenes[*i].clone());
        if !val.iter().any(|v| *v) && val_fraction > 0.0 {
            if let Some(i) = (0..scenes.len()).min_by_key(key) {
                val[i] = true;
            }
        }
        if val.iter().all(|v| *v) && val_fraction < 1.0 {
            if let Some(i) = (0..scenes.len()).max_by_key(key) {
                val[i] = false;
            }
        }
    }
    let mut split = SceneSplit::default();
    for (s, v) in scenes.iter().zip(val) {
        if v {
            split.val.push(s.clone())
        } else {
            split.train.push(s.clone())
        }
    }
    Ok(split)
}

/// Reads a `splits.json` and keeps the scenes of `scenes` (listed scenes absent from the
/// dataset are skipped, so the official full-dataset lists work on a subset; dataset scenes
/// the file does not list are left out). A scene listed in both parts is an error.
pub fn split_from_file(path: &Path, scenes: &[String]) -> Result<SceneSplit> {
    let file = read_splits_file(path)?;
    let train: HashSet<&str> = file.train.iter().map(String::as_str).collect();
    let val: HashSet<&str> = file.val.iter().map(String::as_str).collect();
    if let Some(both) = train.intersection(&val).next() {
        return Err(Error::format(path, format!("scene {both} is listed in both train and val")));
    }
    let mut split = SceneSplit::default();
    for s in scenes {
        if train.contains(s.as_str()) {
            split.train.push(s.clone());
        } else if val.contains(s.as_str()) {
            split.val.push(s.clone());
        }
    }
    Ok(split)
}

/// The split of a dataset: `<dataroot>/splits.json` when it exists, else [`split_by_hash`].
pub fn split_scenes(dataroot: &Path, scenes: &[String], val_fraction: f64) -> Result<SceneSplit> {
    let file = dataroot.join("splits.json");
    if file.is_file() {
        split_from_file(&file, scenes)
    } else {
        split_by_hash(scenes, val_fraction)
    }
}

/// The towns `<dataroot>/splits.json` holds out of training (`held_out_towns`, written by
/// `generate --held-out-town`); empty without the file or the key.
pub fn held_out_towns(dataroot: &Path) -> Result<Vec<String>> {
    let path = dataroot.join("splits.json");
    if !path.is_file() {
        return Ok(Vec::new());
    }
    Ok(read_splits_file(&path)?.held_out_towns)
}

fn read_splits_file(path: &Path) -> Result<SplitsFile> {
    let bytes = std::fs::read(path).map_err(|e| Error::io(path, e))?;
    serde_json::from_slice(&bytes)
        .map_err(|e| Error::format(path, format!("expected {{\"train\": [names], \"val\": [names]}}: {e}")))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn hash_split_is_deterministic_and_stable() {
        let names: Vec<String> = (0..100).map(|i| format!("scene-{i:04}")).collect();
        let a = split_by_hash(&names, 0.2).unwrap();
        assert_eq!(a, split_by_hash(&names, 0.2).unwrap());
        assert_eq!(a.train.len() + a.val.len(), 100);
        assert!((10..=30).contains(&a.val.len()), "{}", a.val.len());
        // Adding scenes does not move the others.
        let mut more = names.clone();
        more.extend((100..150).map(|i| format!("scene-{i:04}")));
        let b = split_by_hash(&more, 0.2).unwrap();
        assert!(a.val.iter().all(|s| b.val.contains(s)));
        // Two scenes: one each.
        let two = split_by_hash(&names[..2], 0.2).unwrap();
        assert_eq!((two.train.len(), two.val.len()), (1, 1));
    }

    #[test]
    fn splits_file_wins_and_rejects_overlap() {
        let dir = tempfile::tempdir().unwrap();
        let names: Vec<String> = vec!["a".into(), "b".into(), "c".into()];
        std::fs::write(dir.path().join("splits.json"), r#"{"train": ["a", "x"], "val": ["c"]}"#).unwrap();
        let s = split_scenes(dir.path(), &names, 0.5).unwrap();
        assert_eq!(s, SceneSplit { train: vec!["a".into()], val: vec!["c".into()] });
        std::fs::write(dir.path().join("splits.json"), r#"{"train": ["a"], "val": ["a"]}"#).unwrap();
        let e = split_scenes(dir.path(), &names, 0.5).unwrap_err().to_string();
        assert!(e.contains("splits.json") && e.contains("scene a"), "{e}");
    }
}
