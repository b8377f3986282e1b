//! `config.json` (serde, with the official defaults) and the resolved model configuration.

use std::path::Path;

use serde::{Deserialize, Serialize};

use tc3r_weights::WeightsError;

use super::error::{CheckpointError, Result};

/// The official inference timestep: 1000 * sigma of the last training step (shift 5),
/// rounded to bfloat16.
pub const OFFICIAL_TIMESTEP: f64 = 4.96875;
/// The 16 per-channel Wan VAE latent means.
pub const WAN_LATENTS_MEAN: [f32; 16] = [
    -0.7571, -0.7089, -0.9113, 0.1075, -0.1745, 0.9653, -0.1517, 1.5508, 0.4134, -0.0715, 0.5517, -0.3632, -0.1922,
    -0.9497, 0.2503, -0.2921,
];
/// The 16 per-channel Wan VAE latent standard deviations.
pub const WAN_LATENTS_STD: [f32; 16] = [
    2.8184, 1.4541, 2.3275, 2.6558, 1.2196, 1.7708, 2.6052, 2.0743, 3.2687, 2.1526, 2.8652, 1.5579, 1.6382, 1.1253,
    2.8251, 1.9160,
];
/// Default LoRA target modules (per block; q/k/v/o of both attentions, both FFN linears).
pub const DEFAULT_LORA_TARGETS: [&str; 6] = ["q", "k", "v", "o", "ffn.0", "ffn.2"];

/// `dit` section of config.json. Absent fields are inferred from tensor shapes.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct DitConfigFile {
    pub dim: Option<usize>,
    pub num_heads: Option<usize>,
    pub ffn_dim: Option<usize>,
    pub num_layers: Option<usize>,
    pub text_dim: Option<usize>,
    pub freq_dim: Option<usize>,
    /// Input channels. The base Wan DiT has 16; the TrackCraft3R patch embedding 32.
    /// Either value is accepted here; the resolved `in_dim` is the checkpoint's.
    pub in_dim: Option<usize>,
    /// Output channels (base 16, TrackCraft3R head 32); as for `in_dim`.
    pub out_dim: Option<usize>,
    pub patch_size: Option<[usize; 3]>,
    pub eps: Option<f64>,
}

/// `vae` section of config.json (Wan VAE hyper-parameters).
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct VaeConfigFile {
    pub dim: Option<usize>,
    pub z_dim: Option<usize>,
    pub dim_mult: Option<Vec<usize>>,
    pub num_res_blocks: Option<usize>,
    pub temperal_downsample: Option<Vec<bool>>,
}

/// `lora` section of config.json.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct LoraConfigFile {
    pub rank: Option<usize>,
    pub alpha: Option<f64>,
    pub targets: Option<Vec<String>>,
}

/// The model part of config.json as written next to the golden cases (and by the runtime):
/// network sizes, LoRA and the timestep, each with the official default when absent. The
/// file's tracking settings (resolution, resize mode, depth clipping, long-video runs) are
/// read by `tc3r-track`'s `Settings` from the same file; serde skips them here.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct Config {
    pub dit: DitConfigFile,
    pub vae: VaeConfigFile,
    pub lora: Option<LoraConfigFile>,
    pub timestep: f64,
}

impl Default for Config {
    fn default() -> Self {
        Config {
            dit: DitConfigFile::default(),
            vae: VaeConfigFile::default(),
            lora: None,
            timestep: OFFICIAL_TIMESTEP,
        }
    }
}

impl Config {
    pub fn from_json_str(text: &str, origin: &Path) -> Result<Config> {
        serde_json::from_str(text).map_err(|e| CheckpointError::Config {
            path: origin.to_path_buf(),
            reason: e.to_string(),
        })
    }

    pub fn from_file(path: impl AsRef<Path>) -> Result<Config> {
        let path = path.as_ref();
        let text = std::fs::read_to_string(path).map_err(|source| WeightsError::Io {
            path: path.to_path_buf(),
            source,
        })?;
        Self::from_json_str(&text, path)
    }
}

/// Resolved DiT sizes.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct DitConfig {
    pub dim: usize,
    pub num_heads: usize,
    pub head_dim: usize,
    pub ffn_dim: usize,
    pub num_layers: usize,
    pub text_dim: usize,
    pub freq_dim: usize,
    /// Channels of the patch embedding actually used (the checkpoint's: 32).
    pub in_dim: usize,
    /// Channels of the head actually used (the checkpoint's: 32).
    pub out_dim: usize,
    /// The base model's patch embedding channels (16), replaced by the checkpoint.
    pub base_in_dim: usize,
    /// The base model's head channels (16), replaced by the checkpoint.
    pub base_out_dim: usize,
    pub patch_size: [usize; 3],
    pub eps: f64,
}

/// Resolved Wan VAE sizes (the same for all three VAEs) and latent constants.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct VaeConfig {
    pub dim: usize,
    pub z_dim: usize,
    pub dim_mult: Vec<usize>,
    pub num_res_blocks: usize,
    pub temperal_downsample: Vec<bool>,
    pub latents_mean: Vec<f32>,
    pub latents_std: Vec<f32>,
}

impl Default for DitConfig {
    /// The released model: dim 1536, 12 heads, ffn 8960, 30 layers, text 4096, freq 256,
    /// 32 input and output channels (16 in the base model).
    fn default() -> Self {
        DitConfig {
            dim: 1536,
            num_heads: 12,
            head_dim: 128,
            ffn_dim: 8960,
            num_layers: 30,
            text_dim: 4096,
            freq_dim: 256,
            in_dim: 32,
            out_dim: 32,
            base_in_dim: 16,
            base_out_dim: 16,
            patch_size: [1, 2, 2],
            eps: 1e-6,
        }
    }
}

impl Default for VaeConfig {
    /// The released Wan VAE: dim 96, z_dim 16, dim_mult [1, 2, 4, 4], 2 residual blocks.
    fn default() -> Self {
        VaeConfig {
            dim: 96,
            z_dim: 16,
            dim_mult: vec![1, 2, 4, 4],
            num_res_blocks: 2,
            temperal_downsample: vec![false, true, true],
            latents_mean: WAN_LATENTS_MEAN.to_vec(),
            latents_std: WAN_LATENTS_STD.to_vec(),
        }
    }
}

impl VaeConfig {
    /// Spatial down-sampling factor (8 for the released layout).
    pub fn factor(&self) -> usize {
        1 << self.dim_mult.len().saturating_sub(1)
    }
}

/// Resolved LoRA settings: `W' = W + scale * B @ A`, scale = alpha / rank.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct LoraConfig {
    pub rank: usize,
    pub alpha: f64,
    pub scale: f32,
    pub targets: Vec<String>,
}

/// Everything the runtime needs to know about the model, from config.json and shapes.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ModelConfig {
    pub dit: DitConfig,
    pub vae: VaeConfig,
    /// `None` when the checkpoint carries no LoRA (and the config asks for none).
    pub lora: Option<LoraConfig>,
    /// The diffusion timestep the DiT is evaluated at (folded into its time embedding).
    pub timestep: f64,
}
