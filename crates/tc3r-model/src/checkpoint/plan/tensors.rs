//! The tensor phases of [`plan()`](super::plan): the DiT tensors, the LoRA pairs and the three
//! VAEs, each checked against what the configuration expects.

use std::collections::{BTreeMap, BTreeSet};

use tc3r_weights::fmt_shape;

use super::super::config::{DitConfig, LoraConfig, VaeConfig};
use super::super::keys::VaeRole;
use super::super::vae_layout::{vae_expected, VaeTensorKind};
use super::*;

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
pub(super) fn lora_modules(i: usize, targets: &[String]) -> Vec<String> {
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

/// DiT tensors: each expected key from the checkpoint (which must provide the patch
/// embedding and the head) or else the base. Returns the expected shapes and the plan.
pub(super) fn plan_dit(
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
pub(super) fn plan_lora(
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
pub(super) fn plan_vaes(p: &mut Planner, vae_cfg: &VaeConfig, ck: &CheckpointParts) -> Vec<VaePlan> {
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
