//! Synthetic cases for tests and benchmarks: a seeded random-weight model in the released
//! file layout (base DiT in the Wan layout + a TrackCraft3R checkpoint with LoRA, heads and
//! three VAEs), built in memory, and smooth synthetic clips with a moving camera.
//!
//! A development-only crate (`publish = false`): the dev-dependency of the tests that need
//! these fixtures and of `benches/`; nothing published depends on it.

use std::borrow::Cow;

use tc3r_model::checkpoint::{dit_expected, vae_expected, VaeTensorKind};
use tc3r_weights::{DType, MemorySource, RawTensor};

use tc3r_track::Clip;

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
    /// Storage dtype of every tensor of both files (the released files: bf16).
    pub dtype: DType,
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
            dtype: DType::F32,
        }
    }

    /// The released model's dimensions and dtype (dim 1536, 12 heads of 128, ffn 8960, text
    /// dim 4096 with 512 rows, LoRA rank 1024 on every released target, VAE dim 96, every
    /// tensor bf16) with `layers` DiT blocks (30 released), at `height` x `width`.
    pub fn released(layers: usize, height: usize, width: usize) -> Self {
        SynthConfig {
            dim: 1536,
            heads: 12,
            ffn: 8960,
            layers,
            text_dim: 4096,
            text_len: 512,
            freq_dim: 256,
            vae_dim: 96,
            lora_rank: 1024,
            height,
            width,
            dtype: DType::BF16,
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

/// An f32 tensor named `key`.
pub fn raw(key: &str, shape: &[usize], v: &[f32]) -> RawTensor<'static> {
    raw_as(key, shape, v, DType::F32)
}

/// A tensor named `key` stored as `dtype` (f32, f16 or bf16; halves rounded to nearest even).
pub fn raw_as(key: &str, shape: &[usize], v: &[f32], dtype: DType) -> RawTensor<'static> {
    let bytes = match dtype {
        DType::F16 => v.iter().flat_map(|x| half::f16::from_f32(*x).to_le_bytes()).collect(),
        DType::BF16 => v.iter().flat_map(|x| half::bf16::from_f32(*x).to_le_bytes()).collect(),
        _ => v.iter().flat_map(|x| x.to_le_bytes()).collect(),
    };
    let dtype = if matches!(dtype, DType::F16 | DType::BF16) {
        dtype
    } else {
        DType::F32
    };
    RawTensor {
        key: key.to_string(),
        dtype,
        shape: shape.to_vec(),
        bytes: Cow::Owned(bytes),
    }
}

/// A deterministic generator (xorshift64*), uniform in [-1, 1).
struct Rng(u64);

impl Rng {
    fn new(seed: u64) -> Self {
        Rng(seed.wrapping_mul(0x9E37_79B9_7F4A_7C15) | 1)
    }

    fn uniform(&mut self) -> f32 {
        self.0 ^= self.0 >> 12;
        self.0 ^= self.0 << 25;
        self.0 ^= self.0 >> 27;
        let v = self.0.wrapping_mul(0x2545_F491_4F6C_DD1D) >> 40;
        v as f32 / (1u64 << 23) as f32 - 1.0
    }

    /// Uniform in [-a, a).
    fn range(&mut self, a: f32) -> f32 {
        a * self.uniform()
    }
}

/// Values for a weight: norms/gammas 1, biases small, matrices uniform with 1/sqrt(fan_in).
fn values(key: &str, shape: &[usize], rng: &mut Rng) -> Vec<f32> {
    let n: usize = shape.iter().product();
    let last = key.rsplit('.').next().unwrap_or("");
    let is_norm = key.contains("norm") && last == "weight" && shape.len() == 1;
    if last == "gamma" || is_norm {
        return vec![1.0; n];
    }
    if last == "bias" || shape.len() == 1 {
        return (0..n).map(|_| rng.range(0.02)).collect();
    }
    if key.contains("modulation") {
        return (0..n).map(|_| rng.range(0.1)).collect();
    }
    let fan_in = (n / shape[0].max(1)).max(1);
    let a = if key.contains("lora_B") {
        0.1 / (fan_in as f32).sqrt()
    } else {
        1.0 / (fan_in as f32).sqrt()
    };
    (0..n).map(|_| rng.range(a)).collect()
}

/// Build the model's files in memory (in `c.dtype`, seeded).
pub fn build_model(c: &SynthConfig, seed: u64) -> SynthModel {
    let mut rng = Rng::new(seed);
    let dc = tc3r_model::checkpoint::DitConfig {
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
        base.insert(raw_as(&k, &s, &v, c.dtype));
    }
    let mut ckpt = MemorySource::new("synthetic trackcraft3r.safetensors");
    let d = c.dim;
    let mut put = |k: String, s: Vec<usize>, rng: &mut Rng| {
        let v = values(&k, &s, rng);
        ckpt.insert(raw_as(&k, &s, &v, c.dtype));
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
    let vc = tc3r_model::checkpoint::VaeConfig {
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
        *x = rng.uniform();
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
        warnings: Vec::new(),
    }
}

#[cfg(test)]
mod tests {
    use std::path::Path;

    /// The workspace's crates build each one integration-test binary from `tests/main.rs`
    /// (`autotests = false`), so cargo no longer finds a new `tests/*.rs` on its own: each must
    /// be a `mod` of that file, or its tests would silently never run.
    #[test]
    fn every_integration_test_file_is_a_module_of_tests_main() {
        let crates = Path::new(env!("CARGO_MANIFEST_DIR")).parent().unwrap();
        let mut checked = 0;
        for krate in std::fs::read_dir(crates).unwrap() {
            let tests = krate.unwrap().path().join("tests");
            let Ok(main) = std::fs::read_to_string(tests.join("main.rs")) else {
                continue;
            };
            for file in std::fs::read_dir(&tests).unwrap() {
                let path = file.unwrap().path();
                let Some(stem) = path.file_stem().and_then(|s| s.to_str()) else {
                    continue;
                };
                let is_module = path.extension().is_some_and(|e| e == "rs") || path.join("mod.rs").is_file();
                if is_module && stem != "main" {
                    assert!(
                        main.lines().any(|l| l.trim() == format!("mod {stem};")),
                        "{} is not declared in {}: add `mod {stem};`",
                        path.display(),
                        tests.join("main.rs").display()
                    );
                    checked += 1;
                }
            }
        }
        assert!(
            checked >= 30,
            "found only {checked} integration test modules under {}",
            crates.display()
        );
    }
}
