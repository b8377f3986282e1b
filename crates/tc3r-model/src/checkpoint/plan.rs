//! Planning: which tensor comes from where, validated against the model's expected shapes,
//! without touching weight bytes.

use std::collections::{BTreeMap, BTreeSet};
use std::fmt;

use serde::Serialize;

use tc3r_weights::{fmt_shape, DType, Index, TensorInfo};

use super::config::{
    Config, DitConfig, LoraConfig, ModelConfig, VaeConfig, DEFAULT_LORA_TARGETS, WAN_LATENTS_MEAN, WAN_LATENTS_STD,
};
pub use super::error::PlanIssue;
use super::error::{CheckpointError, Result};
use super::keys::{
    canonical_dit_key, canonical_dit_module, diffusers_to_wan, parse_lora_key, LoraHalf, VaeRole, DIT_PREFIX,
};
use super::vae_layout::{vae_expected, VaeTensorKind};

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

/// The expected DiT tensors (canonical Wan keys) and their shapes (`25 * num_layers + 15`
/// entries: the caller bounds `num_layers`; products saturate, so an absurd config
/// yields shapes that no file matches instead of overflowing).
pub fn dit_expected(c: &DitConfig) -> BTreeMap<String, Vec<usize>> {
    let d = c.dim;
    let f = c.ffn_dim;
    let [pt, ph, pw] = c.patch_size;
    let head = c.out_dim.saturating_mul(pt).saturating_mul(ph).saturating_mul(pw);
    let mut m = BTreeMap::new();
    let mut put = |k: String, s: Vec<usize>| {
        m.insert(k, s);
    };
    put("patch_embedding.weight".into(), vec![d, c.in_dim, pt, ph, pw]);
    put("patch_embedding.bias".into(), vec![d]);
    put("text_embedding.0.weight".into(), vec![d, c.text_dim]);
    put("text_embedding.0.bias".into(), vec![d]);
    put("text_embedding.2.weight".into(), vec![d, d]);
    put("text_embedding.2.bias".into(), vec![d]);
    put("time_embedding.0.weight".into(), vec![d, c.freq_dim]);
    put("time_embedding.0.bias".into(), vec![d]);
    put("time_embedding.2.weight".into(), vec![d, d]);
    put("time_embedding.2.bias".into(), vec![d]);
    put("time_projection.1.weight".into(), vec![d.saturating_mul(6), d]);
    put("time_projection.1.bias".into(), vec![d.saturating_mul(6)]);
    put("head.head.weight".into(), vec![head, d]);
    put("head.head.bias".into(), vec![head]);
    put("head.modulation".into(), vec![1, 2, d]);
    for i in 0..c.num_layers {
        let p = format!("blocks.{i}.");
        for a in ["self_attn", "cross_attn"] {
            for l in ["q", "k", "v", "o"] {
                put(format!("{p}{a}.{l}.weight"), vec![d, d]);
                put(format!("{p}{a}.{l}.bias"), vec![d]);
            }
            put(format!("{p}{a}.norm_q.weight"), vec![d]);
            put(format!("{p}{a}.norm_k.weight"), vec![d]);
        }
        put(format!("{p}norm3.weight"), vec![d]);
        put(format!("{p}norm3.bias"), vec![d]);
        put(format!("{p}ffn.0.weight"), vec![f, d]);
        put(format!("{p}ffn.0.bias"), vec![f]);
        put(format!("{p}ffn.2.weight"), vec![d, f]);
        put(format!("{p}ffn.2.bias"), vec![d]);
        put(format!("{p}modulation"), vec![1, 6, d]);
    }
    m
}

/// DiT tensors that the TrackCraft3R checkpoint must provide (they replace the base ones).
pub const CKPT_DIT_REQUIRED: [&str; 5] = [
    "patch_embedding.weight",
    "patch_embedding.bias",
    "head.head.weight",
    "head.head.bias",
    "head.modulation",
];

/// Module paths (without `.weight`) of LoRA targets in block `i`.
fn lora_modules(i: usize, targets: &[String]) -> Vec<String> {
    let mut out = Vec::new();
    for t in targets {
        match t.as_str() {
            "q" | "k" | "v" | "o" => {
                out.push(format!("blocks.{i}.self_attn.{t}"));
                out.push(format!("blocks.{i}.cross_attn.{t}"));
            }
            other => out.push(format!("blocks.{i}.{other}")),
        }
    }
    out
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

/// Base DiT: canonicalise its keys (diffusers names become Wan names) and tell which
/// layout it was in.
fn canonicalise_base(p: &mut Planner, base: &Index) -> (BTreeMap<String, Entry>, DitLayout) {
    let mut n_diffusers = 0usize;
    let mut base_dit: BTreeMap<String, Entry> = BTreeMap::new();
    for (k, info) in &base.tensors {
        let canon = match diffusers_to_wan(k) {
            Some(c) => {
                n_diffusers += 1;
                c
            }
            None => k.clone(),
        };
        if let Some(prev) = base_dit.get(&canon) {
            p.issues.push(PlanIssue::Duplicate {
                file: p.bname.clone(),
                key: k.clone(),
                other: prev.src_key.clone(),
                canonical: canon,
            });
            continue;
        }
        base_dit.insert(
            canon,
            Entry {
                src_key: k.clone(),
                info: info.clone(),
            },
        );
    }
    let dit_layout = if n_diffusers * 2 > base.len() {
        DitLayout::Diffusers
    } else {
        DitLayout::Wan
    };
    (base_dit, dit_layout)
}

/// Checkpoint: split into DiT overrides, LoRA pairs and VAEs; unknown `pipe.*` keys are
/// reported.
fn split_checkpoint(p: &mut Planner, ckpt: &Index) -> CheckpointParts {
    let mut ck_dit: BTreeMap<String, Entry> = BTreeMap::new();
    let mut ck_lora: BTreeMap<String, LoraPair> = BTreeMap::new();
    let mut ck_vae: BTreeMap<VaeRole, BTreeMap<String, Entry>> = BTreeMap::new();
    let mut prefixed = false;
    for (k, info) in &ckpt.tensors {
        let mut role_hit = None;
        for role in VaeRole::ALL {
            if let Some(rest) = k.strip_prefix(role.prefix()) {
                role_hit = Some((role, rest));
            }
        }
        if let Some((role, rest)) = role_hit {
            match rest.strip_prefix("model.") {
                Some(canon) => {
                    ck_vae.entry(role).or_default().insert(
                        canon.to_string(),
                        Entry {
                            src_key: k.clone(),
                            info: info.clone(),
                        },
                    );
                }
                None => p.issues.push(PlanIssue::Unexpected {
                    file: p.cname.clone(),
                    key: k.clone(),
                    found: info.shape.clone(),
                }),
            }
            continue;
        }
        let dit_key = if let Some(r) = k.strip_prefix(DIT_PREFIX) {
            prefixed = true;
            r
        } else if k.starts_with("pipe.") {
            p.issues.push(PlanIssue::Unexpected {
                file: p.cname.clone(),
                key: k.clone(),
                found: info.shape.clone(),
            });
            continue;
        } else {
            k.as_str()
        };
        let entry = Entry {
            src_key: k.clone(),
            info: info.clone(),
        };
        if let Some((module, half)) = parse_lora_key(dit_key) {
            let canon = canonical_dit_module(module);
            let pair = ck_lora.entry(canon.clone()).or_default();
            let slot = match half {
                LoraHalf::A => &mut pair.a,
                LoraHalf::B => &mut pair.b,
            };
            if let Some(prev) = slot {
                p.issues.push(PlanIssue::Duplicate {
                    file: p.cname.clone(),
                    key: k.clone(),
                    other: prev.src_key.clone(),
                    canonical: canon,
                });
            } else {
                *slot = Some(entry);
            }
        } else {
            let canon = canonical_dit_key(dit_key);
            if let Some(prev) = ck_dit.get(&canon) {
                p.issues.push(PlanIssue::Duplicate {
                    file: p.cname.clone(),
                    key: k.clone(),
                    other: prev.src_key.clone(),
                    canonical: canon,
                });
                continue;
            }
            ck_dit.insert(canon, entry);
        }
    }
    let ck_prefix = if prefixed { DIT_PREFIX } else { "" };
    CheckpointParts {
        dit: ck_dit,
        lora: ck_lora,
        vae: ck_vae,
        dit_prefix: ck_prefix,
    }
}

/// Resolve the configuration: config.json values first, the rest inferred from the
/// shapes. `None` when the sizes are too absurd to go on (the issues say why).
fn resolve_config(
    p: &mut Planner,
    cfg: &Config,
    base: &Index,
    ckpt: &Index,
    base_dit: &BTreeMap<String, Entry>,
    ck: &CheckpointParts,
) -> Option<(DitConfig, VaeConfig, Option<LoraConfig>)> {
    let dit_cfg = resolve_dit_config(p, cfg, base, ckpt, base_dit, &ck.dit)?;
    let vae_cfg = resolve_vae_config(p, cfg, ckpt, &ck.vae)?;
    let lora_cfg = resolve_lora_config(p, cfg, &ck.lora);
    Some((dit_cfg, vae_cfg, lora_cfg))
}

/// DiT sizes. `None` when the layer count exceeds what the two files could hold.
fn resolve_dit_config(
    p: &mut Planner,
    cfg: &Config,
    base: &Index,
    ckpt: &Index,
    base_dit: &BTreeMap<String, Entry>,
    ck_dit: &BTreeMap<String, Entry>,
) -> Option<DitConfig> {
    let shape_base = |k: &str| base_dit.get(k).map(|e| e.info.shape.clone());
    let shape_any = |k: &str| ck_dit.get(k).or_else(|| base_dit.get(k)).map(|e| e.info.shape.clone());
    let dc = &cfg.dit;
    let dim = need(
        &mut p.issues,
        "dit.dim",
        dc.dim,
        shape_any("patch_embedding.weight")
            .or_else(|| shape_any("text_embedding.0.weight"))
            .and_then(|s| s.first().copied()),
    );
    let ffn_dim = need(
        &mut p.issues,
        "dit.ffn_dim",
        dc.ffn_dim,
        shape_base("blocks.0.ffn.0.weight").and_then(|s| s.first().copied()),
    );
    let inferred_layers = base_dit
        .keys()
        .filter_map(|k| k.strip_prefix("blocks.")?.split('.').next()?.parse::<usize>().ok())
        .max()
        .map(|m| m + 1);
    let num_layers = need(&mut p.issues, "dit.num_layers", dc.num_layers, inferred_layers);
    // Every layer needs tensors from the inputs, so more layers than tensors cannot
    // validate; refusing here bounds the expected-tensor map (a key `blocks.100000000000.x`
    // or `num_layers: 1e12` must not drive an allocation loop).
    let n_inputs = base.len().saturating_add(ckpt.len());
    if num_layers > n_inputs {
        p.issues.push(PlanIssue::Config {
            field: "dit.num_layers".into(),
            reason: format!("{num_layers} layers, but the two files hold only {n_inputs} tensors in all"),
        });
        return None;
    }
    let text_dim = need(
        &mut p.issues,
        "dit.text_dim",
        dc.text_dim,
        shape_base("text_embedding.0.weight").and_then(|s| s.get(1).copied()),
    );
    let freq_dim = need(
        &mut p.issues,
        "dit.freq_dim",
        dc.freq_dim,
        shape_base("time_embedding.0.weight").and_then(|s| s.get(1).copied()),
    );
    let patch_size = dc.patch_size.unwrap_or_else(|| {
        shape_any("patch_embedding.weight")
            .filter(|s| s.len() == 5)
            .map(|s| [s[2], s[3], s[4]])
            .unwrap_or([1, 2, 2])
    });
    let pvol = match patch_size.iter().try_fold(1usize, |a, &p| a.checked_mul(p)) {
        Some(v) => v.max(1),
        None => {
            p.issues.push(PlanIssue::Config {
                field: "dit.patch_size".into(),
                reason: format!("{patch_size:?}: the patch volume overflows"),
            });
            1
        }
    };
    let base_in = shape_base("patch_embedding.weight").and_then(|s| s.get(1).copied());
    let ck_in = ck_dit
        .get("patch_embedding.weight")
        .and_then(|e| e.info.shape.get(1).copied());
    let base_out = shape_base("head.head.weight").and_then(|s| s.first().map(|o| o / pvol));
    let ck_out = ck_dit
        .get("head.head.weight")
        .and_then(|e| e.info.shape.first().map(|o| o / pvol));
    let in_dim = need(&mut p.issues, "dit.in_dim", ck_in.or(dc.in_dim), base_in);
    let out_dim = need(&mut p.issues, "dit.out_dim", ck_out.or(dc.out_dim), base_out);
    for (field, given, cands) in [
        ("dit.in_dim", dc.in_dim, [base_in, ck_in]),
        ("dit.out_dim", dc.out_dim, [base_out, ck_out]),
    ] {
        if let Some(g) = given {
            let known: Vec<usize> = cands.iter().flatten().copied().collect();
            if !known.is_empty() && !known.contains(&g) {
                p.issues.push(PlanIssue::Config {
                    field: field.into(),
                    reason: format!("config says {g}, the tensors say {known:?} (base, checkpoint)"),
                });
            }
        }
    }
    let num_heads = match dc.num_heads {
        Some(h) => h,
        None if dim > 0 && dim.is_multiple_of(128) => dim / 128,
        None => {
            p.issues.push(PlanIssue::Config {
                field: "dit.num_heads".into(),
                reason: format!(
                    "not given, and dim {dim} is not a multiple of the head dim 128; set it in config.json"
                ),
            });
            1
        }
    };
    if num_heads == 0 || !dim.is_multiple_of(num_heads) {
        p.issues.push(PlanIssue::Config {
            field: "dit.num_heads".into(),
            reason: format!("{num_heads} heads do not divide dim {dim}"),
        });
    }
    let dit_cfg = DitConfig {
        dim,
        num_heads,
        head_dim: dim.checked_div(num_heads).unwrap_or(0),
        ffn_dim,
        num_layers,
        text_dim,
        freq_dim,
        in_dim,
        out_dim,
        base_in_dim: base_in.unwrap_or(in_dim),
        base_out_dim: base_out.unwrap_or(out_dim),
        patch_size,
        eps: dc.eps.unwrap_or(1e-6),
    };
    Some(dit_cfg)
}

/// VAE sizes. `None` when the residual blocks exceed what the checkpoint could hold.
fn resolve_vae_config(
    p: &mut Planner,
    cfg: &Config,
    ckpt: &Index,
    ck_vae: &BTreeMap<VaeRole, BTreeMap<String, Entry>>,
) -> Option<VaeConfig> {
    // VAE config (shared by the three VAEs); inferred from the first VAE present.
    let vc = &cfg.vae;
    let first_vae = VaeRole::ALL.iter().find_map(|r| ck_vae.get(r));
    let vshape = |k: &str| first_vae.and_then(|m| m.get(k)).map(|e| e.info.shape.clone());
    let vdim = vc
        .dim
        .or_else(|| vshape("encoder.conv1.weight").and_then(|s| s.first().copied()))
        .or_else(|| vshape("decoder.head.2.weight").and_then(|s| s.get(1).copied()));
    let vdim = need(&mut p.issues, "vae.dim", vdim, None);
    let z_dim = vc
        .z_dim
        .or_else(|| vshape("conv2.weight").and_then(|s| s.first().copied()))
        .unwrap_or(16);
    let vae_cfg = VaeConfig {
        dim: vdim,
        z_dim,
        dim_mult: vc.dim_mult.clone().unwrap_or_else(|| vec![1, 2, 4, 4]),
        num_res_blocks: vc.num_res_blocks.unwrap_or(2),
        temperal_downsample: vc
            .temperal_downsample
            .clone()
            .unwrap_or_else(|| vec![false, true, true]),
        latents_mean: WAN_LATENTS_MEAN.to_vec(),
        latents_std: WAN_LATENTS_STD.to_vec(),
    };
    // Each level holds `num_res_blocks` (+1 in the decoder) residual blocks of required
    // tensors: more than the checkpoint's tensor count cannot validate, and would drive
    // the expected-tensor loop of `vae_expected`.
    let vae_blocks = vae_cfg
        .dim_mult
        .len()
        .saturating_mul(vae_cfg.num_res_blocks.saturating_add(1));
    if vae_blocks > ckpt.len() {
        p.issues.push(PlanIssue::Config {
            field: "vae.num_res_blocks".into(),
            reason: format!(
                "{} levels of {} residual blocks, but the checkpoint holds only {} tensors",
                vae_cfg.dim_mult.len(),
                vae_cfg.num_res_blocks,
                ckpt.len()
            ),
        });
        return None;
    }
    if vae_cfg.z_dim != 16 {
        p.issues.push(PlanIssue::Config {
            field: "vae.z_dim".into(),
            reason: format!(
                "{} latent channels; the Wan latent constants exist for 16 only",
                vae_cfg.z_dim
            ),
        });
    }
    if vae_cfg.dim_mult.is_empty() || vae_cfg.temperal_downsample.len() + 1 != vae_cfg.dim_mult.len() {
        p.issues.push(PlanIssue::Config {
            field: "vae.temperal_downsample".into(),
            reason: format!(
                "{} entries for {} levels (dim_mult {:?})",
                vae_cfg.temperal_downsample.len(),
                vae_cfg.dim_mult.len(),
                vae_cfg.dim_mult
            ),
        });
    }
    Some(vae_cfg)
}

/// LoRA settings; `None` when neither the config nor the checkpoint has a LoRA.
fn resolve_lora_config(p: &mut Planner, cfg: &Config, ck_lora: &BTreeMap<String, LoraPair>) -> Option<LoraConfig> {
    // LoRA config
    let first_a_rank = ck_lora
        .values()
        .find_map(|p| p.a.as_ref().and_then(|e| e.info.shape.first().copied()));
    let lora_cfg = match (cfg.lora.as_ref(), first_a_rank) {
        (None, None) => None,
        (lc, rank_found) => {
            let rank = lc.and_then(|l| l.rank).or(rank_found).or_else(|| {
                ck_lora
                    .values()
                    .find_map(|p| p.b.as_ref().and_then(|e| e.info.shape.get(1).copied()))
            });
            let rank = need(&mut p.issues, "lora.rank", rank, None);
            let alpha = lc.and_then(|l| l.alpha).unwrap_or(rank as f64);
            let targets = lc
                .and_then(|l| l.targets.clone())
                .unwrap_or_else(|| DEFAULT_LORA_TARGETS.iter().map(|s| s.to_string()).collect());
            Some(LoraConfig {
                rank,
                alpha,
                scale: if rank > 0 { (alpha / rank as f64) as f32 } else { 0.0 },
                targets,
            })
        }
    };
    lora_cfg
}

/// DiT tensors: each expected key from the checkpoint (which must provide the patch
/// embedding and the head) or else the base. Returns the expected shapes and the plan.
fn plan_dit(
    p: &mut Planner,
    dit_cfg: &DitConfig,
    base_dit: &BTreeMap<String, Entry>,
    ck: &CheckpointParts,
) -> (BTreeMap<String, Vec<usize>>, BTreeMap<String, DitTensorPlan>) {
    let (ck_dit, ck_prefix) = (&ck.dit, ck.dit_prefix);
    let expected = dit_expected(dit_cfg);
    let mut dit: BTreeMap<String, DitTensorPlan> = BTreeMap::new();
    for (key, shape) in &expected {
        let required_in_ckpt = CKPT_DIT_REQUIRED.contains(&key.as_str());
        let (file, fname, entry) = if let Some(e) = ck_dit.get(key) {
            if let Some(b) = base_dit.get(key) {
                p.ignored.push(IgnoredTensor {
                    file: FileRole::Base,
                    key: b.src_key.clone(),
                    shape: b.info.shape.clone(),
                    reason: "replaced by the checkpoint's tensor".into(),
                });
            }
            (FileRole::Checkpoint, &p.cname, e)
        } else if required_in_ckpt {
            p.issues.push(PlanIssue::Missing {
                file: p.cname.clone(),
                key: format!("{ck_prefix}{key}"),
                expected: shape.clone(),
            });
            continue;
        } else if let Some(e) = base_dit.get(key) {
            (FileRole::Base, &p.bname, e)
        } else {
            p.issues.push(PlanIssue::Missing {
                file: p.bname.clone(),
                key: key.clone(),
                expected: shape.clone(),
            });
            continue;
        };
        check(&mut p.issues, fname, entry, shape);
        dit.insert(
            key.clone(),
            DitTensorPlan {
                source: SourceRef {
                    file,
                    key: entry.src_key.clone(),
                    dtype: entry.info.dtype,
                    shape: entry.info.shape.clone(),
                },
                lora: None,
            },
        );
    }
    for (k, e) in base_dit {
        if !expected.contains_key(k) {
            p.issues.push(PlanIssue::Unexpected {
                file: p.bname.clone(),
                key: e.src_key.clone(),
                found: e.info.shape.clone(),
            });
        }
    }
    for (k, e) in ck_dit {
        if !expected.contains_key(k) {
            p.issues.push(PlanIssue::Unexpected {
                file: p.cname.clone(),
                key: e.src_key.clone(),
                found: e.info.shape.clone(),
            });
        }
    }
    (expected, dit)
}

/// LoRA pairs: one for each target module of each block, attached to its weight's plan.
fn plan_lora(
    p: &mut Planner,
    lora_cfg: Option<&LoraConfig>,
    dit_cfg: &DitConfig,
    expected: &BTreeMap<String, Vec<usize>>,
    ck: &CheckpointParts,
    dit: &mut BTreeMap<String, DitTensorPlan>,
) {
    let (ck_lora, ck_prefix) = (&ck.lora, ck.dit_prefix);
    let mut wanted_modules: BTreeSet<String> = BTreeSet::new();
    if let Some(lc) = &lora_cfg {
        for i in 0..dit_cfg.num_layers {
            for m in lora_modules(i, &lc.targets) {
                let wkey = format!("{m}.weight");
                let Some(wshape) = expected.get(&wkey) else {
                    p.issues.push(PlanIssue::Config {
                        field: "lora.targets".into(),
                        reason: format!("target module `{m}` has no weight `{wkey}` in the DiT"),
                    });
                    continue;
                };
                let &[out, inp] = wshape.as_slice() else {
                    p.issues.push(PlanIssue::Config {
                        field: "lora.targets".into(),
                        reason: format!(
                            "target module `{m}` has a weight of shape {}, not a matrix",
                            fmt_shape(wshape)
                        ),
                    });
                    continue;
                };
                wanted_modules.insert(m.clone());
                let ea = [lc.rank, inp];
                let eb = [out, lc.rank];
                let pair = ck_lora.get(&m);
                let a = pair.and_then(|p| p.a.as_ref());
                let b = pair.and_then(|p| p.b.as_ref());
                for (half, e, exp) in [("lora_A", a, &ea), ("lora_B", b, &eb)] {
                    match e {
                        None => p.issues.push(PlanIssue::Missing {
                            file: p.cname.clone(),
                            key: format!("{ck_prefix}{m}.{half}.default.weight"),
                            expected: exp.to_vec(),
                        }),
                        Some(e) => {
                            check(&mut p.issues, &p.cname, e, exp);
                        }
                    }
                }
                if let (Some(a), Some(b), Some(t)) = (a, b, dit.get_mut(&wkey)) {
                    let sref = |e: &Entry| SourceRef {
                        file: FileRole::Checkpoint,
                        key: e.src_key.clone(),
                        dtype: e.info.dtype,
                        shape: e.info.shape.clone(),
                    };
                    t.lora = Some(LoraPlan {
                        a: sref(a),
                        b: sref(b),
                        rank: lc.rank,
                        scale: lc.scale,
                    });
                }
            }
        }
    }
    for (m, pair) in ck_lora {
        if !wanted_modules.contains(m) {
            for e in [&pair.a, &pair.b].into_iter().flatten() {
                p.issues.push(PlanIssue::Unexpected {
                    file: p.cname.clone(),
                    key: e.src_key.clone(),
                    found: e.info.shape.clone(),
                });
            }
        }
    }
}

/// The three VAEs, each checked against the expected Wan VAE tensors.
fn plan_vaes(p: &mut Planner, vae_cfg: &VaeConfig, ck: &CheckpointParts) -> Vec<VaePlan> {
    let ck_vae = &ck.vae;
    let vexp = vae_expected(vae_cfg);
    let mut vaes = Vec::new();
    let empty = BTreeMap::new();
    for role in VaeRole::ALL {
        let prefix = format!("{}model.", role.prefix());
        let present = ck_vae.get(&role).unwrap_or(&empty);
        let mut tensors = BTreeMap::new();
        for (k, ex) in &vexp {
            match present.get(k) {
                None if ex.optional => {}
                None => p.issues.push(PlanIssue::Missing {
                    file: p.cname.clone(),
                    key: format!("{prefix}{k}"),
                    expected: ex.shape.clone(),
                }),
                Some(e) => {
                    check(&mut p.issues, &p.cname, e, &ex.shape);
                    if ex.kind == VaeTensorKind::Unused {
                        p.ignored.push(IgnoredTensor {
                            file: FileRole::Checkpoint,
                            key: e.src_key.clone(),
                            shape: e.info.shape.clone(),
                            reason: "temporal resampling conv: no effect on a single frame".into(),
                        });
                    }
                    tensors.insert(
                        k.clone(),
                        VaeTensorPlan {
                            source: SourceRef {
                                file: FileRole::Checkpoint,
                                key: e.src_key.clone(),
                                dtype: e.info.dtype,
                                shape: e.info.shape.clone(),
                            },
                            kind: ex.kind,
                        },
                    );
                }
            }
        }
        for (k, e) in present {
            if !vexp.contains_key(k) {
                p.issues.push(PlanIssue::Unexpected {
                    file: p.cname.clone(),
                    key: e.src_key.clone(),
                    found: e.info.shape.clone(),
                });
            }
        }
        vaes.push(VaePlan { role, prefix, tensors });
    }
    vaes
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
