//! The first phase of [`plan()`](super::plan): the two files' keys, read and sorted.

use std::collections::BTreeMap;

use tc3r_weights::Index;

use super::super::keys::{
    canonical_dit_key, canonical_dit_module, diffusers_to_wan, parse_lora_key, LoraHalf, VaeRole, DIT_PREFIX,
};
use super::*;

/// Base DiT: canonicalise its keys (diffusers names become Wan names) and tell which
/// layout it was in.
pub(super) fn canonicalise_base(p: &mut Planner, base: &Index) -> (BTreeMap<String, Entry>, DitLayout) {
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
pub(super) fn split_checkpoint(p: &mut Planner, ckpt: &Index) -> CheckpointParts {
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
