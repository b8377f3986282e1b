//! Planning: which tensor comes from where, validated against the model's expected shapes,
//! without touching weight bytes. [`plan()`] runs the phases: [`sources`] reads the two
//! files' keys (the base DiT canonicalised, the checkpoint split by part), [`resolve`] settles
//! the configuration (config.json first, the rest from the shapes), [`tensors`] plans the DiT
//! tensors, the LoRA pairs and the three VAEs against what the configuration expects.

mod resolve;
mod sources;
mod tensors;

use resolve::resolve_config;
use sources::{canonicalise_base, split_checkpoint};
pub use tensors::{dit_expected, CKPT_DIT_REQUIRED};
use tensors::{plan_dit, plan_lora, plan_vaes};

use std::collections::BTreeMap;
use std::fmt;

use serde::Serialize;

use tc3r_weights::{DType, Index, TensorInfo};

use super::config::{Config, ModelConfig};
pub use super::error::PlanIssue;
use super::error::{CheckpointError, Result};
use super::keys::VaeRole;
use super::vae_layout::VaeTensorKind;

/// Serialize a dtype as its variant name (`"BF16"`, `"Bool"`), as a derived `Serialize`
/// would; for `#[serde(serialize_with)]` on plan fields.
fn serialize_dtype<S: serde::Serializer>(d: &DType, s: S) -> std::result::Result<S::Ok, S::Error> {
    s.serialize_str(&format!("{d:?}"))
}

/// Which of the two input files a tensor comes from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize)]
pub enum FileRole {
    /// The base Wan2.1 DiT (`diffusion_pytorch_model.safetensors`).
    Base,
    /// The TrackCraft3R checkpoint (`model.safetensors`).
    Checkpoint,
}

impl fmt::Display for FileRole {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            FileRole::Base => "base DiT",
            FileRole::Checkpoint => "checkpoint",
        })
    }
}

/// Where one tensor is read from.
#[derive(Debug, Clone, PartialEq, Eq, Serialize)]
pub struct SourceRef {
    pub file: FileRole,
    /// The key as stored in that file.
    pub key: String,
    #[serde(serialize_with = "serialize_dtype")]
    pub dtype: DType,
    pub shape: Vec<usize>,
}

impl SourceRef {
    /// Element count (saturating: a shape from a manifest may claim anything).
    pub fn numel(&self) -> usize {
        self.shape.iter().fold(1usize, |a, &d| a.saturating_mul(d))
    }
}

/// A LoRA pair merged into a weight: `W' = W + scale * B @ A`.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct LoraPlan {
    /// `[rank, in]`
    pub a: SourceRef,
    /// `[out, rank]`
    pub b: SourceRef,
    pub rank: usize,
    pub scale: f32,
}

/// One DiT tensor the model needs, under its canonical (original Wan) key.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct DitTensorPlan {
    pub source: SourceRef,
    pub lora: Option<LoraPlan>,
}

/// One VAE tensor, canonical key without the `<prefix>model.` prefix.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct VaeTensorPlan {
    pub source: SourceRef,
    pub kind: VaeTensorKind,
}

/// The tensors of one of the three VAEs.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct VaePlan {
    pub role: VaeRole,
    /// Source-key prefix, e.g. `pipe.vae.model.`.
    pub prefix: String,
    pub tensors: BTreeMap<String, VaeTensorPlan>,
}

/// A tensor present in an input file that the model deliberately does not use.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct IgnoredTensor {
    pub file: FileRole,
    pub key: String,
    pub shape: Vec<usize>,
    pub reason: String,
}

/// Key layout the base DiT was found in.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
pub enum DitLayout {
    /// `blocks.N.self_attn.q.weight`, ...
    Wan,
    /// `blocks.N.attn1.to_q.weight`, `condition_embedder.*`, ...
    Diffusers,
}

/// Predicted GPU memory for the weights, in bytes.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize)]
pub struct WeightBytes {
    /// DiT weights after LoRA merging (A/B not kept).
    pub dit: u64,
    /// The three VAEs (causal 3-D kernels reduced to their last temporal slice,
    /// unused `time_conv` tensors not uploaded).
    pub vae: u64,
    pub total: u64,
}

/// The complete, validated plan.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ModelPlan {
    pub config: ModelConfig,
    pub dit_layout: DitLayout,
    /// Prefix of the checkpoint's DiT keys (`pipe.dit.` or empty).
    pub ckpt_dit_prefix: String,
    /// Canonical Wan key -> source (and LoRA pair).
    pub dit: BTreeMap<String, DitTensorPlan>,
    /// In the order [`VaeRole::ALL`].
    pub vaes: Vec<VaePlan>,
    /// Tensors in the inputs that are intentionally unused, each with the reason.
    pub ignored: Vec<IgnoredTensor>,
}

impl ModelPlan {
    /// The element type the DiT's matrices keep on the device: the checkpoint's f16/bf16
    /// when it stores any, else f32 (the memory planner counts every matrix in it).
    pub fn dit_storage_dtype(&self) -> DType {
        self.dit
            .values()
            .map(|t| t.source.dtype)
            .find(|d| matches!(d, DType::F16 | DType::BF16))
            .unwrap_or(DType::F32)
    }

    pub fn vae(&self, role: VaeRole) -> &VaePlan {
        // `vaes` always holds the three roles in order.
        &self.vaes[VaeRole::ALL.iter().position(|r| *r == role).unwrap_or(0)]
    }

    /// Number of DiT tensors with a LoRA pair merged into them.
    pub fn lora_count(&self) -> usize {
        self.dit.values().filter(|t| t.lora.is_some()).count()
    }

    /// Predicted GPU memory for the weights when stored as `dtype_on_gpu`
    /// (F32, F16 or BF16 storage; every tensor uses that element size).
    pub fn weight_bytes(&self, dtype_on_gpu: DType) -> WeightBytes {
        let es = dtype_on_gpu.size() as u64;
        let dit: u64 = self
            .dit
            .values()
            .map(|t| (t.source.numel() as u64).saturating_mul(es))
            .fold(0, u64::saturating_add);
        let mut vae = 0u64;
        for v in &self.vaes {
            for t in v.tensors.values() {
                let n = t.source.numel() as u64;
                vae = vae.saturating_add(match t.kind {
                    VaeTensorKind::Unused => 0,
                    VaeTensorKind::CausalConv3d => {
                        let kt = t.source.shape.get(2).copied().unwrap_or(1).max(1) as u64;
                        (n / kt).saturating_mul(es)
                    }
                    _ => n.saturating_mul(es),
                });
            }
        }
        WeightBytes {
            dit,
            vae,
            total: dit.saturating_add(vae),
        }
    }

    /// Bytes of the LoRA A/B tensors as stored (read once for merging, not kept).
    pub fn lora_source_bytes(&self) -> u64 {
        self.dit
            .values()
            .filter_map(|t| t.lora.as_ref())
            .map(|l| (l.a.numel().saturating_add(l.b.numel()) as u64).saturating_mul(l.a.dtype.size() as u64))
            .fold(0, u64::saturating_add)
    }
}

struct Entry {
    src_key: String,
    info: TensorInfo,
}

#[derive(Default)]
struct LoraPair {
    a: Option<Entry>,
    b: Option<Entry>,
}

/// The checkpoint's tensors, sorted by what they are for.
struct CheckpointParts {
    /// DiT tensors that replace or add to the base's, by canonical Wan key.
    dit: BTreeMap<String, Entry>,
    /// LoRA pairs, by canonical module path.
    lora: BTreeMap<String, LoraPair>,
    /// Each VAE's tensors, keyed without `<prefix>model.`.
    vae: BTreeMap<VaeRole, BTreeMap<String, Entry>>,
    /// [`DIT_PREFIX`] when the checkpoint's DiT keys carry it, else empty.
    dit_prefix: &'static str,
}

/// The two files' names, and what the phases of [`plan()`] collect: every problem found,
/// and the tensors deliberately left unused.
struct Planner {
    bname: String,
    cname: String,
    issues: Vec<PlanIssue>,
    ignored: Vec<IgnoredTensor>,
}

/// Build and validate the plan from the two indices (no weight bytes are read).
/// `config` values take precedence; absent ones are inferred from shapes.
///
/// The phases: canonicalise the base DiT's keys, split the checkpoint, resolve the
/// configuration, then plan the DiT tensors, the LoRA pairs and the three VAEs. Problems
/// are collected across all phases and reported together; only sizes that would make the
/// expected-tensor maps absurdly large stop early.
pub fn plan(base: &Index, ckpt: &Index, config: Option<&Config>) -> Result<ModelPlan> {
    let default_cfg = Config::default();
    let cfg = config.unwrap_or(&default_cfg);
    let mut p = Planner {
        bname: base.origin.clone(),
        cname: ckpt.origin.clone(),
        issues: Vec::new(),
        ignored: Vec::new(),
    };

    let (base_dit, dit_layout) = canonicalise_base(&mut p, base);
    let ck = split_checkpoint(&mut p, ckpt);
    let Some((dit_cfg, vae_cfg, lora_cfg)) = resolve_config(&mut p, cfg, base, ckpt, &base_dit, &ck) else {
        return Err(CheckpointError::Plan(p.issues));
    };

    let model_cfg = ModelConfig {
        dit: dit_cfg.clone(),
        vae: vae_cfg.clone(),
        lora: lora_cfg.clone(),
        timestep: cfg.timestep,
    };

    let (expected, mut dit) = plan_dit(&mut p, &dit_cfg, &base_dit, &ck);
    plan_lora(&mut p, lora_cfg.as_ref(), &dit_cfg, &expected, &ck, &mut dit);
    let vaes = plan_vaes(&mut p, &vae_cfg, &ck);

    if !p.issues.is_empty() {
        return Err(CheckpointError::Plan(p.issues));
    }
    Ok(ModelPlan {
        config: model_cfg,
        dit_layout,
        ckpt_dit_prefix: ck.dit_prefix.to_string(),
        dit,
        vaes,
        ignored: p.ignored,
    })
}

/// Check a found tensor against the expected shape and for a float dtype; problems are
/// collected. Returns whether it passed.
fn check(issues: &mut Vec<PlanIssue>, file: &str, e: &Entry, shape: &[usize]) -> bool {
    let mut ok = true;
    if e.info.shape != shape {
        issues.push(PlanIssue::Shape {
            file: file.to_string(),
            key: e.src_key.clone(),
            expected: shape.to_vec(),
            found: e.info.shape.clone(),
        });
        ok = false;
    }
    if !e.info.dtype.is_float() {
        issues.push(PlanIssue::Dtype {
            file: file.to_string(),
            key: e.src_key.clone(),
            dtype: e.info.dtype,
        });
        ok = false;
    }
    ok
}

fn need(issues: &mut Vec<PlanIssue>, field: &str, given: Option<usize>, inferred: Option<usize>) -> usize {
    match given.or(inferred) {
        Some(v) => v,
        None => {
            issues.push(PlanIssue::Config {
                field: field.to_string(),
                reason: "not given and cannot be inferred from the tensors".into(),
            });
            0
        }
    }
}
