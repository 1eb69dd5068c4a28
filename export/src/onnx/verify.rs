//! Cross-checks of exported files with the reference Python tools: `onnx.checker` (full
//! check) and ONNX Runtime's Python package, through `tests/python/check_onnx.py`, exchanging
//! tensors as `.npy` files.

use std::path::{Path, PathBuf};
use std::process::Command;

use half::f16;
use lidar2map::{Error, Result};

/// Environment variable naming the Python interpreter (overrides `<repo>/.venv/bin/python`).
pub const PYTHON_ENV: &str = "LIDAR2MAP_PYTHON";

/// The repository root this crate was built from.
pub fn repo_root() -> PathBuf {
    let manifest = Path::new(env!("CARGO_MANIFEST_DIR"));
    manifest.parent().unwrap_or(manifest).to_path_buf()
}

/// The checker script, `<repo>/tests/python/check_onnx.py`.
pub fn check_script() -> PathBuf {
    repo_root().join("tests/python/check_onnx.py")
}

/// The Python interpreter with `onnx`, `onnxruntime` and `numpy`: `$LIDAR2MAP_PYTHON`, else
/// `<repo>/.venv/bin/python`. Errors with the provisioning command when it is missing.
pub fn python() -> Result<PathBuf> {
    let path = match std::env::var_os(PYTHON_ENV) {
        Some(p) => PathBuf::from(p),
        None => repo_root().join(".venv/bin/python"),
    };
    if path.is_file() {
        Ok(path)
    } else {
        Err(Error::RuntimeLibrary(format!(
            "Python with onnx + onnxruntime not found at {} (set {PYTHON_ENV} or run scripts/provision-ort.sh)",
            path.display()
        )))
    }
}

/// Runs `onnx.checker.check_model(full_check=True)` on `model` and returns the script's JSON
/// description of it (inputs, outputs, opsets, metadata).
pub fn check_model(python: &Path, model: &Path) -> Result<serde_json::Value> {
    let out = run_script(python, model, &[])?;
    parse_description(model, &out)
}

/// Checks `model` like [`check_model`], then runs it on ONNX Runtime's CPU provider with
/// `inputs` (name, array) and returns its outputs (name, array), using `work_dir` for the
/// exchanged files.
pub fn run_onnxruntime(
    python: &Path,
    model: &Path,
    inputs: &[(&str, &NpyArray)],
    work_dir: &Path,
) -> Result<Vec<(String, NpyArray)>> {
    std::fs::create_dir_all(work_dir).map_err(|e| Error::io(work_dir, e))?;
    let mut args = Vec::new();
    for (name, array) in inputs {
        let path = work_dir.join(format!("in_{name}.npy"));
        array.write(&path)?;
        args.push("--input".to_string());
        args.push(format!("{name}={}", path.display()));
    }
    let out_dir = work_dir.join("outputs");
    args.push("--output-dir".into());
    args.push(out_dir.display().to_string());
    let stdout = run_script(python, model, &args)?;
    let description = parse_description(model, &stdout)?;
    let names: Vec<String> = description["outputs"]
        .as_array()
        .map(|outs| outs.iter().filter_map(|o| o["name"].as_str().map(String::from)).collect())
        .unwrap_or_default();
    names
        .into_iter()
        .map(|name| {
            let array = NpyArray::read(&out_dir.join(format!("{name}.npy")))?;
            Ok((name, array))
        })
        .collect()
}

fn run_script(python: &Path, model: &Path, extra: &[String]) -> Result<String> {
    let script = check_script();
    let output = Command::new(python)
        .arg(&script)
        .arg(model)
        .args(extra)
        .output()
        .map_err(|e| Error::io(python, e))?;
    if !output.status.success() {
        return Err(Error::Model {
            path: model.to_path_buf(),
            what: format!(
                "{} failed ({}): {}",
                script.display(),
                output.status,
                String::from_utf8_lossy(&output.stderr).trim()
            ),
        });
    }
    Ok(String::from_utf8_lossy(&output.stdout).into_owned())
}

fn parse_description(model: &Path, stdout: &str) -> Result<serde_json::Value> {
    let line = stdout.lines().find(|l| l.starts_with('{')).unwrap_or("");
    serde_json::from_str(line).map_err(|e| Error::Model {
        path: model.to_path_buf(),
        what: format!("checker printed no description: {e}"),
    })
}

/// The element data of an [`NpyArray`].
#[derive(Debug, Clone, PartialEq)]
pub enum NpyData {
    /// `<f4`.
    F32(Vec<f32>),
    /// `<f2`.
    F16(Vec<f16>),
    /// `<i8`.
    I64(Vec<i64>),
}

/// A C-ordered array in NumPy's `.npy` format (version 1-3, little-endian f4, f2 or i8).
#[derive(Debug, Clone, PartialEq)]
pub struct NpyArray {
    /// The shape.
    pub shape: Vec<usize>,
    /// The elements, row-major.
    pub data: NpyData,
}

impl NpyArray {
    /// The elements as `f32` (float16 widened; int64 converted).
    pub fn to_f32(&self) -> Vec<f32> {
        match &self.data {
            NpyData::F32(v) => v.clone(),
            NpyData::F16(v) => v.iter().map(|x| x.to_f32()).collect(),
            NpyData::I64(v) => v.iter().map(|&x| x as f32).collect(),
        }
    }

    /// Writes the array to `path` (format version 1.0).
    pub fn write(&self, path: &Path) -> Result<()> {
        let (descr, body): (&str, Vec<u8>) = match &self.data {
            NpyData::F32(v) => ("<f4", v.iter().flat_map(|x| x.to_le_bytes()).collect()),
            NpyData::F16(v) => ("<f2", v.iter().flat_map(|x| x.to_le_bytes()).collect()),
            NpyData::I64(v) => ("<i8", v.iter().flat_map(|x| x.to_le_bytes()).collect()),
        };
        let shape = match self.shape.as_slice() {
            [one] => format!("({one},)"),
            dims => format!("({})", dims.iter().map(|d| d.to_string()).collect::<Vec<_>>().join(", ")),
        };
        let mut header = format!("{{'descr': '{descr}', 'fortran_order': False, 'shape': {shape}, }}");
        while (10 + header.len() + 1) % 64 != 0 {
            header.push(' ');
        }
        header.push('\n');
        let mut bytes = b"\x93NUMPY\x01\x00".to_vec();
        bytes.extend_from_slice(&(header.len() as u16).to_le_bytes());
        bytes.extend_from_slice(header.as_bytes());
        bytes.extend_from_slice(&body);
        std::fs::write(path, bytes).map_err(|e| Error::io(path, e))
    }

    /// Reads an array written by NumPy.
    pub fn read(path: &Path) -> Result<Self> {
        let bytes = std::fs::read(path).map_err(|e| Error::io(path, e))?;
        let bad = |what: &str| Error::format(path, format!("npy: {what}"));
        if bytes.len() < 10 || &bytes[..6] != b"\x93NUMPY" {
            return Err(bad("missing magic"));
        }
        let (header_len, start) = match bytes[6] {
            1 => (u16::from_le_bytes([bytes[8], bytes[9]]) as usize, 10),
            2 | 3 if bytes.len() >= 12 => {
                (u32::from_le_bytes([bytes[8], bytes[9], bytes[10], bytes[11]]) as usize, 12)
            }
            v => return Err(bad(&format!("unsupported version {v}"))),
        };
        let header = bytes.get(start..start + header_len).ok_or_else(|| bad("truncated header"))?;
        let header = String::from_utf8_lossy(header);
        let field = |key: &str| -> Option<String> {
            let at = header.find(&format!("'{key}':"))? + key.len() + 3;
            Some(header[at..].trim_start().to_string())
        };
        let descr = field("descr")
            .and_then(|s| s.split('\'').nth(1).map(String::from))
            .ok_or_else(|| bad("no descr"))?;
        if field("fortran_order").is_some_and(|s| s.starts_with("True")) {
            return Err(bad("fortran_order arrays are not supported"));
        }
        let shape_text = field("shape").ok_or_else(|| bad("no shape"))?;
        let inner = shape_text.trim_start_matches('(').split(')').next().unwrap_or("");
        let shape = inner
            .split(',')
            .map(str::trim)
            .filter(|s| !s.is_empty())
            .map(|s| s.parse::<usize>().map_err(|_| bad(&format!("bad shape {inner}"))))
            .collect::<Result<Vec<_>>>()?;
        let count: usize = shape.iter().product();
        let body = &bytes[start + header_len..];
        let need = |size: usize| -> Result<&[u8]> {
            body.get(..count * size).ok_or_else(|| {
                bad(&format!("{shape:?} {descr} needs {} bytes of data, found {}", count * size, body.len()))
            })
        };
        let data = match descr.as_str() {
            "<f4" => NpyData::F32(
                need(4)?.chunks_exact(4).map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]])).collect(),
            ),
            "<f2" => {
                NpyData::F16(need(2)?.chunks_exact(2).map(|c| f16::from_le_bytes([c[0], c[1]])).collect())
            }
            "<i8" => NpyData::I64(
                need(8)?
                    .chunks_exact(8)
                    .map(|c| i64::from_le_bytes([c[0], c[1], c[2], c[3], c[4], c[5], c[6], c[7]]))
                    .collect(),
            ),
            other => {
                return Err(bad(&format!("unsupported dtype {other:?}: expected '<f2' or '<f4' (or '<i8')")))
            }
        };
        Ok(NpyArray { shape, data })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn npy_round_trip() {
        let dir = tempfile::tempdir().unwrap();
        for array in [
            NpyArray { shape: vec![2, 3], data: NpyData::F32(vec![1.0, -2.5, 3.0, 4.0, 5.0, 6.5]) },
            NpyArray { shape: vec![3], data: NpyData::I64(vec![-1, 0, 1 << 40]) },
            NpyArray { shape: vec![1, 2], data: NpyData::F16(vec![f16::from_f32(0.5), f16::from_f32(-3.0)]) },
        ] {
            let path = dir.path().join("a.npy");
            array.write(&path).unwrap();
            assert_eq!(NpyArray::read(&path).unwrap(), array);
        }
    }
}
