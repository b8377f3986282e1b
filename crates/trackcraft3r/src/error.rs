use tc3r_model::checkpoint::CheckpointError;

/// Every error of the public API.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    /// Checkpoint files: missing, truncated, mis-shaped or unexpected tensors, a bad
    /// config.json (file-format errors are [`CheckpointError::Files`]).
    #[error(transparent)]
    Weights(CheckpointError),
    /// Building or running the networks.
    #[error(transparent)]
    Model(#[from] tc3r_model::ModelError),
    /// Preprocessing or the clip driver.
    #[error(transparent)]
    Track(#[from] tc3r_track::TrackError),
    /// Reading or writing arrays and images.
    #[error(transparent)]
    Io(#[from] tc3r_io::IoError),
    /// The compute backend (adapter, device, buffer limits).
    #[error(transparent)]
    Backend(#[from] tc3r_gpu::Error),
    /// A clip that cannot be built or fails validation, naming the field and its shape
    /// (reading errors of its files are [`Error::Io`]).
    #[error(transparent)]
    Clip(tc3r_track::ClipError),
    /// A batch manifest line (or JSON object of job options) that cannot be read, naming the
    /// line and the key.
    #[error(transparent)]
    Manifest(#[from] crate::batch::ManifestError),
    /// Finding or downloading a model file (the Hub cache, the network, offline mode).
    #[error(transparent)]
    Hub(#[from] tc3r_hub::HubError),
    /// A weight argument that is neither an existing path nor a Hub reference.
    #[error(transparent)]
    Reference(#[from] tc3r_hub::RefError),
    /// Computing the null context from the T5 encoder.
    #[error(transparent)]
    T5(#[from] tc3r_model::t5::T5Error),
    /// Invalid input, with what is wrong and how to fix it.
    #[error("{0}")]
    Input(String),
    /// The run was stopped through its [`crate::CancelToken`].
    #[error("cancelled")]
    Cancelled,
    /// An earlier call panicked while holding the tracker; build a new one.
    #[error("the tracker is unusable: an earlier track call panicked; build a new tracker")]
    Poisoned,
}

impl From<CheckpointError> for Error {
    fn from(e: CheckpointError) -> Self {
        Error::Weights(e)
    }
}

impl From<tc3r_weights::WeightsError> for Error {
    fn from(e: tc3r_weights::WeightsError) -> Self {
        Error::Weights(CheckpointError::Files(e))
    }
}

impl From<tc3r_track::ClipError> for Error {
    fn from(e: tc3r_track::ClipError) -> Self {
        match e {
            tc3r_track::ClipError::Io(e) => Error::Io(e),
            e => Error::Clip(e),
        }
    }
}
