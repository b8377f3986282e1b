//! The TrackCraft3R networks on the backend trait: per-frame Wan VAE, Wan2.1 DiT with dual
//! latents, and the T5 null context; and the checkpoint that feeds them ([`checkpoint`]:
//! key layouts, expected shapes, config.json, the validated load plan).

pub mod checkpoint;
pub mod da3;
pub mod dit;
mod error;
pub mod merge_cache;
pub mod model;
pub mod source;
pub mod t5;
pub mod tally;
pub mod vae;
pub mod weights;

pub use da3::{Da3, Da3Config, Da3Error, Da3Input, Da3Output};
pub use dit::{Activations, Dit, DitConfig, DitTrace, WeightsMode};
pub use error::{ModelError, Result};
pub use merge_cache::{default_cache_dir, CacheOutcome, MergeCache};
pub use model::{Forward, LoadOptions, ModelSources, Trace, TrackModel, WeightPlan};
pub use source::{storable, LoraPair, Upload, VarBuilder, WeightSource};
pub use tally::{RunShape, Tally};
pub use vae::{Decoder, Encoder, Vae, VaeConfig};
pub use weights::{host_tensor, merge_cache_for, read_null_context};
