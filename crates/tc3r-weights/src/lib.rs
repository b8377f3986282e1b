//! Checkpoint files: memory-mapped safetensors, torch .pth zips, key mapping, LoRA plan and config inference.
//!
//! Typical use by the model crate:
//! ```no_run
//! # fn main() -> tc3r_weights::Result<()> {
//! use tc3r_weights::{Config, Weights, VaeRole};
//! let cfg = Config::from_file("config.json")?;
//! let w = Weights::open("diffusion_pytorch_model.safetensors", "model.safetensors", Some(&cfg))?;
//! let c = &w.config().dit;
//! let blk = w.dit().pp("blocks").pp(0);
//! let q = blk.get("self_attn.q.weight", &[c.dim, c.dim])?;     // base weight (borrowed bytes)
//! let lora = blk.lora("self_attn.q")?;                           // Some((A, B, scale)) to merge
//! let k = w.vae(VaeRole::Rgb).get_conv2d("encoder.conv1.weight", &[96, 3, 3, 3])?;
//! # let _ = (q, lora, k); Ok(()) }
//! ```

pub mod config;
pub mod dtype;
pub mod error;
pub mod file;
pub mod keys;
pub mod loader;
pub mod plan;
pub mod pth;
pub mod raw;
pub mod vae_layout;
pub mod zip;

pub use config::{Config, DitConfig, LoraConfig, ModelConfig, VaeConfig};
pub use dtype::DType;
pub use error::{PlanIssue, Result, WeightsError};
pub use file::{write_safetensors, write_safetensors_f32, Index, MemorySource, TensorFile, TensorInfo, TensorSource};
pub use keys::{diffusers_to_wan, VaeRole};
pub use loader::{Lora, VarBuilder, Weights};
pub use plan::{
    dit_expected, plan, DitLayout, DitTensorPlan, FileRole, IgnoredTensor, LoraPlan, ModelPlan, SourceRef, VaePlan,
    VaeTensorPlan, WeightBytes,
};
pub use pth::{PthFile, PTH_ALLOWED_GLOBALS};
pub use raw::{merge_lora_f32, RawTensor};
pub use serde_json;
pub use vae_layout::{vae_expected, VaeTensorKind};
