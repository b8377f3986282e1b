//! Typed errors. Every message names the file and/or the tensor key involved.

use std::fmt;
use std::path::PathBuf;

use crate::dtype::DType;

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

/// One validation problem found by [`crate::plan()`], which collects all of them into
/// [`WeightsError::Plan`].
#[derive(Debug, Clone, PartialEq)]
pub enum PlanIssue {
    Missing {
        file: String,
        key: String,
        expected: Vec<usize>,
    },
    Unexpected {
        file: String,
        key: String,
        found: Vec<usize>,
    },
    Shape {
        file: String,
        key: String,
        expected: Vec<usize>,
        found: Vec<usize>,
    },
    Dtype {
        file: String,
        key: String,
        dtype: DType,
    },
    Duplicate {
        file: String,
        key: String,
        other: String,
        canonical: String,
    },
    /// A config value disagrees with the tensors, or cannot be inferred.
    Config {
        field: String,
        reason: String,
    },
}

impl fmt::Display for PlanIssue {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            PlanIssue::Missing { file, key, expected } => write!(
                f,
                "missing tensor `{key}` (expected shape {}) in {file}",
                fmt_shape(expected)
            ),
            PlanIssue::Unexpected { file, key, found } => write!(
                f,
                "unexpected tensor `{key}` (shape {}) in {file}: not used by the model",
                fmt_shape(found)
            ),
            PlanIssue::Shape {
                file,
                key,
                expected,
                found,
            } => write!(
                f,
                "tensor `{key}` in {file}: expected shape {}, found {}",
                fmt_shape(expected),
                fmt_shape(found)
            ),
            PlanIssue::Dtype { file, key, dtype } => {
                write!(f, "tensor `{key}` in {file}: dtype {dtype} is not a float type")
            }
            PlanIssue::Duplicate {
                file,
                key,
                other,
                canonical,
            } => write!(f, "tensors `{key}` and `{other}` in {file} both map to `{canonical}`"),
            PlanIssue::Config { field, reason } => write!(f, "config `{field}`: {reason}"),
        }
    }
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
