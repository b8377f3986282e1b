//! Typed errors of the checkpoint: planning problems, config.json, lookups outside the plan.
//! This module imports nothing of the modules that use it.

use std::fmt;
use std::path::PathBuf;

use tc3r_weights::error::fmt_shape;
use tc3r_weights::{DType, WeightsError};

#[derive(Debug, thiserror::Error)]
pub enum CheckpointError {
    /// Reading a file (safetensors, .pth, manifest, config.json).
    #[error(transparent)]
    Files(#[from] WeightsError),
    /// A key that the model asked for but the plan does not contain.
    #[error("tensor `{key}` is not part of the model plan{hint}")]
    NotInPlan { key: String, hint: String },
    /// Planning found problems; all of them are listed.
    #[error("{}", PlanIssues(.0))]
    Plan(Vec<PlanIssue>),
    #[error("{path}: invalid config: {reason}")]
    Config { path: PathBuf, reason: String },
}

/// One validation problem found by [`super::plan()`], which collects all of them into
/// [`CheckpointError::Plan`].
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

/// Result alias of the checkpoint module.
pub type Result<T, E = CheckpointError> = std::result::Result<T, E>;
