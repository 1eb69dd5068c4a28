//! The SDK's one error type.
//!
//! Every fallible function returns [`Result`]. Each [`Error`] has a stable numeric
//! [`ErrorCode`] (shared with the C ABI) and a message that names what was wrong: the file,
//! the field, what was expected and what was found.

use std::path::{Path, PathBuf};

/// Stable error codes, grouped by hundreds. The C ABI returns the same numbers.
#[repr(u32)]
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum ErrorCode {
    /// An argument was invalid (empty input, wrong length, out-of-range option).
    InvalidArgument = 100,
    /// A file could not be opened, read or written.
    Io = 200,
    /// A file's contents do not follow its format (truncated, bad header, unknown field type).
    Format = 201,
    /// An input is larger than the SDK accepts.
    TooLarge = 202,
    /// The ONNX Runtime shared library could not be found or loaded.
    RuntimeLibrary = 300,
    /// A model could not be loaded (not ONNX, unreadable graph).
    Model = 301,
    /// A model loaded but does not match what the SDK expects (metadata, names, shapes, types).
    ModelMismatch = 302,
    /// An execution provider could not be registered.
    Provider = 303,
    /// Inference failed inside ONNX Runtime.
    Inference = 304,
    /// A saved map is corrupted or of an unsupported version.
    MapStore = 400,
    /// An internal invariant failed (a bug); reported instead of panicking.
    Internal = 900,
}

/// The SDK's error.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    /// See [`ErrorCode::InvalidArgument`].
    #[error("invalid argument: {0}")]
    InvalidArgument(String),
    /// See [`ErrorCode::Io`].
    #[error("{path}: {source}")]
    Io {
        /// The file concerned.
        path: PathBuf,
        /// The operating system's error.
        #[source]
        source: std::io::Error,
    },
    /// See [`ErrorCode::Format`].
    #[error("{path}: {what}")]
    Format {
        /// The file concerned.
        path: PathBuf,
        /// What was wrong, naming the field and expected vs found.
        what: String,
    },
    /// See [`ErrorCode::TooLarge`].
    #[error("{path}: too large: {what}")]
    TooLarge {
        /// The file concerned (empty for in-memory input).
        path: PathBuf,
        /// What exceeded which limit.
        what: String,
    },
    /// See [`ErrorCode::RuntimeLibrary`].
    #[error("ONNX Runtime library: {0}")]
    RuntimeLibrary(String),
    /// See [`ErrorCode::Model`].
    #[error("model {path}: {what}")]
    Model {
        /// The model file.
        path: PathBuf,
        /// What was wrong.
        what: String,
    },
    /// See [`ErrorCode::ModelMismatch`].
    #[error("model {path}: {field}: expected {expected}, found {found}")]
    ModelMismatch {
        /// The model file.
        path: PathBuf,
        /// The metadata key, input or output that differs.
        field: String,
        /// What the SDK expects.
        expected: String,
        /// What the model has.
        found: String,
    },
    /// See [`ErrorCode::Provider`].
    #[error("execution provider {provider}: {what}")]
    Provider {
        /// The provider's name (`cuda`, `tensorrt`).
        provider: String,
        /// Why it failed.
        what: String,
    },
    /// See [`ErrorCode::Inference`].
    #[error("inference: {0}")]
    Inference(String),
    /// See [`ErrorCode::MapStore`].
    #[error("map store {path}: {what}")]
    MapStore {
        /// The map directory or tile file.
        path: PathBuf,
        /// What was wrong.
        what: String,
    },
    /// See [`ErrorCode::Internal`].
    #[error("internal error: {0}")]
    Internal(String),
}

impl Error {
    /// The stable numeric code of this error.
    pub fn code(&self) -> ErrorCode {
        match self {
            Error::InvalidArgument(_) => ErrorCode::InvalidArgument,
            Error::Io { .. } => ErrorCode::Io,
            Error::Format { .. } => ErrorCode::Format,
            Error::TooLarge { .. } => ErrorCode::TooLarge,
            Error::RuntimeLibrary(_) => ErrorCode::RuntimeLibrary,
            Error::Model { .. } => ErrorCode::Model,
            Error::ModelMismatch { .. } => ErrorCode::ModelMismatch,
            Error::Provider { .. } => ErrorCode::Provider,
            Error::Inference(_) => ErrorCode::Inference,
            Error::MapStore { .. } => ErrorCode::MapStore,
            Error::Internal(_) => ErrorCode::Internal,
        }
    }

    /// An I/O error on `path`.
    pub fn io(path: impl AsRef<Path>, source: std::io::Error) -> Self {
        Error::Io { path: path.as_ref().to_path_buf(), source }
    }

    /// A format error in `path`.
    pub fn format(path: impl AsRef<Path>, what: impl Into<String>) -> Self {
        Error::Format { path: path.as_ref().to_path_buf(), what: what.into() }
    }
}

/// The SDK's result type.
pub type Result<T, E = Error> = std::result::Result<T, E>;
