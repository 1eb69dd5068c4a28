//! The inference engine: a student model in ONNX Runtime, from pillars or points to a
//! [`LocalMap`](crate::local_map::LocalMap).
//!
//! ```no_run
//! use lidar2map::engine::{Engine, Provider};
//! # fn main() -> lidar2map::Result<()> {
//! let engine = Engine::builder("student.onnx")
//!     .with_threads(2)
//!     .with_provider(Provider::Cpu)
//!     .with_sessions(1)
//!     .commit()?;
//! println!("{} classes on a {:?} grid", engine.meta().classes.len(), engine.meta().grid);
//! # Ok(())
//! # }
//! ```
//!
//! At load the engine reads the model's `metadata_props` ([`crate::model_meta`]) and checks
//! the graph against them: input and output names, element types (f32 or f16 per the
//! metadata's precision, i64 cell index) and shapes (`[?, 15]`, `[?, 1]`,
//! `[1, classes, rows, cols]` from the metadata's classes and grid), and its quantization
//! nodes: an INT8 model's `QuantizeLinear` / `DequantizeLinear` scales and zero points must be
//! well-formed initializers, and only an INT8 model may have such nodes. Any difference is an
//! [`Error::ModelMismatch`] naming what differs; a file ONNX Runtime cannot load is an
//! [`Error::Model`].
//!
//! # Threads
//! An [`Engine`] is `Send + Sync`: share it (e.g. in an `Arc`) between threads. ONNX Runtime
//! sessions run one inference at a time (`Session::run` takes `&mut self`), so the engine
//! holds a pool of [`EngineBuilder::with_sessions`] sessions, each behind its own mutex. A
//! call takes the first free session (starting from a rotating offset, so load spreads) and
//! waits for one when all are busy: up to `k` inferences run at once. Each session has
//! [`EngineBuilder::with_threads`] intra-op threads and its own copy of the weights.

mod contract;
mod frame;
mod io;
mod pool;
pub mod provider;
mod qdq;
pub mod runtime;

use std::path::{Path, PathBuf};

pub use frame::{FrameStats, FrameTimings};
pub use provider::Provider;

use crate::error::{Error, Result};
use crate::model_meta::{ModelMeta, POINT_FEATURES};
use ort::session::Session;
use pool::SessionPool;

/// Configures and loads an [`Engine`]; see [`Engine::builder`].
#[derive(Clone, Debug)]
pub struct EngineBuilder {
    model_path: PathBuf,
    threads: Option<usize>,
    provider: Provider,
    fallback: bool,
    runtime_library: Option<PathBuf>,
    sessions: usize,
    spinning: Option<bool>,
}

impl EngineBuilder {
    /// Intra-op threads of each session (default: ONNX Runtime's choice for one session, the
    /// available cores divided among the sessions for several).
    pub fn with_threads(mut self, threads: usize) -> Self {
        self.threads = Some(threads);
        self
    }

    /// The execution provider (default [`Provider::Cpu`]).
    pub fn with_provider(mut self, provider: Provider) -> Self {
        self.provider = provider;
        self
    }

    /// Whether a provider that cannot be registered falls back to the CPU (default `false`:
    /// it is an [`Error::Provider`]). See [`Engine::provider`] for the one in use.
    pub fn with_provider_fallback(mut self, fallback: bool) -> Self {
        self.fallback = fallback;
        self
    }

    /// The ONNX Runtime library file to load (default: see [`runtime`]).
    pub fn with_runtime_library(mut self, path: impl Into<PathBuf>) -> Self {
        self.runtime_library = Some(path.into());
        self
    }

    /// Whether ONNX Runtime's intra-op threads spin while they wait for work (default: ONNX
    /// Runtime's, which spins). Spinning shortens each run on an otherwise idle machine; when
    /// every core is busy (all cores as intra-op threads beside other work, or several
    /// sessions at once) the spinning threads take time from the threads doing the work, so
    /// turn it off there.
    pub fn with_spinning(mut self, spinning: bool) -> Self {
        self.spinning = Some(spinning);
        self
    }

    /// Number of sessions, i.e. of inferences that can run at once (default 1).
    pub fn with_sessions(mut self, sessions: usize) -> Self {
        self.sessions = sessions;
        self
    }

    /// Loads the library (once per process), the model and its sessions, and checks the model.
    ///
    /// # Errors
    /// [`Error::InvalidArgument`] for 0 sessions or threads, [`Error::RuntimeLibrary`],
    /// [`Error::Io`] reading the file, [`Error::Model`] for a file ONNX Runtime cannot load,
    /// [`Error::ModelMismatch`] for missing metadata or a graph that differs from it,
    /// [`Error::Provider`] for a provider that cannot be registered (without fallback).
    pub fn commit(self) -> Result<Engine> {
        if self.sessions == 0 {
            return Err(Error::InvalidArgument("engine: sessions must be at least 1, found 0".into()));
        }
        if self.threads == Some(0) {
            return Err(Error::InvalidArgument("engine: threads must be at least 1, found 0".into()));
        }
        let env = runtime::environment(self.runtime_library.as_deref())?;
        let runtime_library = runtime::loaded_library().unwrap_or_default();
        let path = self.model_path.clone();
        let bytes = std::fs::read(&path).map_err(|e| Error::io(&path, e))?;
        let quantization = qdq::check(&path, &bytes)?;
        let threads = self.threads.or_else(|| {
            (self.sessions > 1).then(|| {
                let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
                (cores / self.sessions).max(1)
            })
        });

        let (first, provider, fallback_reason) =
            match create_session(&env, &path, &bytes, threads, self.spinning, self.provider) {
                Ok(s) => (s, self.provider, None),
                Err(e)
                    if self.fallback
                        && self.provider != Provider::Cpu
                        && e.code() == crate::ErrorCode::Provider =>
                {
                    let s = create_session(&env, &path, &bytes, threads, self.spinning, Provider::Cpu)?;
                    (s, Provider::Cpu, Some(e.to_string()))
                }
                Err(e) => return Err(e),
            };
        let meta = contract::read_meta(&path, &first)?;
        if let Some(summary) = quantization {
            contract::check_quantization(&path, &meta, summary)?;
        }
        let output_shape = contract::check_io(&path, &first, &meta)?;
        let mut sessions = vec![first];
        for _ in 1..self.sessions {
            sessions.push(create_session(&env, &path, &bytes, threads, self.spinning, provider)?);
        }
        let engine = Engine {
            path,
            meta,
            provider,
            requested_provider: self.provider,
            fallback_reason,
            threads,
            runtime_library,
            pool: SessionPool::new(sessions)?,
            pillarizers: frame::PillarizerPool::default(),
        };
        if output_shape == contract::OutputShape::Dynamic {
            // The graph leaves some output dimensions open: check them on a one-point run.
            let features = vec![0f32; POINT_FEATURES.len()];
            engine.run_model_inputs(&features, &[0])?;
        }
        Ok(engine)
    }
}

/// Creates one session of the model on `provider`.
fn create_session(
    env: &ort::environment::Environment,
    path: &Path,
    bytes: &[u8],
    threads: Option<usize>,
    spinning: Option<bool>,
    provider: Provider,
) -> Result<Session> {
    let setup = |e: String| Error::Internal(format!("configuring an ONNX Runtime session: {e}"));
    let mut builder = Session::builder(env).map_err(|e| setup(e.to_string()))?;
    builder = builder.with_inter_threads(1).map_err(|e| setup(e.to_string()))?;
    if let Some(t) = threads {
        builder = builder.with_intra_threads(t).map_err(|e| setup(e.to_string()))?;
    }
    if let Some(spin) = spinning {
        builder = builder.with_intra_op_spinning(spin).map_err(|e| setup(e.to_string()))?;
    }
    provider::register(&mut builder, provider)?;
    builder.commit_from_memory(bytes).map_err(|e| Error::Model {
        path: path.to_path_buf(),
        what: format!("ONNX Runtime cannot load it (not an ONNX model, or a corrupt one): {e}"),
    })
}

/// A loaded student model, ready for inference from several threads.
#[derive(Debug)]
pub struct Engine {
    path: PathBuf,
    meta: ModelMeta,
    provider: Provider,
    requested_provider: Provider,
    fallback_reason: Option<String>,
    threads: Option<usize>,
    runtime_library: PathBuf,
    pool: SessionPool,
    pillarizers: frame::PillarizerPool,
}

impl Engine {
    /// A builder for the model at `model_path` (CPU, 1 session, default threads, no fallback).
    pub fn builder(model_path: impl Into<PathBuf>) -> EngineBuilder {
        EngineBuilder {
            model_path: model_path.into(),
            threads: None,
            provider: Provider::Cpu,
            fallback: false,
            runtime_library: None,
            sessions: 1,
            spinning: None,
        }
    }

    /// The model's metadata: grid, classes, sweeps, precision, provenance.
    pub fn meta(&self) -> &ModelMeta {
        &self.meta
    }

    /// The model file.
    pub fn model_path(&self) -> &Path {
        &self.path
    }

    /// The provider the sessions run on (CPU after a fallback).
    pub fn provider(&self) -> Provider {
        self.provider
    }

    /// The provider that was asked for.
    pub fn requested_provider(&self) -> Provider {
        self.requested_provider
    }

    /// Why the requested provider was not used, after a fallback to the CPU.
    pub fn fallback_reason(&self) -> Option<&str> {
        self.fallback_reason.as_deref()
    }

    /// Number of sessions (inferences that can run at once).
    pub fn sessions(&self) -> usize {
        self.pool.len()
    }

    /// Intra-op threads per session (`None`: ONNX Runtime's default).
    pub fn threads(&self) -> Option<usize> {
        self.threads
    }

    /// The ONNX Runtime library file in use.
    pub fn runtime_library(&self) -> &Path {
        &self.runtime_library
    }

    /// Runs the model on its raw inputs and returns the logits (no softmax).
    ///
    /// # Shapes
    /// - `point_features`: `[N, 15]` row-major, columns as in
    ///   [`crate::model_meta::POINT_FEATURES`];
    /// - `point_cell_index`: `[N]`, flat cell index `row * cols + col` of the model's grid;
    /// - returns `[classes, rows, cols]`.
    ///
    /// # Errors
    /// [`Error::InvalidArgument`] for inconsistent inputs (lengths, an index outside the grid,
    /// a non-finite feature), [`Error::Inference`] when ONNX Runtime fails,
    /// [`Error::ModelMismatch`] for an output that differs from the metadata.
    pub fn run_model_inputs(&self, point_features: &[f32], point_cell_index: &[i64]) -> Result<Vec<f32>> {
        self.run_features(io::Features::F32(point_features), point_cell_index)
    }

    /// [`Engine::run_model_inputs`] for features of either type.
    fn run_features(&self, point_features: io::Features<'_>, point_cell_index: &[i64]) -> Result<Vec<f32>> {
        io::check_inputs(point_features, point_cell_index, self.meta.grid.cells())?;
        self.run_checked_inputs(point_features, point_cell_index).map(|(logits, _)| logits)
    }

    /// [`Engine::run_model_inputs`] on inputs known to pass its checks; also returns the time
    /// spent inside `Session::run`.
    fn run_checked_inputs(
        &self,
        point_features: io::Features<'_>,
        point_cell_index: &[i64],
    ) -> Result<(Vec<f32>, std::time::Duration)> {
        self.pool.with_session(|slot| io::run(&self.path, &self.meta, slot, point_features, point_cell_index))
    }

    /// The names of the model's inputs and outputs, for diagnostics.
    pub fn io_names(&self) -> Result<(Vec<String>, Vec<String>)> {
        self.pool.first(|s| {
            (
                s.inputs().iter().map(|i| i.name().to_string()).collect(),
                s.outputs().iter().map(|o| o.name().to_string()).collect(),
            )
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn assert_send_sync<T: Send + Sync>() {}

    #[test]
    fn engine_is_send_and_sync() {
        assert_send_sync::<Engine>();
    }

    #[test]
    fn bad_builder_arguments_are_refused_before_loading() {
        let e = Engine::builder("x.onnx").with_sessions(0).commit().unwrap_err();
        assert_eq!(e.code(), crate::ErrorCode::InvalidArgument);
        let e = Engine::builder("x.onnx").with_threads(0).commit().unwrap_err();
        assert!(e.to_string().contains("threads"), "{e}");
    }

    #[test]
    fn a_file_that_is_not_onnx_is_a_model_error() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("not-a-model.onnx");
        std::fs::write(&path, b"this is not a protobuf").unwrap();
        let e = Engine::builder(&path).commit().unwrap_err();
        assert_eq!(e.code(), crate::ErrorCode::Model, "{e}");
        assert!(e.to_string().contains("not-a-model.onnx"), "{e}");
        let e = Engine::builder(dir.path().join("missing.onnx")).commit().unwrap_err();
        assert_eq!(e.code(), crate::ErrorCode::Io, "{e}");
        assert!(e.to_string().contains("missing.onnx"), "{e}");
    }

    #[test]
    #[cfg(not(feature = "cuda"))]
    fn cuda_without_the_feature_names_the_feature() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("m.onnx");
        std::fs::write(&path, b"x").unwrap();
        let e = Engine::builder(&path).with_provider(Provider::Cuda).commit().unwrap_err();
        assert_eq!(e.code(), crate::ErrorCode::Provider, "{e}");
        assert!(e.to_string().contains("feature `cuda`"), "{e}");
        // With fallback the provider error is gone; the (bad) model is what fails next.
        let e = Engine::builder(&path)
            .with_provider(Provider::Cuda)
            .with_provider_fallback(true)
            .commit()
            .unwrap_err();
        assert_eq!(e.code(), crate::ErrorCode::Model, "{e}");
    }

    /// With the `cuda` feature on and a CPU-only ONNX Runtime (as provisioned here), CUDA cannot
    /// register: without fallback that is an [`Error::Provider`]; with fallback loading goes on
    /// on the CPU (and then fails on the bad model file, proving the provider step passed).
    #[test]
    #[cfg(feature = "cuda")]
    fn cuda_on_a_cpu_only_runtime_is_a_provider_error_unless_fallback() {
        use ort::ep::ExecutionProvider;
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("m.onnx");
        std::fs::write(&path, b"x").unwrap();
        runtime::environment(None).unwrap();
        if ort::ep::CUDA::is_available().unwrap_or(false) {
            return; // a GPU build: covered by the device checks, not here
        }
        let e = Engine::builder(&path).with_provider(Provider::Cuda).commit().unwrap_err();
        assert_eq!(e.code(), crate::ErrorCode::Provider, "{e}");
        assert!(e.to_string().contains("cuda"), "{e}");
        let e = Engine::builder(&path)
            .with_provider(Provider::Cuda)
            .with_provider_fallback(true)
            .commit()
            .unwrap_err();
        assert_eq!(e.code(), crate::ErrorCode::Model, "{e}");
    }
}
