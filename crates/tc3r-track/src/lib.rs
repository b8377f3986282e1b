//! Tracking around the networks: preprocessing, pointmap normalization, the long-video
//! driver and metrics.

pub mod clip;
pub mod cv_resize;
pub mod da3_chunks;
pub mod da3_geometry;
pub mod da3_input;
pub mod driver;
pub mod metrics;
pub mod pipeline;
pub mod preprocess;
pub mod resize;
pub mod settings;

pub use clip::{Clip, ClipError, ClipFiles, DepthConvention, Extrinsics};
pub use driver::{auto_stride, interleaved_runs, track_video};
pub use pipeline::{track_clip, ClipTracks, RunOptions};
pub use preprocess::{Pointmap, PreprocessConfig};
pub use resize::ResizeMode;
pub use settings::Settings;

/// Errors of tracking.
#[derive(Debug, thiserror::Error)]
pub enum TrackError {
    #[error(transparent)]
    Model(#[from] tc3r_model::ModelError),
    #[error(transparent)]
    Backend(#[from] tc3r_gpu::Error),
    #[error("input: {0}")]
    Input(String),
    /// A clip that fails [`Clip::validate`].
    #[error(transparent)]
    Clip(#[from] ClipError),
    /// The clip does not fit [`crate::pipeline::RunOptions::max_memory`] even at one frame per
    /// VAE pass.
    #[error("memory: {detail} needs a predicted peak of {} MiB, over the budget of {} MiB", needed >> 20, budget >> 20)]
    Memory { needed: u64, budget: u64, detail: String },
    /// [`RunOptions::cancel`] was set (checked between clips, stages and DiT blocks).
    #[error("cancelled")]
    Cancelled,
}

impl TrackError {
    /// Whether this is a cancellation (here or inside the model).
    pub fn is_cancelled(&self) -> bool {
        matches!(
            self,
            TrackError::Cancelled | TrackError::Model(tc3r_model::ModelError::Cancelled)
        )
    }
}

/// Result alias of the tracking crate.
pub type Result<T, E = TrackError> = std::result::Result<T, E>;
