//! Cached pipeline stages (used by `lidar2map demo`): each stage writes a stamp file
//! recording what it was made from (its inputs, including the ids of the stages before it) and
//! which outputs it left. A stage is redone when its stamp is missing, its inputs changed, or
//! one of its outputs is gone; a redone stage gets a new id, so every stage after it is redone
//! too.

use std::path::{Path, PathBuf};
use std::time::{SystemTime, UNIX_EPOCH};

use lidar2map::{Error, Result};
use lidar2map_export::onnx::write_atomic;
use serde::{Deserialize, Serialize};

/// What a finished stage leaves in its stamp file.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Stamp {
    /// The stage's name.
    pub stage: String,
    /// The stage's inputs as canonical JSON text.
    pub inputs: String,
    /// A fresh id per run of the stage (later stages record it among their inputs).
    pub id: String,
    /// Outputs, relative to the stamp's folder, that must still exist.
    pub outputs: Vec<String>,
    /// Wall time of the stage, seconds.
    pub seconds: f64,
}

/// One stage: a name and the stamp file that records its last complete run.
#[derive(Clone, Debug)]
pub struct Stage {
    /// Name (shown in progress lines and stored in the stamp).
    pub name: &'static str,
    /// The stamp file; outputs are relative to its folder.
    pub stamp_path: PathBuf,
}

impl Stage {
    /// A stage whose stamp is `stamp_path`.
    pub fn new(name: &'static str, stamp_path: PathBuf) -> Self {
        Stage { name, stamp_path }
    }

    fn root(&self) -> &Path {
        self.stamp_path.parent().unwrap_or_else(|| Path::new("."))
    }

    /// The stamp of the last complete run when it was made from `inputs` and all its outputs
    /// still exist; `None` otherwise (the stage must run).
    pub fn fresh(&self, inputs: &serde_json::Value) -> Option<Stamp> {
        let text = std::fs::read_to_string(&self.stamp_path).ok()?;
        let stamp: Stamp = serde_json::from_str(&text).ok()?;
        let all_there = stamp.outputs.iter().all(|o| self.root().join(o).exists());
        let same_inputs = stamp.inputs.as_str() == inputs.to_string().as_str();
        (stamp.stage == self.name && same_inputs && all_there).then_some(stamp)
    }

    /// Removes the stamp (before the stage runs, so an interrupted run is never taken for a
    /// complete one).
    pub fn invalidate(&self) -> Result<()> {
        match std::fs::remove_file(&self.stamp_path) {
            Ok(()) => Ok(()),
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => Ok(()),
            Err(e) => Err(Error::io(&self.stamp_path, e)),
        }
    }

    /// Records a complete run made from `inputs` that left `outputs` (relative to the stamp's
    /// folder, each checked to exist).
    pub fn complete(&self, inputs: &serde_json::Value, outputs: &[&str], seconds: f64) -> Result<Stamp> {
        for o in outputs {
            let path = self.root().join(o);
            if !path.exists() {
                return Err(Error::Internal(format!(
                    "stage {}: expected output {} is missing",
                    self.name,
                    path.display()
                )));
            }
        }
        let nanos = SystemTime::now().duration_since(UNIX_EPOCH).map(|d| d.as_nanos()).unwrap_or(0);
        let stamp = Stamp {
            stage: self.name.to_string(),
            inputs: inputs.to_string(),
            id: format!("{}-{nanos:x}", self.name),
            outputs: outputs.iter().map(|s| s.to_string()).collect(),
            seconds,
        };
        let text = serde_json::to_string_pretty(&stamp)
            .map_err(|e| Error::Internal(format!("stage stamp JSON: {e}")))?;
        write_atomic(&self.stamp_path, text.as_bytes())?;
        Ok(stamp)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_stage_is_fresh_until_inputs_or_outputs_change() {
        let dir = tempfile::tempdir().unwrap();
        let stage = Stage::new("data", dir.path().join("stage.json"));
        let inputs = serde_json::json!({"scenes": 2});
        assert!(stage.fresh(&inputs).is_none());
        std::fs::write(dir.path().join("out.bin"), b"x").unwrap();
        let stamp = stage.complete(&inputs, &["out.bin"], 1.0).unwrap();
        assert_eq!(stage.fresh(&inputs), Some(stamp.clone()));
        assert!(stage.fresh(&serde_json::json!({"scenes": 3})).is_none());
        std::fs::remove_file(dir.path().join("out.bin")).unwrap();
        assert!(stage.fresh(&inputs).is_none());
        let e = stage.complete(&inputs, &["out.bin"], 1.0).unwrap_err().to_string();
        assert!(e.contains("out.bin"), "{e}");
        std::fs::write(dir.path().join("out.bin"), b"x").unwrap();
        let again = stage.complete(&inputs, &["out.bin"], 1.0).unwrap();
        assert_ne!(again.id, stamp.id, "a rerun gets a new id");
        stage.invalidate().unwrap();
        assert!(stage.fresh(&inputs).is_none());
        stage.invalidate().unwrap();
    }
}
