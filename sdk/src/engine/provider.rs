//! Execution providers: which hardware runs the model, and registering it on a session.
//!
//! CPU is always there. CUDA and TensorRT need the sdk features `cuda` / `tensorrt` and a GPU
//! build of ONNX Runtime (the `onnxruntime-gpu` wheel's library, through `ORT_DYLIB_PATH`),
//! with CUDA 13 and cuDNN 9 installed.

use ort::session::builder::SessionBuilder;

use crate::error::{Error, Result};

/// Where a model runs.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Hash)]
pub enum Provider {
    /// ONNX Runtime's CPU provider.
    #[default]
    Cpu,
    /// NVIDIA CUDA (sdk feature `cuda`).
    Cuda,
    /// NVIDIA TensorRT (sdk feature `tensorrt`), with CUDA behind it for unsupported nodes.
    TensorRt,
}

impl Provider {
    /// `"cpu"`, `"cuda"` or `"tensorrt"`.
    pub fn name(self) -> &'static str {
        match self {
            Provider::Cpu => "cpu",
            Provider::Cuda => "cuda",
            Provider::TensorRt => "tensorrt",
        }
    }

    /// Parses `"cpu"`, `"cuda"` or `"tensorrt"` (case-insensitive).
    ///
    /// # Errors
    /// [`Error::InvalidArgument`] naming the accepted values.
    pub fn parse(name: &str) -> Result<Provider> {
        match name.to_ascii_lowercase().as_str() {
            "cpu" => Ok(Provider::Cpu),
            "cuda" => Ok(Provider::Cuda),
            "tensorrt" | "trt" => Ok(Provider::TensorRt),
            other => Err(Error::InvalidArgument(format!(
                "execution provider: expected cpu, cuda or tensorrt, found {other:?}"
            ))),
        }
    }
}

impl std::fmt::Display for Provider {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

/// Registers `provider` on `builder` (nothing to do for CPU).
///
/// # Errors
/// [`Error::Provider`] when the provider is not compiled in (naming the feature) or ONNX
/// Runtime refuses to register it (e.g. a CPU-only library).
pub fn register(builder: &mut SessionBuilder, provider: Provider) -> Result<()> {
    match provider {
        Provider::Cpu => {
            let _ = builder;
            Ok(())
        }
        Provider::Cuda => register_cuda(builder),
        Provider::TensorRt => register_tensorrt(builder),
    }
}

const GPU_HINT: &str = "it needs a GPU build of ONNX Runtime 1.31 (the onnxruntime-gpu wheel's \
                        libonnxruntime.so through ORT_DYLIB_PATH), CUDA 13 and cuDNN 9";

#[cfg(feature = "cuda")]
fn register_cuda(builder: &mut SessionBuilder) -> Result<()> {
    use ort::ep::ExecutionProvider;
    ort::ep::CUDA::default().register(builder).map_err(|e| Error::Provider {
        provider: "cuda".into(),
        what: format!("registration failed: {e}; {GPU_HINT}"),
    })
}

#[cfg(not(feature = "cuda"))]
fn register_cuda(_builder: &mut SessionBuilder) -> Result<()> {
    Err(not_compiled("cuda"))
}

#[cfg(feature = "tensorrt")]
fn register_tensorrt(builder: &mut SessionBuilder) -> Result<()> {
    use ort::ep::ExecutionProvider;
    ort::ep::TensorRT::default().register(builder).map_err(|e| Error::Provider {
        provider: "tensorrt".into(),
        what: format!("registration failed: {e}; {GPU_HINT}, plus TensorRT 10"),
    })
}

#[cfg(not(feature = "tensorrt"))]
fn register_tensorrt(_builder: &mut SessionBuilder) -> Result<()> {
    Err(not_compiled("tensorrt"))
}

#[allow(dead_code)]
fn not_compiled(feature: &str) -> Error {
    Error::Provider {
        provider: feature.into(),
        what: format!(
            "this build of lidar2map has no {feature} support; rebuild with the sdk feature `{feature}` \
             (cargo build --features lidar2map/{feature}); {GPU_HINT}"
        ),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_round_trip() {
        for p in [Provider::Cpu, Provider::Cuda, Provider::TensorRt] {
            assert_eq!(Provider::parse(p.name()).unwrap(), p);
        }
        assert!(Provider::parse("tpu").unwrap_err().to_string().contains("cpu, cuda or tensorrt"));
    }
}
