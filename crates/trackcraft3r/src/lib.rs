//! # trackcraft3r
//!
//! Dense 3D tracking with TrackCraft3R (a Wan2.1 video diffusion transformer repurposed as a
//! tracker) on wgpu compute shaders. Given a clip, its per-frame depth and cameras, one
//! forward pass returns the 3D position of every frame-0 pixel in every frame, with
//! visibility, in frame-0 camera coordinates.
//!
//! ## Quick start
//!
//! The golden tiny model (random weights in the released file layout) runs on the CPU
//! reference in a few seconds:
//!
//! ```
//! use trackcraft3r::{Clip, Device, TrackOptions, Tracker};
//! # fn main() -> Result<(), trackcraft3r::Error> {
//! let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../tests/golden/tiny");
//! let tracker = Tracker::builder()
//!     .base(dir.join("base_dit.safetensors"))
//!     .checkpoint(dir.join("trackcraft3r.safetensors"))
//!     .null_context(dir.join("null_context.safetensors"))
//!     .config(dir.join("config.json")) // optional
//!     .device(Device::Cpu)
//!     .build()?;
//! let clip = Clip::from_npz(dir.join("input.npz"))?;
//! let tracks = tracker.track(&clip, &TrackOptions::default())?;
//! assert_eq!((tracks.frames, tracks.height, tracks.width), (5, 64, 96));
//! // Where did the point seen at frame-0 pixel (u 10, v 20) go in frame 3?
//! let p = tracks.query(10, 20).unwrap()[3];
//! let _pixel_in_frame_3 = tracks.project(p, 3);
//! # Ok(()) }
//! ```
//!
//! ## Loading
//!
//! [`Tracker::builder`] takes three weight sources, each a path (memory-mapped; only the
//! tensors the model uses are read) or the bytes of a safetensors file
//! ([`TrackerBuilder::base_bytes`], ...), or for the two model files any
//! [`internals::weights::TensorSource`]:
//!
//! - the base DiT, `Wan2.1-T2V-1.3B/diffusion_pytorch_model.safetensors` (original Wan or
//!   diffusers key layout);
//! - the TrackCraft3R checkpoint `model.safetensors` (`pipe.dit.*` LoRA and heads,
//!   `pipe.vae*.*`);
//! - the null text context, made once with `trackcraft3r null-context` from the umT5 `.pth`.
//!
//! The config (`config.json`) is optional: sizes are inferred from the tensors, and the
//! inference constants (timestep, depth clipping, percentiles, 480 x 832 resolution)
//! default to the official ones. Everything is validated before anything is uploaded.
//!
//! ## Clips and conventions
//!
//! A [`Clip`] (defined in `tc3r-track` and re-exported here) is validated when it is built
//! ([`Clip::new`], [`Clip::from_npz`], [`Clip::from_arrays`]), by the one check
//! [`Clip::validate`]; a clip that exists is one the tracker accepts.
//!
//! - `rgb` is (T, H, W, 3) uint8, row-major; `depth` (T, H, W) is **z-depth** (distance
//!   along the optical axis, not along the ray) in metres. NaN, infinite and non-positive
//!   depth is masked and reported in [`Clip::warnings`].
//! - Intrinsics are fx, fy, cx, cy in pixels at the clip's resolution; pixel (u, v) is
//!   column u, row v, with integer coordinates at pixel centres (no half-pixel offset).
//! - Extrinsics are 4x4 **world-to-camera** (w2c, OpenCV axes: x right, y down, z forward)
//!   per frame, as DA3 writes them. Camera-to-world matrices (ViPE) are accepted with
//!   [`Extrinsics::CameraToWorld`] and inverted. Non-rigid matrices are rejected; a likely
//!   w2c/c2w mix-up is reported as a warning.
//! - Outputs ([`Tracks`]) are at the model resolution, in **frame 0's camera space**
//!   (frame 0's camera is the world): `track_map[t, v, u]` is where the point seen at
//!   frame-0 pixel (u, v) is at frame t. [`Tracks::project`] maps such a point into any
//!   frame's pixels, [`Tracks::queries`] and [`Tracks::sample_grid`] extract sparse tracks.
//!
//! ## Long videos
//!
//! The same [`Tracker::track`] call handles any length: clips of at most
//! [`TrackOptions::clip_frames`] frames (12) that all start with frame 0 are run one after
//! another and merged, so peak device memory does not grow with the length. Set
//! [`TrackOptions::interleave_stride`] or explicit [`TrackOptions::runs`] to choose the
//! clips, [`TrackOptions::progress`] to observe them and [`TrackOptions::cancel`] (a
//! [`CancelToken`]) to stop from another thread:
//!
//! ```
//! use std::sync::Arc;
//! use trackcraft3r::{CancelToken, TrackOptions};
//! let cancel = CancelToken::new();
//! let opts = TrackOptions {
//!     clip_frames: 12,
//!     progress: Some(Arc::new(|done, total| eprintln!("clip {done}/{total}"))),
//!     cancel: Some(cancel.clone()),
//!     ..Default::default()
//! };
//! // From another thread, while `tracker.track(&clip, &opts)` runs:
//! cancel.cancel();
//! assert!(opts.cancel.as_ref().unwrap().is_cancelled());
//! ```
//!
//! The token is checked between clips, before each network stage and before each DiT
//! block; the run then returns [`Error::Cancelled`].
//!
//! ## Devices
//!
//! [`Device::Gpu`] (the default) opens a wgpu device on the best adapter (Vulkan, Metal or
//! DX12; `TRACKCRAFT3R_ADAPTER` or [`internals::gpu::gpu::GpuOptions::adapter`] picks one by
//! name). [`Device::shared`] runs on a device the host application created, e.g. the one
//! its renderer uses; request it with [`Tracker::required_limits`]:
//!
//! ```no_run
//! # fn main() -> Result<(), Box<dyn std::error::Error>> {
//! let instance = wgpu::Instance::new(wgpu::InstanceDescriptor::new_without_display_handle());
//! let adapter = pollster::block_on(instance.request_adapter(&Default::default()))?;
//! let (device, queue) = pollster::block_on(adapter.request_device(&wgpu::DeviceDescriptor {
//!     // At least these; `adapter.limits()` (all the adapter offers) allows larger buffers
//!     // and so larger VAE frame batches.
//!     required_limits: trackcraft3r::Tracker::required_limits(),
//!     ..Default::default()
//! }))?;
//! let tracker = trackcraft3r::Tracker::builder()
//!     .base("diffusion_pytorch_model.safetensors")
//!     .checkpoint("model.safetensors")
//!     .null_context("null_context.safetensors")
//!     .device(trackcraft3r::Device::shared(device.clone(), queue.clone(), adapter.get_info()))
//!     .build()?;
//! # let _ = tracker; Ok(()) }
//! ```
//!
//! A device with too-low limits is refused with [`Error::Backend`] naming every missing
//! limit. The other way round, [`Tracker::wgpu_device`] hands out the device a tracker
//! created. [`Device::Cpu`] is the naive reference: exact but slow, for tests and machines
//! without Vulkan (Mesa's lavapipe driver is the faster CPU route).
//!
//! Results are returned in host memory. Handing them out as GPU buffers (no read-back) is
//! not provided: the track map is assembled on the host from the decoded residual and the
//! normalization constants, long videos are merged on the host, and the model's buffers
//! belong to a pool that reuses them for the next call.
//!
//! ## Many clips, many GPUs
//!
//! [`batch`] runs many clips through one loaded tracker, each clip's outputs committed
//! atomically under a done marker so that an interrupted run resumes where it stopped
//! (`trackcraft3r batch`, and per worker in the Python `trackcraft3r.ray` pipeline).
//! [`adapters`] lists the GPU adapters and maps a scheduler's CUDA GPU id to one of them
//! (Vulkan ignores `CUDA_VISIBLE_DEVICES`).
//!
//! ## Errors
//!
//! Every fallible function returns [`Error`] ([`Clip`]'s constructors return a
//! [`ClipError`], which converts into it): [`Error::Clip`] for a clip that cannot be built
//! (naming the field or array and its shape), [`Error::Input`] for other inputs that make no
//! sense (with what is wrong and how to fix it), [`Error::Weights`] for missing, truncated
//! or mis-shaped files, [`Error::Backend`] for adapters, device limits and device loss,
//! [`Error::Cancelled`] for a cancelled run. Bad input never panics.
//!
//! ## Threading
//!
//! [`Tracker`] is `Send + Sync`; share it with an `Arc`. Calls to [`Tracker::track`] from
//! several threads are serialized by a mutex inside the tracker (each run gets the whole
//! device), and give the same results as sequential calls. [`Clip`], [`Tracks`],
//! [`TrackOptions`] and [`CancelToken`] are plain `Send + Sync` values. Progress callbacks
//! run on the thread that called `track`.
//!
//! ## Viewing a result
//!
//! [`viewer::write_viewer`] writes one self-contained HTML file (no network access when it
//! is opened) that shows the tracks in 3D: the frame-0 point cloud coloured by the video
//! moving along its tracks with fading trails, occluded points dimmed or hidden, the cameras
//! as frusta, with play/pause, a frame slider and orbit/zoom. `trackcraft3r track --viewer
//! tracks.html` and `tracker.viewer(...)` in Python write the same page.
//!
//! ## Quiet drivers
//!
//! Mesa's Vulkan drivers print `error: XDG_RUNTIME_DIR is invalid or not set` on machines
//! without a login session; call [`ensure_runtime_dir`] at the start of `main` (the
//! command-line tool and the Python module do) to give them a private one.
//!
//! ## Features
//!
//! One optional feature, off by default:
//!
//! - `demo`: the `demo` module, a small trained model and a clip with ground truth
//!   embedded in the library (about 7 MB), as run by `trackcraft3r demo` and
//!   `trackcraft3r.demo()` in Python: track the clip, score it against two trivial
//!   baselines, write the tracks NPZ and a preview GIF.
//!
//! There is no `gpu` feature: the networks and both backends are generic over the `Backend`
//! trait of `tc3r-gpu`, which depends on wgpu unconditionally, so such a feature could hide
//! [`Device::Gpu`] but would not remove a single dependency. The command-line tool (clap,
//! progress bars) and the Python bindings live in their own crates.

#![warn(missing_docs)]

pub mod adapters;
pub mod batch;
#[cfg(feature = "demo")]
pub mod demo;
mod error;
pub mod eval;
pub mod export;
pub mod geometry;
pub mod models;
mod runtime_dir;
mod tracker;
pub mod viewer;

pub use error::Error;
pub use runtime_dir::ensure_runtime_dir;
pub use tc3r_model::{Activations, CacheOutcome, WeightsMode};
pub use tc3r_track::clip::{Clip, ClipError, ClipFiles, DepthConvention, Extrinsics};
pub use tracker::{
    CancelToken, Device, ProgressFn, QueryTracks, SharedDevice, TrackOptions, Tracker, TrackerBuilder, Tracks,
};

/// Re-exported building blocks for advanced use: the backend trait and its wgpu and CPU
/// implementations, array and image I/O, the checkpoint file formats (`weights`), the
/// networks with the checkpoint layout and its load plan (`model`, `checkpoint`), and the
/// tracking pipeline. These crates follow this crate's version but their APIs are less stable.
pub mod internals {
    pub use tc3r_gpu as gpu;
    pub use tc3r_hub as hub;
    pub use tc3r_io as io;
    pub use tc3r_model as model;
    /// The TrackCraft3R checkpoint: config.json, key layouts, the validated plan, the loader.
    pub use tc3r_model::checkpoint;
    pub use tc3r_track as track;
    pub use tc3r_weights as weights;
}
