//! Checkpoint file formats, knowing nothing of any particular network: memory-mapped
//! safetensors files, torch `.pth` zips (a restricted pickle reader), name -> (dtype, shape)
//! indices (from a file or a JSON manifest), raw tensor bytes with dtype conversion, and the
//! generic LoRA merge `W + scale * B @ A`.
//!
//! ```no_run
//! # fn main() -> tc3r_weights::Result<()> {
//! use tc3r_weights::{TensorFile, TensorSource};
//! let f = TensorFile::open("model.safetensors")?;
//! for (key, info) in &f.index().tensors {
//!     println!("{key}: {} {:?}", info.dtype, info.shape);
//! }
//! let t = f.raw("encoder.conv1.weight")?; // bytes borrowed from the map
//! let v = t.to_f32_vec()?;
//! # let _ = v; Ok(()) }
//! ```
//!
//! What the tensors mean (key layouts, expected shapes, config.json, the load plan) is the
//! model crate's business (`tc3r_model::checkpoint`).

pub mod dtype;
pub mod error;
pub mod file;
pub mod fingerprint;
pub mod pth;
pub mod raw;
pub mod write;
pub mod zip;

pub use dtype::DType;
pub use error::{fmt_shape, Result, WeightsError};
pub use file::{open_tensors, Index, MemorySource, TensorFile, TensorInfo, TensorSource};
pub use fingerprint::{fingerprint, sha256_hex};
pub use pth::{PthFile, PTH_ALLOWED_GLOBALS};
pub use raw::{merge_lora_f32, RawTensor};
pub use write::{
    verify_crc32, write_safetensors, write_safetensors_f32, write_safetensors_streamed, TensorSpec, CRC32_PREFIX,
};
