//! Synthetic cases: a random-weight model in the released file layout (base DiT in the Wan
//! layout + a TrackCraft3R checkpoint with LoRA, heads and three VAEs), built in memory, and
//! synthetic clips (smooth RGB, positive depth, a moving camera).

use std::borrow::Cow;
use std::path::Path;

use anyhow::{Context, Result};
use rand::{Rng, SeedableRng};
use tc3r_io::npy::{Array, ArrayData};
use tc3r_track::preprocess::Clip;
use tc3r_weights::{dit_expected, vae_expected, DType, MemorySource, RawTensor, VaeTensorKind};

/// Sizes of a synthetic model.
#[derive(Clone, Debug)]
pub struct SynthConfig {
    pub dim: usize,
    pub heads: usize,
    pub ffn: usize,
    pub layers: usize,
    pub text_dim: usize,
    pub text_len: usize,
    pub freq_dim: usize,
    pub vae_dim: usize,
    pub lora_rank: usize,
    pub height: usize,
    pub width: usize,
}

impl SynthConfig {
    /// The bench's "small" model: dim 384, 3 heads of 128, 6 layers, ffn 1024, VAE dim 32.
    pub fn small() -> Self {
        SynthConfig {
            dim: 384,
            heads: 3,
            ffn: 1024,
            layers: 6,
            text_dim: 64,
            text_len: 32,
            freq_dim: 256,
            vae_dim: 32,
            lora_rank: 16,
            height: 128,
            width: 224,
        }
    }

    /// `config.json` in the golden layout.
    pub fn config_json(&self) -> String {
        serde_json::json!({
            "dit": {"dim": self.dim, "num_heads": self.heads, "ffn_dim": self.ffn, "num_layers": self.layers,
                    "text_dim": self.text_dim, "freq_dim": self.freq_dim, "in_dim": 16, "out_dim": 16,
                    "patch_size": [1, 2, 2], "eps": 1e-6},
            "vae": {"dim": self.vae_dim, "z_dim": 16, "dim_mult": [1, 2, 4, 4], "num_res_blocks": 2,
                    "temperal_downsample": [false, true, true]},
            "lora": {"rank": self.lora_rank, "alpha": self.lora_rank,
                     "targets": ["q", "k", "v", "o", "ffn.0", "ffn.2"]},
            "timestep": 4.96875, "diag_max_depth": 80.0, "percentile_lo": 2.0, "percentile_hi": 98.0,
            "resize_mode": "stretch", "height": self.height, "width": self.width, "interleave_stride": 0
        })
        .to_string()
    }
}

/// The synthetic files: base DiT, checkpoint, null context.
pub struct SynthModel {
    pub base: MemorySource,
    pub ckpt: MemorySource,
    pub null_context: Vec<f32>,
    pub config_json: String,
    pub text_len: usize,
    pub text_dim: usize,
}

fn raw(key: &str, shape: &[usize], v: &[f32]) -> RawTensor<'static> {
    RawTensor {
        key: key.to_string(),
        dtype: DType::F32,
        shape: shape.to_vec(),
        bytes: Cow::Owned(bytemuck::cast_slice(v).to_vec()),
    }
}

/// Values for a weight: norms/gammas 1, biases small, matrices uniform with 1/sqrt(fan_in).
fn values(key: &str, shape: &[usize], rng: &mut impl Rng) -> Vec<f32> {
    let n: usize = shape.iter().product();
    let last = key.rsplit('.').next().unwrap_or("");
    let is_norm = key.contains("norm") && last == "weight" && shape.len() == 1;
    if last == "gamma" || is_norm {
        return vec![1.0; n];
    }
    if last == "bias" || shape.len() == 1 {
        return (0..n).map(|_| rng.gen_range(-0.02f32..0.02)).collect();
    }
    if key.contains("modulation") {
        return (0..n).map(|_| rng.gen_range(-0.1f32..0.1)).collect();
    }
    let fan_in = (n / shape[0].max(1)).max(1);
    let a = if key.contains("lora_B") {
        0.1 / (fan_in as f32).sqrt()
    } else {
        1.0 / (fan_in as f32).sqrt()
    };
    (0..n).map(|_| rng.gen_range(-a..a)).collect()
}

/// Build the model's files in memory (f32, seeded).
pub fn build_model(c: &SynthConfig, seed: u64) -> SynthModel {
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
    let dc = tc3r_weights::DitConfig {
        dim: c.dim,
        num_heads: c.heads,
        head_dim: c.dim / c.heads,
        ffn_dim: c.ffn,
        num_layers: c.layers,
        text_dim: c.text_dim,
        freq_dim: c.freq_dim,
        in_dim: 16,
        out_dim: 16,
        base_in_dim: 16,
        base_out_dim: 16,
        patch_size: [1, 2, 2],
        eps: 1e-6,
    };
    let mut base = MemorySource::new("synthetic base_dit.safetensors");
    for (k, s) in dit_expected(&dc) {
        let v = values(&k, &s, &mut rng);
        base.insert(raw(&k, &s, &v));
    }
    let mut ckpt = MemorySource::new("synthetic trackcraft3r.safetensors");
    let d = c.dim;
    let mut put = |k: String, s: Vec<usize>, rng: &mut rand_chacha::ChaCha8Rng| {
        let v = values(&k, &s, rng);
        ckpt.insert(raw(&k, &s, &v));
    };
    put("pipe.dit.patch_embedding.weight".into(), vec![d, 32, 1, 2, 2], &mut rng);
    put("pipe.dit.patch_embedding.bias".into(), vec![d], &mut rng);
    put("pipe.dit.head.head.weight".into(), vec![32 * 4, d], &mut rng);
    put("pipe.dit.head.head.bias".into(), vec![32 * 4], &mut rng);
    put("pipe.dit.head.modulation".into(), vec![1, 2, d], &mut rng);
    let r = c.lora_rank;
    for i in 0..c.layers {
        let mut targets: Vec<(String, usize, usize)> = Vec::new();
        for a in ["self_attn", "cross_attn"] {
            for p in ["q", "k", "v", "o"] {
                targets.push((format!("{a}.{p}"), d, d));
            }
        }
        targets.push(("ffn.0".into(), d, c.ffn));
        targets.push(("ffn.2".into(), c.ffn, d));
        for (m, din, dout) in targets {
            put(
                format!("pipe.dit.blocks.{i}.{m}.lora_A.default.weight"),
                vec![r, din],
                &mut rng,
            );
            put(
                format!("pipe.dit.blocks.{i}.{m}.lora_B.default.weight"),
                vec![dout, r],
                &mut rng,
            );
        }
    }
    let vc = tc3r_weights::VaeConfig {
        dim: c.vae_dim,
        z_dim: 16,
        dim_mult: vec![1, 2, 4, 4],
        num_res_blocks: 2,
        temperal_downsample: vec![false, true, true],
        latents_mean: vec![0.0; 16],
        latents_std: vec![1.0; 16],
    };
    for prefix in ["pipe.vae.model.", "pipe.vae_pj.model.", "pipe.vae_vis.model."] {
        for (k, e) in vae_expected(&vc) {
            if e.optional && e.kind == VaeTensorKind::Unused {
                continue;
            }
            put(format!("{prefix}{k}"), e.shape.clone(), &mut rng);
        }
    }
    let mut null_context = vec![0f32; c.text_len * c.text_dim];
    for x in null_context.iter_mut().take(c.text_dim) {
        *x = rng.gen_range(-1.0f32..1.0);
    }
    SynthModel {
        base,
        ckpt,
        null_context,
        config_json: c.config_json(),
        text_len: c.text_len,
        text_dim: c.text_dim,
    }
}

/// A smooth synthetic clip: RGB gradients that drift, depth 2..4 m, a camera moving sideways.
pub fn clip(frames: usize, h: usize, w: usize) -> Clip {
    let mut rgb = Vec::with_capacity(frames * h * w * 3);
    let mut depth = Vec::with_capacity(frames * h * w);
    for t in 0..frames {
        for y in 0..h {
            for x in 0..w {
                let (fx, fy, ft) = (x as f32 / w as f32, y as f32 / h as f32, t as f32 * 0.05);
                rgb.push((127.5 * (1.0 + (6.0 * fx + ft).sin())) as u8);
                rgb.push((127.5 * (1.0 + (5.0 * fy - ft).cos())) as u8);
                rgb.push((127.5 * (1.0 + (4.0 * (fx + fy) + 2.0 * ft).sin())) as u8);
                depth.push(3.0 + (3.0 * fx + ft).sin() * (2.0 * fy).cos());
            }
        }
    }
    let w2c = (0..frames)
        .map(|t| {
            let mut m = [[0.0; 4]; 4];
            for (i, row) in m.iter_mut().enumerate() {
                row[i] = 1.0;
            }
            m[0][3] = -0.02 * t as f64;
            m[2][3] = 0.01 * t as f64;
            m
        })
        .collect();
    Clip {
        rgb,
        depth,
        intrinsics: [0.8 * w as f64, 0.8 * w as f64, w as f64 / 2.0, h as f64 / 2.0],
        w2c,
        frames,
        height: h,
        width: w,
    }
}

/// Write the case in the golden layout (for the PyTorch reference).
pub fn write_case(dir: &Path, m: &SynthModel, c: &Clip) -> Result<()> {
    use tc3r_weights::TensorSource;
    std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    for (src, name) in [(&m.base, "base_dit.safetensors"), (&m.ckpt, "trackcraft3r.safetensors")] {
        let ts: Vec<RawTensor<'_>> = src
            .index()
            .keys()
            .map(|k| src.raw(k))
            .collect::<tc3r_weights::Result<_>>()?;
        tc3r_weights::write_safetensors(&dir.join(name), &ts)?;
    }
    tc3r_weights::write_safetensors(
        &dir.join("null_context.safetensors"),
        &[raw("null_context", &[m.text_len, m.text_dim], &m.null_context)],
    )?;
    tc3r_io::atomic_write(&dir.join("config.json"), |f| {
        std::io::Write::write_all(f, m.config_json.as_bytes())
    })?;
    let (t, h, w) = (c.frames, c.height, c.width);
    let ext: Vec<f64> = c.w2c.iter().flat_map(|m| m.iter().flatten().copied()).collect();
    let rgb = Array::new(vec![t, h, w, 3], ArrayData::U8(c.rgb.clone()))?;
    let depth = Array::new(vec![t, h, w], ArrayData::F32(c.depth.clone()))?;
    let k = Array::new(vec![4], ArrayData::F64(c.intrinsics.to_vec()))?;
    let e = Array::new(vec![t, 4, 4], ArrayData::F64(ext))?;
    tc3r_io::npz::write_npz(
        dir.join("input.npz"),
        &[
            ("rgb", &rgb),
            ("depth_map", &depth),
            ("fx_fy_cx_cy", &k),
            ("extrinsics_w2c", &e),
        ],
        tc3r_io::npz::NpzCompression::Stored,
    )?;
    Ok(())
}

/// The golden clip from an input NPZ (rgb uint8, depth, intrinsics, w2c).
pub fn clip_from_npz(path: &Path) -> Result<Clip> {
    let a = tc3r_io::npz::read_npz(path).with_context(|| format!("reading {}", path.display()))?;
    let get = |k: &str| a.get(k).with_context(|| format!("{}: no `{k}`", path.display()));
    let rgb = get("rgb")?;
    let (t, h, w) = (rgb.shape[0], rgb.shape[1], rgb.shape[2]);
    let k = get("fx_fy_cx_cy")?.to_f64()?;
    let e = get("extrinsics_w2c")?.to_f64()?;
    let ArrayData::U8(px) = &rgb.data else {
        anyhow::bail!("{}: rgb must be uint8", path.display());
    };
    let w2c = (0..t)
        .map(|i| {
            let mut m = [[0.0; 4]; 4];
            for (r, row) in m.iter_mut().enumerate() {
                for (c, x) in row.iter_mut().enumerate() {
                    *x = e[i * 16 + r * 4 + c];
                }
            }
            m
        })
        .collect();
    Ok(Clip {
        rgb: px.clone(),
        depth: get("depth_map")?.to_f32()?,
        intrinsics: [k[0], k[1], k[2], k[3]],
        w2c,
        frames: t,
        height: h,
        width: w,
    })
}
