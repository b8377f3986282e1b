//! Depth Anything 3 on the backend trait (docs/da3.md): every released network, from its
//! `config.json` + `model.safetensors` as the Hub publishes them.
//!
//! - [`config`]: the preset table and `config.json` (with the explicit `arch` of test models);
//! - [`tensors`]: every tensor of a file of a given architecture, and the check of a file
//!   against it (typed issues naming file and key);
//! - [`host`]: the host-side math (position-grid resample, UV embedding, reference view,
//!   cameras, quantiles, the nested alignment);

pub mod config;
mod error;
pub mod host;
mod io;
pub mod tensors;

pub use config::{Da3Arch, Da3Config, Family};
pub use error::{Da3Error, Result};
pub use host::{Camera, NestedAlignment, RefViewStrategy};
pub use io::{Da3Input, Da3Options, Da3Output, Stages};
