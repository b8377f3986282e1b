//! The TrackCraft3R networks on the backend trait: per-frame Wan VAE, Wan2.1 DiT with dual
//! latents, and the T5 null context.

pub mod dit;
pub mod model;
pub mod source;
pub mod t5;
pub mod tally;
pub mod vae;
pub mod weights;

pub use dit::{Dit, DitConfig, DitTrace, WeightsMode};
pub use model::{Forward, ModelSources, Trace, TrackModel, WeightPlan};
pub use source::{HostTensor, LoraPair, Prefixed, WeightSource};
pub use tally::Tally;
pub use vae::{Decoder, Encoder, Vae, VaeConfig};
pub use weights::{host_tensor, read_null_context};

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
