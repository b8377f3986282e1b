//! Typed errors of the DA3 networks: config.json, the tensor check against the preset, the
//! input views. Every message names the file, the key or the view involved.

use std::fmt;
use std::path::PathBuf;

use crate::checkpoint::PlanIssue;

/// Errors of loading and running a DA3 model.
#[derive(Debug, thiserror::Error)]
pub enum Da3Error {
    /// `config.json` could not be read or parsed.
    #[error("{file}: cannot read the DA3 config: {detail}")]
    ConfigRead { file: PathBuf, detail: String },
    /// `model_name` is none of the released presets.
    #[error("{file}: unknown DA3 model_name `{name}` (known: {})", crate::da3::config::PRESETS.join(", "))]
    UnknownModel { file: PathBuf, name: String },
    /// A config value is missing, malformed or not supported by this runtime.
    #[error("{file}: config `{key}`: {reason}")]
    Config { file: PathBuf, key: String, reason: String },
    /// The weight file does not match the architecture: every problem found is listed
    /// ([`PlanIssue::Missing`], [`PlanIssue::Shape`], [`PlanIssue::Unexpected`],
    /// [`PlanIssue::Dtype`], each naming the file and the key).
    #[error("{}", Issues(.issues))]
    Tensors { issues: Vec<PlanIssue> },
    /// No views were given.
    #[error("DA3 input: no views (at least one is needed)")]
    NoViews,
    /// A view with no pixels.
    #[error("DA3 input: view {view} is {height} x {width}: a zero-sized frame")]
    EmptyView { view: usize, height: usize, width: usize },
    /// The input tensor does not fit the network (size not a multiple of the patch, wrong
    /// element count).
    #[error("DA3 input: {0}")]
    Input(String),
    /// Weights, backend and file errors of the layers below.
    #[error(transparent)]
    Model(#[from] crate::ModelError),
    #[error(transparent)]
    Backend(#[from] tc3r_gpu::Error),
    #[error(transparent)]
    Files(#[from] tc3r_weights::WeightsError),
}

struct Issues<'a>(&'a [PlanIssue]);

impl fmt::Display for Issues<'_> {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "DA3 weights do not match the model ({} problem(s)):", self.0.len())?;
        for issue in self.0 {
            write!(f, "\n  - {issue}")?;
        }
        Ok(())
    }
}

/// Result alias of the DA3 module.
pub type Result<T, E = Da3Error> = std::result::Result<T, E>;
