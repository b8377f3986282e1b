//! Depth Anything 3 on the backend trait (docs/da3.md): every released network, from its
//! `config.json` + `model.safetensors` as the Hub publishes them.
//!
//! - [`config`]: the preset table and `config.json` (with the explicit `arch` of test models);
//! - [`tensors`]: every tensor of a file of a given architecture, and the check of a file
//!   against it (typed issues naming file and key);
//! - [`host`]: the host-side math (position-grid resample, UV embedding, reference view,
//!   cameras, quantiles, the nested alignment);
//! - [`plan`]: the memory plan (weights and the forward's peak) before anything is loaded;
//! - [`Da3`]: the model, `Da3::forward(&backend, &views) -> Da3Output`.
//!
//! ```no_run
//! # fn main() -> tc3r_model::da3::Result<()> {
//! use tc3r_gpu::cpu::CpuBackend;
//! use tc3r_model::da3::{Da3, Da3Input};
//! let be = CpuBackend::new();
//! let model = Da3::open(&be, std::path::Path::new("DA3-SMALL"))?;
//! let (h, w) = (280, 504);
//! let pixels = vec![0f32; 2 * 3 * h * w]; // two normalized views [S, 3, H, W]
//! let out = model.forward(&be, &Da3Input::new(h, w, pixels)?)?;
//! println!("depth of view 0 at the centre: {}", out.depth[(h / 2) * w + w / 2]);
//! # Ok(()) }
//! ```

mod backbone;
pub mod config;
mod error;
mod head;
pub mod host;
mod io;
mod model;
mod params;
pub mod plan;
pub mod tensors;
mod trace;

pub use config::{Da3Arch, Da3Config, Family};
pub use error::{Da3Error, Result};
pub use host::{Camera, NestedAlignment, RefViewStrategy};
pub use io::{Da3Input, Da3Options, Da3Output, Stages};
pub use model::Da3;
pub use params::FileSource;
pub use plan::{Da3Plan, PassShape};
