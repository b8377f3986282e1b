//! The configuration phase of [`plan()`](super::plan): config.json values first, the rest
//! inferred from the tensor shapes.

use std::collections::BTreeMap;

use tc3r_weights::Index;

use super::super::config::{
    Config, DitConfig, LoraConfig, VaeConfig, DEFAULT_LORA_TARGETS, WAN_LATENTS_MEAN, WAN_LATENTS_STD,
};
use super::super::keys::VaeRole;
use super::*;

/// Resolve the configuration: config.json values first, the rest inferred from the
/// shapes. `None` when the sizes are too absurd to go on (the issues say why).
pub(super) fn resolve_config(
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
pub(super) fn resolve_dit_config(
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
pub(super) fn resolve_vae_config(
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
pub(super) fn resolve_lora_config(
    p: &mut Planner,
    cfg: &Config,
    ck_lora: &BTreeMap<String, LoraPair>,
) -> Option<LoraConfig> {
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
