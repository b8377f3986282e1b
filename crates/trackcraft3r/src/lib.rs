//! # trackcraft3r
//!
//! Dense 3D tracking with TrackCraft3R (a Wan2.1 video diffusion transformer repurposed as a
//! tracker) on wgpu compute shaders. Given a clip, its per-frame depth and cameras, one
//! forward pass returns the 3D position of every frame-0 pixel in every frame, with
//! visibility, in frame-0 camera coordinates.
//!
//! ```no_run
//! use trackcraft3r::{Clip, Device, TrackOptions, Tracker};
//! # fn main() -> Result<(), trackcraft3r::Error> {
//! let tracker = Tracker::builder()
//!     .base("Wan2.1-T2V-1.3B/diffusion_pytorch_model.safetensors")
//!     .checkpoint("trackcraft3r/model.safetensors")
//!     .null_context("null_context.safetensors")
//!     .device(Device::Gpu(Default::default()))
//!     .build()?;
//! let clip = Clip::from_npz("input.npz")?;
//! let tracks = tracker.track(&clip, &TrackOptions::default())?;
//! println!("{} frames of {}x{}", tracks.frames, tracks.height, tracks.width);
//! # Ok(()) }
//! ```

mod error;
pub mod export;
mod input;
mod tracker;

pub use error::Error;
pub use input::{Clip, ClipFiles, DepthConvention, Extrinsics};
pub use tracker::{Device, ProgressFn, SharedDevice, TrackOptions, Tracker, TrackerBuilder, Tracks};

/// Re-exported building blocks for advanced use.
pub mod internals {
    pub use tc3r_gpu as gpu;
    pub use tc3r_io as io;
    pub use tc3r_model as model;
    pub use tc3r_track as track;
    pub use tc3r_weights as weights;
}
