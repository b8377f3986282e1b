//! The TrackCraft3R checkpoint: what the released files hold and how they map onto the
//! networks. `tc3r-weights` reads the file formats; this module knows the architecture:
//! the key layouts (original Wan, diffusers, the checkpoint's `pipe.*` prefixes), the
//! expected tensor shapes of the DiT and the Wan VAE, the LoRA targets, config.json, and
//! the validated load plan with its loader ([`Weights`], a [`crate::WeightSource`] whose
//! parts are scoped with [`crate::VarBuilder`]).
//!
//! ```no_run
//! # fn main() -> tc3r_model::Result<()> {
//! use tc3r_model::checkpoint::{Config, VaeRole, Weights};
//! let cfg = Config::from_file("config.json")?;
//! let w = Weights::open("diffusion_pytorch_model.safetensors", "model.safetensors", Some(&cfg))?;
//! let c = &w.config().dit;
//! let blk = w.dit().pp("blocks").pp(0);
//! let q = blk.get("self_attn.q.weight", &[c.dim, c.dim])?; // base weight (borrowed bytes)
//! let lora = blk.lora("self_attn.q.weight")?;               // Some(pair) to merge
//! let k = w.vae(VaeRole::Rgb).get_conv2d("encoder.conv1.weight", &[96, 3, 3, 3])?;
//! # let _ = (q, lora, k); Ok(()) }
//! ```

pub mod config;
pub mod error;
pub mod keys;
pub mod loader;
pub mod plan;
pub mod vae_layout;

pub use config::{Config, DitConfig, LoraConfig, ModelConfig, VaeConfig};
pub use error::{CheckpointError, PlanIssue, Result};
pub use keys::{diffusers_to_wan, VaeRole};
pub use loader::{Weights, DIT_SCOPE};
pub use plan::{
    dit_expected, plan, DitLayout, DitTensorPlan, FileRole, IgnoredTensor, LoraPlan, ModelPlan, SourceRef, VaePlan,
    VaeTensorPlan, WeightBytes,
};
pub use vae_layout::{vae_expected, VaeTensorKind};
