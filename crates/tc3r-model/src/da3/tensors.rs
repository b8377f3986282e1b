//! Every tensor a DA3 `model.safetensors` holds, with its shape, derived from the
//! architecture ([`expected`]), and the check of a file's index against it ([`check_index`]):
//! names exactly as `DepthAnything3.save_pretrained` writes them (docs/da3.md section 1),
//! including the weights the runtime does not run (CameraEnc, the GS head, the ray branch),
//! so a file of another preset or size is refused with every difference named.

use std::collections::BTreeMap;

use tc3r_weights::{DType, Index};

use super::config::{BranchArch, Da3Arch, Ffn, HeadArch, HeadKind, HeadNorm};
use super::error::{Da3Error, Result};
use crate::checkpoint::PlanIssue;

/// Tensor name -> shape.
pub type Expected = BTreeMap<String, Vec<usize>>;

struct Put<'a> {
    map: &'a mut Expected,
    prefix: String,
}

impl Put<'_> {
    fn pp(&mut self, s: impl std::fmt::Display) -> Put<'_> {
        Put {
            prefix: format!("{}{s}.", self.prefix),
            map: self.map,
        }
    }
    fn t(&mut self, name: &str, shape: &[usize]) {
        self.map.insert(format!("{}{name}", self.prefix), shape.to_vec());
    }
    /// `weight` and `bias` of one shape.
    fn wb(&mut self, n: usize) {
        self.t("weight", &[n]);
        self.t("bias", &[n]);
    }
    fn linear(&mut self, out: usize, inp: usize) {
        self.t("weight", &[out, inp]);
        self.t("bias", &[out]);
    }
    fn conv(&mut self, out: usize, inp: usize, k: usize, bias: bool) {
        self.t("weight", &[out, inp, k, k]);
        if bias {
            self.t("bias", &[out]);
        }
    }
}

/// A DINOv2 block (`qk_norm`: with `attn.q_norm` / `attn.k_norm` of `head_dim`).
fn block(p: &mut Put<'_>, d: usize, ffn: Ffn, hidden: usize, qk_norm: Option<usize>) {
    p.pp("norm1").wb(d);
    p.pp("norm2").wb(d);
    p.pp("attn.qkv").linear(3 * d, d);
    p.pp("attn.proj").linear(d, d);
    if let Some(hd) = qk_norm {
        p.pp("attn.q_norm").wb(hd);
        p.pp("attn.k_norm").wb(hd);
    }
    p.pp("ls1").t("gamma", &[d]);
    p.pp("ls2").t("gamma", &[d]);
    match ffn {
        Ffn::MlpGelu => {
            p.pp("mlp.fc1").linear(hidden, d);
            p.pp("mlp.fc2").linear(d, hidden);
        }
        Ffn::SwiGlu => {
            p.pp("mlp.w12").linear(2 * hidden, d);
            p.pp("mlp.w3").linear(d, hidden);
        }
    }
}

/// The fusion stages, the projections and resizes shared by every DPT-like head.
fn dpt_trunk(p: &mut Put<'_>, dim_in: usize, features: usize, oc: &[usize], aux: bool) {
    for (k, &c) in oc.iter().enumerate() {
        p.pp(format!("projects.{k}")).conv(c, dim_in, 1, true);
        p.pp(format!("scratch.layer{}_rn", k + 1)).conv(features, c, 3, false);
    }
    p.pp("resize_layers.0").conv(oc[0], oc[0], 4, true);
    p.pp("resize_layers.1").conv(oc[1], oc[1], 2, true);
    p.pp("resize_layers.3").conv(oc[3], oc[3], 3, true);
    // ConvTranspose2d weights are [C_in, C_out, k, k]; with C_in == C_out the shape reads the same
    let chains: &[&str] = if aux { &["", "_aux"] } else { &[""] };
    for suffix in chains {
        for r in 1..=4 {
            let mut f = p.pp(format!("scratch.refinenet{r}{suffix}"));
            f.pp("out_conv").conv(features, features, 1, true);
            let units: &[usize] = if r == 4 { &[2] } else { &[1, 2] };
            for u in units {
                let mut rcu = f.pp(format!("resConfUnit{u}"));
                rcu.pp("conv1").conv(features, features, 3, true);
                rcu.pp("conv2").conv(features, features, 3, true);
            }
        }
    }
    p.pp("scratch.output_conv1").conv(features / 2, features, 3, true);
}

fn head(p: &mut Put<'_>, h: &HeadArch) {
    let f = h.features;
    if h.norm == HeadNorm::Layer {
        p.pp("norm").wb(h.dim_in);
    }
    dpt_trunk(p, h.dim_in, f, &h.out_channels, h.kind == HeadKind::DualDpt);
    p.pp("scratch.output_conv2.0").conv(h.head_features_2, f / 2, 3, true);
    p.pp("scratch.output_conv2.2")
        .conv(h.output_dim, h.head_features_2, 1, true);
    match h.kind {
        HeadKind::DualDpt => {
            let levels = h.aux_levels.unwrap_or(0);
            for l in 0..levels {
                for j in 0..h.aux_out1_conv_num.unwrap_or(0) {
                    let (o, i) = if j % 2 == 0 { (f / 2, f) } else { (f, f / 2) };
                    p.pp(format!("scratch.output_conv1_aux.{l}.{j}")).conv(o, i, 3, true);
                }
                let mut o2 = p.pp(format!("scratch.output_conv2_aux.{l}"));
                o2.pp("0").conv(h.head_features_2, f / 2, 3, true);
                // the one LayerNorm module of all levels is saved under the first name only
                if l == 0 {
                    o2.pp("2").wb(h.head_features_2);
                }
                o2.pp("5")
                    .conv(h.aux_output_dim.unwrap_or(0), h.head_features_2, 1, true);
            }
        }
        HeadKind::Dpt => {
            if h.sky() {
                p.pp("scratch.sky_output_conv2.0")
                    .conv(h.head_features_2, f / 2, 3, true);
                p.pp("scratch.sky_output_conv2.2").conv(1, h.head_features_2, 1, true);
            }
        }
    }
}

fn branch(p: &mut Put<'_>, b: &BranchArch) {
    let bb = &b.backbone;
    let d = bb.embed_dim;
    {
        let mut v = p.pp("backbone.pretrained");
        v.t("cls_token", &[1, 1, d]);
        let g = bb.pos_embed_grid;
        v.t("pos_embed", &[1, g * g + 1, d]);
        v.pp("patch_embed.proj").conv(d, 3, bb.patch_size, true);
        if bb.camera_token {
            v.t("camera_token", &[1, 2, d]);
        }
        v.pp("norm").wb(d);
        for i in 0..bb.depth {
            let qk = bb.qknorm_start().is_some_and(|s| i >= s).then_some(bb.head_dim);
            block(&mut v.pp(format!("blocks.{i}")), d, bb.ffn, bb.ffn_hidden, qk);
        }
    }
    head(&mut p.pp("head"), &b.head);
    if let Some(c) = &b.cam_dec {
        let mut cd = p.pp("cam_dec");
        cd.pp("backbone.0").linear(c.dim_in, c.dim_in);
        cd.pp("backbone.2").linear(c.dim_in, c.dim_in);
        cd.pp("fc_t").linear(3, c.dim_in);
        cd.pp("fc_qvec").linear(4, c.dim_in);
        cd.pp("fc_fov.0").linear(2, c.dim_in);
    }
    if let Some(c) = &b.cam_enc {
        let e = c.dim_out;
        let mut ce = p.pp("cam_enc");
        ce.pp("pose_branch.fc1").linear(e / 2, c.dim_in);
        ce.pp("pose_branch.fc2").linear(e, e / 2);
        ce.pp("token_norm").wb(e);
        ce.pp("trunk_norm").wb(e);
        for i in 0..c.trunk_depth {
            block(&mut ce.pp(format!("trunk.{i}")), e, Ffn::MlpGelu, 4 * e, None);
        }
    }
    if let Some(g) = &b.gs_head {
        let mut gs = p.pp("gs_head");
        dpt_trunk(&mut gs, g.dim_in, g.features, &g.out_channels, false);
        gs.pp("scratch.output_conv2.0").conv(32, g.features / 2, 3, true);
        gs.pp("scratch.output_conv2.2").conv(g.output_dim, 32, 1, true);
        let m = g.features / 2;
        gs.pp("images_merger.0").conv(m / 4, 3, 3, true);
        gs.pp("images_merger.2").conv(m / 2, m / 4, 3, true);
        gs.pp("images_merger.4").conv(m, m / 2, 3, true);
    }
}

/// The tensors of backbone block `i` of `bb`, named within the block (`norm1.weight`, ...).
pub(crate) fn block_tensors(bb: &super::config::BackboneArch, i: usize) -> Expected {
    let mut map = Expected::new();
    let qk = bb.qknorm_start().is_some_and(|s| i >= s).then_some(bb.head_dim);
    block(
        &mut Put {
            map: &mut map,
            prefix: String::new(),
        },
        bb.embed_dim,
        bb.ffn,
        bb.ffn_hidden,
        qk,
    );
    map
}

/// Key prefix of each branch in the file: `model.` for a single network, `model.da3.` and
/// `model.da3_metric.` for the nested pair.
pub fn branch_prefixes(arch: &Da3Arch) -> Vec<(&'static str, &BranchArch)> {
    match arch {
        Da3Arch::Single(b) => vec![("model", b)],
        Da3Arch::Nested { anyview, metric } => vec![("model.da3", anyview), ("model.da3_metric", metric)],
    }
}

/// Every tensor of a `model.safetensors` of `arch`, with its shape.
pub fn expected(arch: &Da3Arch) -> Expected {
    let mut map = Expected::new();
    for (prefix, b) in branch_prefixes(arch) {
        branch(
            &mut Put {
                map: &mut map,
                prefix: format!("{prefix}."),
            },
            b,
        );
    }
    map
}

/// Parameters of `arch` (elements of every saved tensor).
pub fn num_params(arch: &Da3Arch) -> u64 {
    expected(arch)
        .values()
        .map(|s| s.iter().product::<usize>() as u64)
        .sum()
}

/// Check a file's tensor index against `arch`: every expected tensor present with its shape
/// and a float dtype (f32, f16, bf16; f64 is narrowed), nothing else in the file. All problems are listed in
/// one [`Da3Error::Tensors`], each naming `file` and the key.
pub fn check_index(arch: &Da3Arch, index: &Index, file: &str) -> Result<()> {
    let want = expected(arch);
    let mut issues = Vec::new();
    for (key, shape) in &want {
        match index.get(key) {
            None => issues.push(PlanIssue::Missing {
                file: file.to_string(),
                key: key.clone(),
                expected: shape.clone(),
            }),
            Some(info) if &info.shape != shape => issues.push(PlanIssue::Shape {
                file: file.to_string(),
                key: key.clone(),
                expected: shape.clone(),
                found: info.shape.clone(),
            }),
            Some(info) if !matches!(info.dtype, DType::F32 | DType::F16 | DType::BF16 | DType::F64) => {
                issues.push(PlanIssue::Dtype {
                    file: file.to_string(),
                    key: key.clone(),
                    dtype: info.dtype,
                })
            }
            Some(_) => {}
        }
    }
    for (key, info) in &index.tensors {
        if !want.contains_key(key) {
            issues.push(PlanIssue::Unexpected {
                file: file.to_string(),
                key: key.clone(),
                found: info.shape.clone(),
            });
        }
    }
    if issues.is_empty() {
        Ok(())
    } else {
        Err(Da3Error::Tensors { issues })
    }
}
