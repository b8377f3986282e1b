//! Key layouts: original Wan, diffusers, and the TrackCraft3R checkpoint prefixes.

/// Which VAE of the TrackCraft3R checkpoint.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, serde::Serialize)]
pub enum VaeRole {
    /// `pipe.vae.`: encodes RGB, decodes the track residual.
    Rgb,
    /// `pipe.vae_pj.`: encodes the normalized pointmap.
    Pointmap,
    /// `pipe.vae_vis.`: decodes visibility.
    Visibility,
}

impl VaeRole {
    pub const ALL: [VaeRole; 3] = [VaeRole::Rgb, VaeRole::Pointmap, VaeRole::Visibility];

    /// Checkpoint prefix in front of the VAE's `model.` keys.
    pub fn prefix(self) -> &'static str {
        match self {
            VaeRole::Rgb => "pipe.vae.",
            VaeRole::Pointmap => "pipe.vae_pj.",
            VaeRole::Visibility => "pipe.vae_vis.",
        }
    }

    pub fn name(self) -> &'static str {
        match self {
            VaeRole::Rgb => "vae",
            VaeRole::Pointmap => "vae_pj",
            VaeRole::Visibility => "vae_vis",
        }
    }
}

/// Prefix of the DiT keys in the TrackCraft3R checkpoint (also accepted without it).
pub const DIT_PREFIX: &str = "pipe.dit.";

/// Rename one diffusers-layout DiT key (`blocks.N.attn1.to_q.weight`, `condition_embedder.*`,
/// `proj_out.*`, `scale_shift_table`, ...) to the original Wan key. Keys that are already in
/// the Wan layout, or unknown, return `None`. Shapes are identical in both layouts
/// (checked against golden/tiny: `scale_shift_table` is `[1, 6, D]` like `modulation`).
pub fn diffusers_to_wan(key: &str) -> Option<String> {
    const TOP: &[(&str, &str)] = &[
        ("condition_embedder.text_embedder.linear_1.", "text_embedding.0."),
        ("condition_embedder.text_embedder.linear_2.", "text_embedding.2."),
        ("condition_embedder.time_embedder.linear_1.", "time_embedding.0."),
        ("condition_embedder.time_embedder.linear_2.", "time_embedding.2."),
        ("condition_embedder.time_proj.", "time_projection.1."),
        ("proj_out.", "head.head."),
    ];
    if key == "scale_shift_table" {
        return Some("head.modulation".into());
    }
    for (from, to) in TOP {
        if let Some(rest) = key.strip_prefix(from) {
            return Some(format!("{to}{rest}"));
        }
    }
    let rest = key.strip_prefix("blocks.")?;
    let (n, tail) = rest.split_once('.')?;
    n.parse::<usize>().ok()?;
    const BLOCK: &[(&str, &str)] = &[
        ("attn1.to_q.", "self_attn.q."),
        ("attn1.to_k.", "self_attn.k."),
        ("attn1.to_v.", "self_attn.v."),
        ("attn1.to_out.0.", "self_attn.o."),
        ("attn1.norm_q.", "self_attn.norm_q."),
        ("attn1.norm_k.", "self_attn.norm_k."),
        ("attn2.to_q.", "cross_attn.q."),
        ("attn2.to_k.", "cross_attn.k."),
        ("attn2.to_v.", "cross_attn.v."),
        ("attn2.to_out.0.", "cross_attn.o."),
        ("attn2.norm_q.", "cross_attn.norm_q."),
        ("attn2.norm_k.", "cross_attn.norm_k."),
        ("ffn.net.0.proj.", "ffn.0."),
        ("ffn.net.2.", "ffn.2."),
        // diffusers' norm2 is the affine cross-attention norm, Wan's norm3
        ("norm2.", "norm3."),
    ];
    if tail == "scale_shift_table" {
        return Some(format!("blocks.{n}.modulation"));
    }
    for (from, to) in BLOCK {
        if let Some(r) = tail.strip_prefix(from) {
            return Some(format!("blocks.{n}.{to}{r}"));
        }
    }
    None
}

/// True when a key is recognisably diffusers layout.
pub fn is_diffusers_key(key: &str) -> bool {
    diffusers_to_wan(key).is_some()
}

/// Which LoRA half a key is.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum LoraHalf {
    /// `lora_A`: `[r, in]` (down projection).
    A,
    /// `lora_B`: `[out, r]` (up projection).
    B,
}

/// Split `<module>.lora_A.default.weight` / `<module>.lora_A.weight` (and `lora_B`) into
/// the module path and the half. Other keys return `None`.
pub fn parse_lora_key(key: &str) -> Option<(&str, LoraHalf)> {
    for (pat, half) in [
        (".lora_A.default.weight", LoraHalf::A),
        (".lora_B.default.weight", LoraHalf::B),
        (".lora_A.weight", LoraHalf::A),
        (".lora_B.weight", LoraHalf::B),
    ] {
        if let Some(m) = key.strip_suffix(pat) {
            return Some((m, half));
        }
    }
    None
}

/// Canonicalise a DiT module path or key: diffusers names become Wan names.
pub fn canonical_dit_key(key: &str) -> String {
    diffusers_to_wan(key).unwrap_or_else(|| key.to_string())
}

/// Canonicalise a LoRA module path (diffusers module names map too; `.weight` is added
/// and stripped for the lookup).
pub fn canonical_dit_module(module: &str) -> String {
    let k = format!("{module}.weight");
    let c = canonical_dit_key(&k);
    c.strip_suffix(".weight").map(str::to_string).unwrap_or(c)
}
