//! Typed errors of the file formats. Every message names the file and/or the tensor key
//! involved. This module imports nothing of the modules that use it.

use std::path::PathBuf;

/// Formats a shape as `[a, b, c]`.
pub fn fmt_shape(shape: &[usize]) -> String {
    let parts: Vec<String> = shape.iter().map(|d| d.to_string()).collect();
    format!("[{}]", parts.join(", "))
}

#[derive(Debug, thiserror::Error)]
pub enum WeightsError {
    #[error("{path}: {source}")]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    /// The safetensors header or layout is invalid (truncated file, bad offsets, bad JSON).
    #[error("{path}: not a valid safetensors file ({reason}); the file may be truncated or corrupt")]
    InvalidSafetensors { path: PathBuf, reason: String },
    #[error("{path}: tensor `{key}` has unsupported dtype {dtype}")]
    UnsupportedDtype { path: PathBuf, key: String, dtype: String },
    #[error("{path}: no tensor named `{key}`")]
    MissingTensor { path: PathBuf, key: String },
    #[error("tensor `{key}`: expected shape {}, found {}", fmt_shape(.expected), fmt_shape(.found))]
    ShapeMismatch {
        key: String,
        expected: Vec<usize>,
        found: Vec<usize>,
    },
    #[error("tensor `{key}`: {reason}")]
    BadTensor { key: String, reason: String },
    #[error("{path}: invalid manifest: {reason}")]
    Manifest { path: PathBuf, reason: String },
    /// Zip container problems (torch .pth files).
    #[error("{path}: invalid zip archive: {reason}")]
    Zip { path: PathBuf, reason: String },
    /// Pickle content of a torch .pth file that is not a plain state dict of tensors.
    #[error("{path}: {reason}")]
    Pickle { path: PathBuf, reason: String },
}

pub type Result<T, E = WeightsError> = std::result::Result<T, E>;
