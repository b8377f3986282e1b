//! DA3's `config.json` and the architecture of every released preset.
//!
//! `DepthAnything3.save_pretrained` writes `{"model_name": "<preset>"}` and nothing else, so
//! the runtime knows each preset's numbers ([`preset`], docs/da3.md section 1). Small test
//! models add an explicit `"arch"` object (the schema of the golden manifests' `arch`), which
//! must describe a graph of the preset's family. Either way the architecture is then checked
//! against the tensor shapes of the weight file ([`super::tensors::check_index`]).

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use super::error::{Da3Error, Result};

/// The released presets, as `config.json`'s `model_name` names them.
pub const PRESETS: [&str; 7] = [
    "da3-small",
    "da3-base",
    "da3-large",
    "da3-giant",
    "da3metric-large",
    "da3mono-large",
    "da3nested-giant-large",
];

/// The feed-forward network of a ViT block.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub enum Ffn {
    /// `fc2(GELU(fc1(x)))` with the exact (erf) GELU.
    #[serde(rename = "mlp_gelu")]
    MlpGelu,
    /// `w3(silu(a) * b)`, `[a, b] = chunk(w12(x), 2)`.
    #[serde(rename = "swiglu")]
    SwiGlu,
}

/// The DINOv2 backbone with alternating attention (docs/da3.md section 3). Starts are block
/// indices, `-1` meaning "never", as the package writes them.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct BackboneArch {
    pub embed_dim: usize,
    pub depth: usize,
    pub num_heads: usize,
    pub head_dim: usize,
    pub ffn: Ffn,
    /// Hidden width: `fc1`'s outputs (MLP) or `w3`'s inputs (SwiGLU).
    pub ffn_hidden: usize,
    pub patch_size: usize,
    /// Side of the learned position-embedding grid (37: `pos_embed` has 37 * 37 + 1 rows).
    pub pos_embed_grid: usize,
    pub num_register_tokens: usize,
    pub alt_start: i64,
    pub qknorm_start: i64,
    pub rope_start: i64,
    pub rope_freq: Option<f64>,
    /// The four blocks whose outputs feed the head (increasing).
    pub out_layers: Vec<usize>,
    pub cat_token: bool,
    pub camera_token: bool,
    pub interpolate_offset: f64,
    pub interpolate_antialias: bool,
    pub block_norm_eps: f64,
    pub final_norm_eps: f64,
    pub qk_norm_eps: Option<f64>,
    pub layerscale: bool,
}

fn start(v: i64) -> Option<usize> {
    usize::try_from(v).ok()
}

impl BackboneArch {
    /// First block of the alternating local / global attention (and of the camera tokens).
    pub fn alt_start(&self) -> Option<usize> {
        start(self.alt_start)
    }
    /// First block with QK-norm.
    pub fn qknorm_start(&self) -> Option<usize> {
        start(self.qknorm_start)
    }
    /// First block with 2D RoPE (only when `rope_freq > 0`).
    pub fn rope_start(&self) -> Option<usize> {
        start(self.rope_start).filter(|_| self.rope_freq.is_some_and(|f| f > 0.0))
    }
    /// Whether block `i` attends across all views (`alt_start <= i`, `i` odd).
    pub fn is_global(&self, i: usize) -> bool {
        self.alt_start().is_some_and(|a| i >= a && i % 2 == 1)
    }
    /// Width of an exported layer: `2 D` with `cat_token`, else `D`.
    pub fn out_dim(&self) -> usize {
        if self.cat_token {
            2 * self.embed_dim
        } else {
            self.embed_dim
        }
    }
}

/// Which dense head a branch has.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub enum HeadKind {
    /// Depth + confidence and the ray branch (any-view models).
    #[serde(rename = "dualdpt")]
    DualDpt,
    /// Depth (+ sky): mono and metric models.
    #[serde(rename = "dpt")]
    Dpt,
}

/// The token LayerNorm at the head's input.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub enum HeadNorm {
    #[serde(rename = "layer")]
    Layer,
    #[serde(rename = "identity")]
    Identity,
}

/// A DPT / DualDPT head (docs/da3.md sections 4 and 6).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct HeadArch {
    #[serde(rename = "type")]
    pub kind: HeadKind,
    pub dim_in: usize,
    pub features: usize,
    pub out_channels: Vec<usize>,
    pub patch_size: usize,
    pub pos_embed: bool,
    pub activation: String,
    pub conf_activation: String,
    pub norm: HeadNorm,
    pub head_features_2: usize,
    pub output_dim: usize,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub aux_levels: Option<usize>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub aux_out1_conv_num: Option<usize>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub aux_output_dim: Option<usize>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub use_sky_head: Option<bool>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub sky_activation: Option<String>,
}

impl HeadArch {
    /// Whether the head has the sky output.
    pub fn sky(&self) -> bool {
        self.kind == HeadKind::Dpt && self.use_sky_head == Some(true)
    }
}

/// CameraDec: the camera token -> pose encoding MLP.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct CamDecArch {
    pub dim_in: usize,
}

/// CameraEnc (input poses -> camera tokens). Its weights are in the files; the runtime only
/// checks their shapes (it runs without input poses).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct CamEncArch {
    pub dim_out: usize,
    pub trunk_depth: usize,
    pub num_heads: usize,
    pub dim_in: usize,
}

/// The Gaussian-splatting DPT head of the giant models (shapes checked, never run).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct GsHeadArch {
    pub dim_in: usize,
    pub features: usize,
    pub out_channels: Vec<usize>,
    pub output_dim: usize,
}

/// One `DepthAnything3Net`: backbone, head and the optional camera parts.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct BranchArch {
    pub backbone: BackboneArch,
    pub head: HeadArch,
    pub cam_dec: Option<CamDecArch>,
    pub cam_enc: Option<CamEncArch>,
    pub gs_head: Option<GsHeadArch>,
}

/// The whole network: one branch, or the nested any-view + metric pair.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(tag = "type")]
#[allow(clippy::large_enum_variant)] // a configuration, built once per model
pub enum Da3Arch {
    #[serde(rename = "single")]
    Single(BranchArch),
    #[serde(rename = "nested")]
    Nested { anyview: BranchArch, metric: BranchArch },
}

/// What a preset computes.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Family {
    /// DA3-SMALL / BASE / LARGE / GIANT: depth, confidence and cameras for any number of views.
    AnyView,
    /// DA3MONO-LARGE and DA3METRIC-LARGE: per-view depth and sky.
    Mono,
    /// DA3NESTED-GIANT-LARGE: the any-view giant aligned to the metric branch.
    Nested,
}

/// A resolved DA3 configuration: the preset name and its architecture.
#[derive(Clone, Debug, PartialEq)]
pub struct Da3Config {
    pub model_name: String,
    pub arch: Da3Arch,
}

#[derive(Deserialize)]
struct ConfigFile {
    model_name: Option<String>,
    #[serde(default)]
    arch: Option<Da3Arch>,
}

/// The family of a released preset name.
pub fn family_of(name: &str) -> Option<Family> {
    match name {
        "da3-small" | "da3-base" | "da3-large" | "da3-giant" => Some(Family::AnyView),
        "da3metric-large" | "da3mono-large" => Some(Family::Mono),
        "da3nested-giant-large" => Some(Family::Nested),
        _ => None,
    }
}

fn vit(embed_dim: usize, depth: usize, heads: usize, alt: i64, out_layers: [usize; 4]) -> BackboneArch {
    let swiglu = embed_dim == 1536;
    BackboneArch {
        embed_dim,
        depth,
        num_heads: heads,
        head_dim: embed_dim / heads,
        ffn: if swiglu { Ffn::SwiGlu } else { Ffn::MlpGelu },
        // SwiGLU: (int(4 D * 2 / 3) + 7) // 8 * 8, the package's hidden width
        ffn_hidden: if swiglu {
            (4 * embed_dim * 2 / 3).div_ceil(8) * 8
        } else {
            4 * embed_dim
        },
        patch_size: 14,
        pos_embed_grid: 37,
        num_register_tokens: 0,
        alt_start: alt,
        qknorm_start: alt,
        rope_start: alt,
        rope_freq: (alt != -1).then_some(100.0),
        out_layers: out_layers.to_vec(),
        cat_token: alt != -1,
        camera_token: alt != -1,
        interpolate_offset: 0.1,
        interpolate_antialias: false,
        block_norm_eps: 1e-6,
        final_norm_eps: 1e-5,
        qk_norm_eps: (alt != -1).then_some(1e-5),
        layerscale: true,
    }
}

fn anyview(
    embed_dim: usize,
    depth: usize,
    heads: usize,
    alt: i64,
    out_layers: [usize; 4],
    features: usize,
    oc: [usize; 4],
) -> BranchArch {
    let backbone = vit(embed_dim, depth, heads, alt, out_layers);
    let c = backbone.out_dim();
    BranchArch {
        head: HeadArch {
            kind: HeadKind::DualDpt,
            dim_in: c,
            features,
            out_channels: oc.to_vec(),
            patch_size: 14,
            pos_embed: true,
            activation: "exp".into(),
            conf_activation: "expp1".into(),
            norm: HeadNorm::Layer,
            head_features_2: 32,
            output_dim: 2,
            aux_levels: Some(4),
            aux_out1_conv_num: Some(5),
            aux_output_dim: Some(7),
            use_sky_head: None,
            sky_activation: None,
        },
        cam_dec: Some(CamDecArch { dim_in: c }),
        cam_enc: Some(CamEncArch {
            dim_out: embed_dim,
            trunk_depth: 4,
            num_heads: 16,
            dim_in: 9,
        }),
        gs_head: (embed_dim == 1536).then(|| GsHeadArch {
            dim_in: c,
            features,
            out_channels: oc.to_vec(),
            output_dim: 38,
        }),
        backbone,
    }
}

fn mono_large() -> BranchArch {
    let backbone = vit(1024, 24, 16, -1, [4, 11, 17, 23]);
    BranchArch {
        head: HeadArch {
            kind: HeadKind::Dpt,
            dim_in: 1024,
            features: 256,
            out_channels: vec![256, 512, 1024, 1024],
            patch_size: 14,
            pos_embed: false,
            activation: "exp".into(),
            conf_activation: "expp1".into(),
            norm: HeadNorm::Identity,
            head_features_2: 32,
            output_dim: 1,
            aux_levels: None,
            aux_out1_conv_num: None,
            aux_output_dim: None,
            use_sky_head: Some(true),
            sky_activation: Some("relu".into()),
        },
        cam_dec: None,
        cam_enc: None,
        gs_head: None,
        backbone,
    }
}

/// The architecture of a released preset (docs/da3.md section 1), `None` for other names.
pub fn preset(name: &str) -> Option<Da3Arch> {
    const OC: [usize; 4] = [256, 512, 1024, 1024];
    let giant = || anyview(1536, 40, 24, 13, [19, 27, 33, 39], 256, OC);
    Some(match name {
        "da3-small" => Da3Arch::Single(anyview(384, 12, 6, 4, [5, 7, 9, 11], 64, [48, 96, 192, 384])),
        "da3-base" => Da3Arch::Single(anyview(768, 12, 12, 4, [5, 7, 9, 11], 128, [96, 192, 384, 768])),
        "da3-large" => Da3Arch::Single(anyview(1024, 24, 16, 8, [11, 15, 19, 23], 256, OC)),
        "da3-giant" => Da3Arch::Single(giant()),
        "da3metric-large" | "da3mono-large" => Da3Arch::Single(mono_large()),
        "da3nested-giant-large" => Da3Arch::Nested {
            anyview: giant(),
            metric: mono_large(),
        },
        _ => return None,
    })
}

impl Da3Config {
    /// The configuration of a released preset.
    pub fn from_preset(name: &str) -> Result<Da3Config> {
        Self::resolve(Path::new("<preset>"), name, None)
    }

    /// Read `config.json`: `{"model_name": ...}` as the Hub has it, or with an explicit
    /// `"arch"` (small test models); unknown other keys are ignored.
    pub fn from_file(path: impl AsRef<Path>) -> Result<Da3Config> {
        let path = path.as_ref();
        let text = std::fs::read_to_string(path).map_err(|e| Da3Error::ConfigRead {
            file: path.to_path_buf(),
            detail: e.to_string(),
        })?;
        Self::from_json(&text, path)
    }

    /// [`Da3Config::from_file`] on the text of a file (`path` names it in errors).
    pub fn from_json(text: &str, path: &Path) -> Result<Da3Config> {
        let f: ConfigFile = serde_json::from_str(text).map_err(|e| Da3Error::ConfigRead {
            file: path.to_path_buf(),
            detail: e.to_string(),
        })?;
        let name = f.model_name.ok_or_else(|| Da3Error::Config {
            file: path.to_path_buf(),
            key: "model_name".into(),
            reason: "missing (save_pretrained writes {\"model_name\": \"<preset>\"})".into(),
        })?;
        Self::resolve(path, &name, f.arch)
    }

    fn resolve(path: &Path, name: &str, arch: Option<Da3Arch>) -> Result<Da3Config> {
        let family = family_of(name).ok_or_else(|| Da3Error::UnknownModel {
            file: path.to_path_buf(),
            name: name.to_string(),
        })?;
        let arch = match arch {
            Some(a) => a,
            None => preset(name).expect("every family_of name has a preset"),
        };
        let cfg = Da3Config {
            model_name: name.to_string(),
            arch,
        };
        cfg.validate(path, family)?;
        Ok(cfg)
    }

    /// The family of the preset.
    pub fn family(&self) -> Family {
        family_of(&self.model_name).expect("a resolved config names a preset")
    }

    /// Check that the architecture is of `family` and within what this runtime runs.
    fn validate(&self, path: &Path, family: Family) -> Result<()> {
        let err = |key: &str, reason: String| Da3Error::Config {
            file: path.to_path_buf(),
            key: key.into(),
            reason,
        };
        match (&self.arch, family) {
            (Da3Arch::Single(b), Family::AnyView) => check_branch(b, "arch", Family::AnyView, &err),
            (Da3Arch::Single(b), Family::Mono) => check_branch(b, "arch", Family::Mono, &err),
            (Da3Arch::Nested { anyview, metric }, Family::Nested) => {
                check_branch(anyview, "arch.anyview", Family::AnyView, &err)?;
                check_branch(metric, "arch.metric", Family::Mono, &err)
            }
            (a, f) => Err(err(
                "arch.type",
                format!(
                    "`{}` is a {f:?} preset, but the arch is {}",
                    self.model_name,
                    match a {
                        Da3Arch::Single(_) => "a single network",
                        Da3Arch::Nested { .. } => "a nested pair",
                    }
                ),
            )),
        }
    }
}

/// The largest width (channels, embedding, hidden) a config may name: 16 x DA3-GIANT's.
const MAX_WIDTH: usize = 1 << 16;
/// The most blocks a ViT or trunk may have.
const MAX_DEPTH: usize = 1024;
/// The largest position-embedding grid side.
const MAX_GRID: usize = 1024;

/// The architecture rules of one branch (`at`: its key path in the config).
fn check_branch(b: &BranchArch, at: &str, family: Family, err: &dyn Fn(&str, String) -> Da3Error) -> Result<()> {
    let bb = &b.backbone;
    let h = &b.head;
    let key = |k: &str| format!("{at}.{k}");
    let need = |ok: bool, k: &str, reason: String| if ok { Ok(()) } else { Err(err(&key(k), reason)) };
    // Sizes first, so that the shape arithmetic below and in `tensors` cannot overflow
    // whatever a config.json claims.
    let mut sizes: Vec<(&str, usize, usize)> = vec![
        ("backbone.embed_dim", bb.embed_dim, MAX_WIDTH),
        ("backbone.num_heads", bb.num_heads, MAX_WIDTH),
        ("backbone.head_dim", bb.head_dim, MAX_WIDTH),
        ("backbone.ffn_hidden", bb.ffn_hidden, MAX_WIDTH),
        ("backbone.depth", bb.depth, MAX_DEPTH),
        ("backbone.pos_embed_grid", bb.pos_embed_grid, MAX_GRID),
        ("head.dim_in", h.dim_in, MAX_WIDTH),
        ("head.features", h.features, MAX_WIDTH),
        ("head.head_features_2", h.head_features_2, MAX_WIDTH),
        ("head.output_dim", h.output_dim, MAX_WIDTH),
        ("head.aux_output_dim", h.aux_output_dim.unwrap_or(0), MAX_WIDTH),
    ];
    sizes.extend(h.out_channels.iter().map(|&c| ("head.out_channels", c, MAX_WIDTH)));
    if let Some(c) = &b.cam_dec {
        sizes.push(("cam_dec.dim_in", c.dim_in, MAX_WIDTH));
    }
    if let Some(c) = &b.cam_enc {
        sizes.extend([
            ("cam_enc.dim_out", c.dim_out, MAX_WIDTH),
            ("cam_enc.dim_in", c.dim_in, MAX_WIDTH),
            ("cam_enc.trunk_depth", c.trunk_depth, MAX_DEPTH),
        ]);
    }
    if let Some(g) = &b.gs_head {
        sizes.extend([
            ("gs_head.dim_in", g.dim_in, MAX_WIDTH),
            ("gs_head.features", g.features, MAX_WIDTH),
            ("gs_head.output_dim", g.output_dim, MAX_WIDTH),
        ]);
        sizes.extend(g.out_channels.iter().map(|&c| ("gs_head.out_channels", c, MAX_WIDTH)));
        need(
            g.out_channels.len() == 4,
            "gs_head.out_channels",
            format!("{:?}: four widths", g.out_channels),
        )?;
    }
    for (k, v, max) in sizes {
        need(v <= max, k, format!("{v} is beyond this runtime's limit of {max}"))?;
    }
    need(
        bb.embed_dim > 0 && bb.num_heads > 0 && bb.head_dim * bb.num_heads == bb.embed_dim,
        "backbone.head_dim",
        format!(
            "num_heads {} x head_dim {} must equal embed_dim {} (> 0)",
            bb.num_heads, bb.head_dim, bb.embed_dim
        ),
    )?;
    need(
        bb.depth > 0 && bb.ffn_hidden > 0,
        "backbone.depth",
        "depth and ffn_hidden must be positive".into(),
    )?;
    need(
        bb.patch_size == 14,
        "backbone.patch_size",
        format!("{} (DA3 uses 14)", bb.patch_size),
    )?;
    need(
        bb.pos_embed_grid > 0,
        "backbone.pos_embed_grid",
        "the position-embedding grid must be positive".into(),
    )?;
    need(
        bb.num_register_tokens == 0,
        "backbone.num_register_tokens",
        format!(
            "{}: register tokens are not supported (no DA3 preset has them)",
            bb.num_register_tokens
        ),
    )?;
    need(
        !bb.interpolate_antialias,
        "backbone.interpolate_antialias",
        "antialiased position interpolation is not supported (no DA3 preset uses it)".into(),
    )?;
    need(
        bb.layerscale,
        "backbone.layerscale",
        "every DA3 preset has LayerScale".into(),
    )?;
    let starts = [
        ("alt_start", bb.alt_start),
        ("qknorm_start", bb.qknorm_start),
        ("rope_start", bb.rope_start),
    ];
    for (k, v) in starts {
        need(
            v == -1 || (v >= 0 && (v as u64) < bb.depth as u64),
            &format!("backbone.{k}"),
            format!("{v}: -1 (off) or a block index below depth {}", bb.depth),
        )?;
    }
    // The package reads the last local block's output when it reorders the views before block
    // alt_start - 1, so alternation needs two local blocks before it.
    need(
        bb.alt_start == -1 || bb.alt_start >= 2,
        "backbone.alt_start",
        format!("{}: alternating attention must start at block 2 or later", bb.alt_start),
    )?;
    need(
        bb.camera_token == (bb.alt_start != -1),
        "backbone.camera_token",
        "camera tokens come with the alternating attention (alt_start != -1)".into(),
    )?;
    need(
        bb.qknorm_start == -1 || bb.qk_norm_eps.is_some_and(|e| e > 0.0),
        "backbone.qk_norm_eps",
        "QK-norm needs a positive eps".into(),
    )?;
    need(
        bb.rope_start == -1 || bb.rope_freq.is_some(),
        "backbone.rope_freq",
        "RoPE needs a frequency".into(),
    )?;
    need(
        bb.rope_start().is_none() || bb.head_dim.is_multiple_of(4),
        "backbone.head_dim",
        format!(
            "{}: 2D RoPE rotates two halves of the head dim in pairs (a multiple of 4)",
            bb.head_dim
        ),
    )?;
    need(
        bb.block_norm_eps > 0.0 && bb.final_norm_eps > 0.0,
        "backbone.block_norm_eps",
        "LayerNorm eps must be positive".into(),
    )?;
    need(
        bb.out_layers.len() == 4
            && bb.out_layers.windows(2).all(|w| w[0] < w[1])
            && bb.out_layers.last().is_some_and(|&l| l < bb.depth),
        "backbone.out_layers",
        format!(
            "{:?}: four increasing block indices below depth {}",
            bb.out_layers, bb.depth
        ),
    )?;
    need(
        h.dim_in == bb.out_dim(),
        "head.dim_in",
        format!("{} must be the exported width {}", h.dim_in, bb.out_dim()),
    )?;
    need(
        h.out_channels.len() == 4 && h.out_channels.iter().all(|&c| c > 0),
        "head.out_channels",
        format!("{:?}: four positive widths", h.out_channels),
    )?;
    need(
        h.features >= 2 && h.features.is_multiple_of(2) && h.head_features_2 > 0,
        "head.features",
        format!("{}: an even width", h.features),
    )?;
    need(
        h.patch_size == 14,
        "head.patch_size",
        format!("{} (DA3 uses 14)", h.patch_size),
    )?;
    need(
        h.activation == "exp",
        "head.activation",
        format!("`{}` (only `exp` is supported)", h.activation),
    )?;
    if h.pos_embed {
        // the UV embedding splits channels in quarters
        let quarters = h
            .out_channels
            .iter()
            .chain([&(h.features / 2)])
            .all(|c| c.is_multiple_of(4));
        need(
            quarters,
            "head.pos_embed",
            "the UV position embedding needs channel counts divisible by 4".into(),
        )?;
    }
    match family {
        Family::AnyView => {
            need(
                h.kind == HeadKind::DualDpt,
                "head.type",
                "an any-view model has a DualDPT head".into(),
            )?;
            need(
                h.norm == HeadNorm::Layer,
                "head.norm",
                "DualDPT normalizes its tokens (`layer`)".into(),
            )?;
            need(
                h.output_dim == 2,
                "head.output_dim",
                format!("{} (depth + confidence: 2)", h.output_dim),
            )?;
            need(
                h.conf_activation == "expp1",
                "head.conf_activation",
                format!("`{}` (only `expp1` is supported)", h.conf_activation),
            )?;
            need(
                h.aux_output_dim == Some(7),
                "head.aux_output_dim",
                format!("{:?} (6 ray channels + confidence: 7)", h.aux_output_dim),
            )?;
            need(
                h.aux_levels.is_some_and(|l| (1..=4).contains(&l)),
                "head.aux_levels",
                format!("{:?}: 1 to 4", h.aux_levels),
            )?;
            need(
                matches!(h.aux_out1_conv_num, Some(1 | 3 | 5)),
                "head.aux_out1_conv_num",
                format!("{:?}: 1, 3 or 5", h.aux_out1_conv_num),
            )?;
            need(
                b.cam_dec.as_ref().is_some_and(|c| c.dim_in == bb.out_dim()),
                "cam_dec",
                format!("an any-view model has CameraDec with dim_in {}", bb.out_dim()),
            )?;
            need(
                bb.alt_start != -1,
                "backbone.alt_start",
                "an any-view model alternates local and global attention".into(),
            )?;
        }
        Family::Mono => {
            need(
                h.kind == HeadKind::Dpt,
                "head.type",
                "a mono / metric model has a DPT head".into(),
            )?;
            need(
                h.output_dim == 1,
                "head.output_dim",
                format!("{} (depth only: 1)", h.output_dim),
            )?;
            need(
                !h.use_sky_head.unwrap_or(false) || h.sky_activation.as_deref() == Some("relu"),
                "head.sky_activation",
                format!("{:?} (only `relu` is supported)", h.sky_activation),
            )?;
            need(
                b.cam_dec.is_none(),
                "cam_dec",
                "a mono / metric model has no camera decoder".into(),
            )?;
            need(
                bb.alt_start == -1,
                "backbone.alt_start",
                "a mono / metric model attends within each view only".into(),
            )?;
        }
        Family::Nested => unreachable!("a branch is any-view or mono"),
    }
    Ok(())
}

/// `config.json` and `model.safetensors` of a model folder as the Hub publishes it.
pub fn model_files(dir: &Path) -> (PathBuf, PathBuf) {
    (dir.join("config.json"), dir.join("model.safetensors"))
}
