//! The error type of the model crate. It imports nothing of the modules that use it
//! (the checkpoint's error type is a leaf module too).

use crate::checkpoint::error::CheckpointError;

/// Errors of model loading and running.
#[derive(Debug, thiserror::Error)]
pub enum ModelError {
    #[error(transparent)]
    Backend(#[from] tc3r_gpu::Error),
    #[error("weight {key}: expected shape {expected:?}, found {found:?}")]
    WeightShape {
        key: String,
        expected: Vec<usize>,
        found: Vec<usize>,
    },
    #[error(transparent)]
    Files(#[from] tc3r_weights::WeightsError),
    /// The checkpoint does not match the model (plan problems, config.json, keys outside the plan).
    #[error(transparent)]
    Checkpoint(#[from] CheckpointError),
    #[error("missing weight {key}")]
    MissingWeight { key: String },
    #[error("weights: {0}")]
    Weights(String),
    #[error("config: {0}")]
    Config(String),
    #[error("input: {0}")]
    Input(String),
    /// The caller's cancel check returned true between two stages or DiT blocks.
    #[error("cancelled")]
    Cancelled,
}

/// Result alias of the model crate.
pub type Result<T, E = ModelError> = std::result::Result<T, E>;
