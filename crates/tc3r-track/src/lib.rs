//! Tracking around the networks: preprocessing, pointmap normalization, the long-video
//! driver and metrics.

pub mod driver;
pub mod metrics;
pub mod pipeline;
pub mod preprocess;
pub mod resize;

pub use driver::{auto_stride, interleaved_runs, track_video};
pub use pipeline::{track_clip, ClipTracks, RunOptions};
pub use preprocess::{Clip, Pointmap, PreprocessConfig};

/// Errors of tracking.
#[derive(Debug, thiserror::Error)]
pub enum TrackError {
    #[error(transparent)]
    Model(#[from] tc3r_model::ModelError),
    #[error(transparent)]
    Backend(#[from] tc3r_gpu::Error),
    #[error("input: {0}")]
    Input(String),
}

/// Result alias of the tracking crate.
pub type Result<T, E = TrackError> = std::result::Result<T, E>;
