//! Typed errors. Every message names the file and/or the tensor key involved.

use std::fmt;
use std::path::PathBuf;

use crate::plan::PlanIssue;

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
    /// A key that the model asked for but the plan does not contain.
    #[error("tensor `{key}` is not part of the model plan{hint}")]
    NotInPlan { key: String, hint: String },
    #[error("tensor `{key}`: {reason}")]
    BadTensor { key: String, reason: String },
    /// Planning found problems; all of them are listed.
    #[error("{}", PlanIssues(.0))]
    Plan(Vec<PlanIssue>),
    #[error("{path}: invalid manifest: {reason}")]
    Manifest { path: PathBuf, reason: String },
    #[error("{path}: invalid config: {reason}")]
    Config { path: PathBuf, reason: String },
    /// Zip container problems (torch .pth files).
    #[error("{path}: invalid zip archive: {reason}")]
    Zip { path: PathBuf, reason: String },
    /// Pickle content of a torch .pth file that is not a plain state dict of tensors.
    #[error("{path}: {reason}")]
    Pickle { path: PathBuf, reason: String },
}

struct PlanIssues<'a>(&'a [PlanIssue]);

impl fmt::Display for PlanIssues<'_> {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "weight plan failed with {} problem(s):", self.0.len())?;
        for issue in self.0 {
            write!(f, "\n  - {issue}")?;
        }
        Ok(())
    }
}

pub type Result<T, E = WeightsError> = std::result::Result<T, E>;
