//! Phase 3 (`--python-baseline`): what a user would write instead of the SDK, timed on the
//! same cloud: `tests/python/bench_baseline.py` (numpy features, Python onnxruntime with the
//! same intra-op threads and spinning, numpy softmax / argmax), run after the SDK's and the
//! bare sessions are gone. The script also checks its features against the SDK's, so the
//! ratio is known to compare the same work.

use std::path::{Path, PathBuf};
use std::process::Command;

use lidar2map::{Error, Result};
use lidar2map_export::onnx::verify::{self, NpyArray, NpyData};

use super::sdk_phase::SdkRun;
use super::{progress, BenchArgs};

/// The largest absolute difference between the script's features and the SDK's for which
/// the two count as the same work (the script's centroids are f64 sums of absolute
/// coordinates, the SDK's f32 sums of offsets from the cell centre: about 1e-6 m apart).
pub const FEATURE_TOLERANCE: f64 = 1e-4;

/// The script, `<repo>/tests/python/bench_baseline.py` of the repository this binary was
/// built from.
pub fn script() -> PathBuf {
    verify::repo_root().join("tests/python/bench_baseline.py")
}

/// What the Python pipeline measured.
#[derive(Clone, Debug)]
pub struct PythonBaseline {
    pub interpreter: PathBuf,
    pub script: PathBuf,
    /// Medians over the timed frames, seconds: the whole frame and its stages.
    pub frame_s: f64,
    pub features_s: f64,
    pub run_s: f64,
    pub softmax_argmax_s: f64,
    /// Points the script fed to the model.
    pub points_fed: usize,
    /// Largest |script feature − SDK feature| over every point and column.
    pub features_max_abs_diff: f64,
    /// Whether the script's cell indices equal the SDK's, point for point.
    pub cells_equal: bool,
    pub onnxruntime: String,
    pub numpy: String,
}

impl PythonBaseline {
    /// Frames per second of the Python pipeline.
    pub fn fps(&self) -> f64 {
        if self.frame_s > 0.0 {
            1.0 / self.frame_s
        } else {
            0.0
        }
    }

    /// Whether the script computed the SDK's inputs: same points, same cells, features within
    /// [`FEATURE_TOLERANCE`].
    pub fn same_work(&self, sdk_points_fed: usize) -> bool {
        self.points_fed == sdk_points_fed
            && self.cells_equal
            && self.features_max_abs_diff <= FEATURE_TOLERANCE
    }
}

/// A folder under the system's temporary folder, removed when dropped.
#[derive(Debug)]
struct TempDir(PathBuf);

impl TempDir {
    fn new(tag: &str) -> Result<TempDir> {
        let path = std::env::temp_dir().join(format!("lidar2map-bench-{}-{tag}", std::process::id()));
        std::fs::create_dir_all(&path).map_err(|e| Error::io(&path, e))?;
        Ok(TempDir(path))
    }
}

impl Drop for TempDir {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.0);
    }
}

/// The interpreter and the script, or an error naming the one missing (checked before the
/// SDK phase, so a missing Python costs no benchmark).
pub fn locate() -> Result<(PathBuf, PathBuf)> {
    let interpreter = verify::python()?;
    let script = script();
    if !script.is_file() {
        return Err(Error::io(
            &script,
            std::io::Error::new(std::io::ErrorKind::NotFound, "the Python baseline script is missing"),
        ));
    }
    Ok((interpreter, script))
}

/// Writes the SDK phase's cloud and its SDK features, runs the script on them and reads its
/// report.
pub fn run(args: &BenchArgs, sdk: &SdkRun, label: Option<&str>) -> Result<PythonBaseline> {
    let (interpreter, script) = locate()?;
    let dir = TempDir::new(sdk.meta.precision.as_str())?;
    let files = write_inputs(sdk, &dir.0)?;
    let mut command = Command::new(&interpreter);
    command
        .arg(&script)
        .arg(&sdk.model)
        .arg("--points")
        .arg(&files.cloud)
        .args(["--check-features".as_ref(), files.features.as_os_str()])
        .args(["--check-cells".as_ref(), files.cells.as_os_str()])
        .args(["--frames", &args.frames.to_string(), "--warmup", &args.warmup.to_string()])
        .args(["--provider", sdk.provider.name()]);
    if let Some(t) = sdk.threads {
        command.args(["--threads", &t.to_string()]);
    }
    if args.no_spin {
        command.arg("--no-spin");
    }
    let bar = progress::spinner(
        "python",
        label,
        format!("numpy + onnxruntime, {} frames after {} warm-up", args.frames, args.warmup),
        args.json,
    );
    let output = command.output().map_err(|e| Error::io(&interpreter, e));
    bar.finish_and_clear();
    let output = output?;
    if !output.status.success() {
        return Err(Error::Inference(format!(
            "Python baseline {} failed ({}): {}",
            script.display(),
            output.status,
            String::from_utf8_lossy(&output.stderr).trim()
        )));
    }
    let stdout = String::from_utf8_lossy(&output.stdout);
    parse_report(&script, &stdout, interpreter.clone())
}

/// The exchanged files.
#[derive(Debug)]
struct Inputs {
    /// `[N, 5]` f32: x, y, z, intensity, time lag.
    cloud: PathBuf,
    /// `[K, 15]` f32: the SDK's features of the cloud.
    features: PathBuf,
    /// `[K]` i64: the SDK's cell indices.
    cells: PathBuf,
}

fn write_inputs(sdk: &SdkRun, dir: &Path) -> Result<Inputs> {
    let files = Inputs {
        cloud: dir.join("cloud.npy"),
        features: dir.join("features.npy"),
        cells: dir.join("cells.npy"),
    };
    // The cloud as the engine pillarizes it: intensity as the model's feature.
    let cloud =
        lidar2map::points::intensity::for_model(std::borrow::Cow::Borrowed(&sdk.cloud), &sdk.meta.intensity);
    let flat: Vec<f32> =
        cloud.iter().flat_map(|p| [p.x_m, p.y_m, p.z_m, p.intensity, p.time_lag_s]).collect();
    NpyArray { shape: vec![cloud.len(), 5], data: NpyData::F32(flat) }.write(&files.cloud)?;
    // f32 features whatever the model's precision: the script's are compared before any cast.
    let pillars = lidar2map::pillars::pillarize(&cloud, &sdk.meta.grid)?;
    let n = pillars.num_points();
    NpyArray { shape: vec![n, lidar2map::pillars::NUM_POINT_FEATURES], data: NpyData::F32(pillars.features) }
        .write(&files.features)?;
    NpyArray { shape: vec![n], data: NpyData::I64(pillars.cell_index) }.write(&files.cells)?;
    Ok(files)
}

/// Reads the script's JSON line.
fn parse_report(script: &Path, stdout: &str, interpreter: PathBuf) -> Result<PythonBaseline> {
    let bad = |what: &str| Error::format(script, format!("Python baseline report: {what}"));
    let line =
        stdout.lines().rev().find(|l| l.starts_with('{')).ok_or_else(|| bad("no JSON line printed"))?;
    let v: serde_json::Value = serde_json::from_str(line).map_err(|e| bad(&e.to_string()))?;
    let number = |path: &[&str]| -> Result<f64> {
        let mut at = &v;
        for key in path {
            at = &at[*key];
        }
        at.as_f64().ok_or_else(|| bad(&format!("no number at {}", path.join("."))))
    };
    let text = |key: &str| v[key].as_str().unwrap_or("unknown").to_string();
    Ok(PythonBaseline {
        interpreter,
        script: script.to_path_buf(),
        frame_s: number(&["median_s", "frame"])?,
        features_s: number(&["median_s", "features"])?,
        run_s: number(&["median_s", "run"])?,
        softmax_argmax_s: number(&["median_s", "softmax_argmax"])?,
        points_fed: number(&["points_fed"])? as usize,
        features_max_abs_diff: number(&["check", "max_abs_diff"])?,
        cells_equal: v["check"]["cells_equal"].as_bool().ok_or_else(|| bad("no check.cells_equal"))?,
        onnxruntime: text("onnxruntime"),
        numpy: text("numpy"),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_report_without_timings_is_a_format_error() {
        let script = Path::new("bench_baseline.py");
        let e = parse_report(script, "warming up\n", PathBuf::new()).unwrap_err();
        assert_eq!(e.code(), lidar2map::ErrorCode::Format);
        assert!(e.to_string().contains("no JSON line"), "{e}");
        let e = parse_report(script, r#"{"points_fed": 3}"#, PathBuf::new()).unwrap_err();
        assert!(e.to_string().contains("median_s.frame"), "{e}");
        let ok = r#"{"points_fed": 3, "onnxruntime": "1.31.1", "numpy": "2.4.6",
            "median_s": {"frame": 0.01, "features": 0.004, "run": 0.005, "softmax_argmax": 0.001},
            "check": {"max_abs_diff": 1e-6, "cells_equal": true}}"#
            .replace('\n', " ");
        let p = parse_report(script, &ok, PathBuf::new()).unwrap();
        assert!((p.fps() - 100.0).abs() < 1e-9 && p.same_work(3) && !p.same_work(4));
    }
}
