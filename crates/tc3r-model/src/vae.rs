//! The Wan VAE run per frame (frames as the batch axis): every causal 3D convolution reduces
//! to its last temporal slice, so the whole network is 2D (SPEC section 3).

use tc3r_gpu::{Backend, Binary, TensorLike};

use crate::source::{expect, expect_numel, HostTensor, Prefixed, WeightSource};
use crate::{ModelError, Result};

/// The fixed Wan latent statistics.
pub const LATENTS_MEAN: [f32; 16] = [
    -0.7571, -0.7089, -0.9113, 0.1075, -0.1745, 0.9653, -0.1517, 1.5508, 0.4134, -0.0715, 0.5517, -0.3632, -0.1922,
    -0.9497, 0.2503, -0.2921,
];
/// The fixed Wan latent standard deviations.
pub const LATENTS_STD: [f32; 16] = [
    2.8184, 1.4541, 2.3275, 2.6558, 1.2196, 1.7708, 2.6052, 2.0743, 3.2687, 2.1526, 2.8652, 1.5579, 1.6382, 1.1253,
    2.8251, 1.9160,
];

/// VAE sizes (the released model: dim 96, z_dim 16, dim_mult [1, 2, 4, 4], 2 residual blocks).
#[derive(Clone, Debug, PartialEq)]
pub struct VaeConfig {
    pub dim: usize,
    pub z_dim: usize,
    pub dim_mult: Vec<usize>,
    pub num_res_blocks: usize,
}

impl Default for VaeConfig {
    fn default() -> Self {
        VaeConfig {
            dim: 96,
            z_dim: 16,
            dim_mult: vec![1, 2, 4, 4],
            num_res_blocks: 2,
        }
    }
}

impl VaeConfig {
    /// Spatial down-sampling factor (8 for the released layout).
    pub fn factor(&self) -> usize {
        1 << (self.dim_mult.len() - 1)
    }
}

struct Conv<B: Backend> {
    w: B::Tensor,
    b: B::Tensor,
}

impl<B: Backend> Conv<B> {
    fn load(
        be: &B,
        src: &dyn WeightSource,
        key: &str,
        cin: usize,
        cout: usize,
        k: usize,
        causal: bool,
    ) -> Result<Self> {
        let w = src.tensor(&format!("{key}.weight"))?;
        let w = if causal {
            let kt = if k == 1 { 1 } else { 3 };
            check(&format!("{key}.weight"), &w, &[cout, cin, kt, k, k])?;
            w.last_temporal_slice()
        } else {
            check(&format!("{key}.weight"), &w, &[cout, cin, k, k])?;
            w
        };
        let b = expect(src, &format!("{key}.bias"), &[cout])?;
        Self::from_host(be, &w, &b)
    }

    fn from_host(be: &B, w: &HostTensor<'_>, b: &HostTensor<'_>) -> Result<Self> {
        Ok(Conv {
            w: w.upload(be)?,
            b: b.upload_f32(be)?,
        })
    }

    fn run(&self, be: &B, x: &B::Tensor, stride: usize, pad: [usize; 4]) -> Result<B::Tensor> {
        Ok(be.conv2d(x, &self.w, Some(&self.b), stride, pad)?)
    }
}

fn check(key: &str, t: &HostTensor<'_>, shape: &[usize]) -> Result<()> {
    if t.shape != shape {
        return Err(ModelError::WeightShape {
            key: key.to_string(),
            expected: shape.to_vec(),
            found: t.shape.clone(),
        });
    }
    Ok(())
}

const PAD1: [usize; 4] = [1, 1, 1, 1];
const PAD0: [usize; 4] = [0, 0, 0, 0];

struct Res<B: Backend> {
    norm0: B::Tensor,
    conv0: Conv<B>,
    norm1: B::Tensor,
    conv1: Conv<B>,
    shortcut: Option<Conv<B>>,
}

impl<B: Backend> Res<B> {
    fn load(be: &B, src: &dyn WeightSource, key: &str, a: usize, b: usize) -> Result<Self> {
        let shortcut = if a != b {
            Some(Conv::load(be, src, &format!("{key}.shortcut"), a, b, 1, true)?)
        } else {
            None
        };
        Ok(Res {
            norm0: expect_numel(src, &format!("{key}.residual.0.gamma"), &[a])?.upload_f32(be)?,
            conv0: Conv::load(be, src, &format!("{key}.residual.2"), a, b, 3, true)?,
            norm1: expect_numel(src, &format!("{key}.residual.3.gamma"), &[b])?.upload_f32(be)?,
            conv1: Conv::load(be, src, &format!("{key}.residual.6"), b, b, 3, true)?,
            shortcut,
        })
    }

    fn run(&self, be: &B, x: &B::Tensor) -> Result<B::Tensor> {
        let h = be.channel_rms_norm(x, &self.norm0, true)?;
        let h = self.conv0.run(be, &h, 1, PAD1)?;
        let h = be.channel_rms_norm(&h, &self.norm1, true)?;
        let h = self.conv1.run(be, &h, 1, PAD1)?;
        let s = match &self.shortcut {
            Some(c) => c.run(be, x, 1, PAD0)?,
            None => x.clone(),
        };
        Ok(be.binary(&h, &s, Binary::Add)?)
    }
}

struct Attn<B: Backend> {
    norm: B::Tensor,
    qkv: Conv<B>,
    proj: Conv<B>,
    c: usize,
}

impl<B: Backend> Attn<B> {
    fn load(be: &B, src: &dyn WeightSource, key: &str, c: usize) -> Result<Self> {
        Ok(Attn {
            norm: expect_numel(src, &format!("{key}.norm.gamma"), &[c])?.upload_f32(be)?,
            qkv: Conv::load(be, src, &format!("{key}.to_qkv"), c, 3 * c, 1, false)?,
            proj: Conv::load(be, src, &format!("{key}.proj"), c, c, 1, false)?,
            c,
        })
    }

    fn run(&self, be: &B, x: &B::Tensor) -> Result<B::Tensor> {
        let s = x.shape().to_vec();
        let (b, c, p) = (s[0], self.c, s[2] * s[3]);
        let n = be.channel_rms_norm(x, &self.norm, false)?;
        let qkv = self.qkv.run(be, &n, 1, PAD0)?.reshape(&[b, 3 * c, p])?;
        let part = |i: usize| -> Result<B::Tensor> {
            let t = be.slice(&qkv, 1, i * c, (i + 1) * c)?;
            Ok(be.permute(&t, &[0, 2, 1])?.reshape(&[b, p, 1, c])?)
        };
        let (q, k, v) = (part(0)?, part(1)?, part(2)?);
        let a = be.attention(&q, &k, &v, 1.0 / (c as f32).sqrt())?.reshape(&[b, p, c])?;
        let a = be.permute(&a, &[0, 2, 1])?.reshape(&s)?;
        let o = self.proj.run(be, &a, 1, PAD0)?;
        Ok(be.binary(&o, x, Binary::Add)?)
    }
}

enum Layer<B: Backend> {
    Res(Res<B>),
    Down(Conv<B>),
    Up(Conv<B>),
}

impl<B: Backend> Layer<B> {
    fn run(&self, be: &B, x: &B::Tensor) -> Result<B::Tensor> {
        match self {
            Layer::Res(r) => r.run(be, x),
            Layer::Down(c) => c.run(be, x, 2, [0, 1, 0, 1]),
            Layer::Up(c) => {
                let u = be.upsample_nearest2(x)?;
                c.run(be, &u, 1, PAD1)
            }
        }
    }
}

struct Middle<B: Backend> {
    res0: Res<B>,
    attn: Attn<B>,
    res1: Res<B>,
}

impl<B: Backend> Middle<B> {
    fn load(be: &B, src: &dyn WeightSource, key: &str, c: usize) -> Result<Self> {
        Ok(Middle {
            res0: Res::load(be, src, &format!("{key}.0"), c, c)?,
            attn: Attn::load(be, src, &format!("{key}.1"), c)?,
            res1: Res::load(be, src, &format!("{key}.2"), c, c)?,
        })
    }
    fn run(&self, be: &B, x: &B::Tensor) -> Result<B::Tensor> {
        let x = self.res0.run(be, x)?;
        let x = self.attn.run(be, &x)?;
        self.res1.run(be, &x)
    }
}

/// Encoder half: frames `[B, 3, H, W]` -> normalized latents `[B, z, H/8, W/8]`.
pub struct Encoder<B: Backend> {
    conv_in: Conv<B>,
    layers: Vec<Layer<B>>,
    middle: Middle<B>,
    head_norm: B::Tensor,
    head_conv: Conv<B>,
    /// `conv1` restricted to the mean channels, with the latent normalization folded in.
    quant: Conv<B>,
}

/// Decoder half: normalized latents `[B, z, h, w]` -> `[B, 3, 8h, 8w]` (not clamped).
pub struct Decoder<B: Backend> {
    post_quant: Conv<B>,
    conv_in: Conv<B>,
    middle: Middle<B>,
    layers: Vec<Layer<B>>,
    head_norm: B::Tensor,
    head_conv: Conv<B>,
}

fn chunk_frames<B: Backend>(
    be: &B,
    x: &B::Tensor,
    batch: usize,
    f: impl Fn(&B::Tensor) -> Result<B::Tensor>,
) -> Result<B::Tensor> {
    let n = x.shape()[0];
    if batch == 0 || batch >= n {
        return f(x);
    }
    let mut outs = Vec::new();
    let mut s = 0;
    while s < n {
        let e = (s + batch).min(n);
        outs.push(f(&be.slice(x, 0, s, e)?)?);
        s = e;
    }
    let refs: Vec<&B::Tensor> = outs.iter().collect();
    Ok(be.concat(&refs, 0)?)
}

impl<B: Backend> Encoder<B> {
    /// Load from a source whose keys start at `encoder.` / `conv1.` (the VAE's `model.` scope).
    pub fn load(be: &B, src: &dyn WeightSource, cfg: &VaeConfig) -> Result<Self> {
        let c = cfg.dim;
        let e = Prefixed {
            inner: src,
            prefix: "encoder.".into(),
        };
        let mut dims = vec![c];
        dims.extend(cfg.dim_mult.iter().map(|m| m * c));
        let mut layers = Vec::new();
        let mut idx = 0;
        for i in 0..cfg.dim_mult.len() {
            let (mut a, b) = (dims[i], dims[i + 1]);
            for _ in 0..cfg.num_res_blocks {
                layers.push(Layer::Res(Res::load(be, &e, &format!("downsamples.{idx}"), a, b)?));
                a = b;
                idx += 1;
            }
            if i + 1 != cfg.dim_mult.len() {
                layers.push(Layer::Down(Conv::load(
                    be,
                    &e,
                    &format!("downsamples.{idx}.resample.1"),
                    b,
                    b,
                    3,
                    false,
                )?));
                idx += 1;
            }
        }
        let top = *dims.last().unwrap();
        let z2 = 2 * cfg.z_dim;
        // conv1 (1x1, 2z -> 2z): keep the mean half and fold (mu - mean) / std into it.
        let w = expect(src, "conv1.weight", &[z2, z2, 1, 1, 1])?.to_f32();
        let b = expect(src, "conv1.bias", &[z2])?.to_f32();
        let (mean, std) = latent_stats(cfg.z_dim)?;
        let mut qw = vec![0f32; cfg.z_dim * z2];
        let mut qb = vec![0f32; cfg.z_dim];
        for o in 0..cfg.z_dim {
            for i in 0..z2 {
                qw[o * z2 + i] = w[o * z2 + i] / std[o];
            }
            qb[o] = (b[o] - mean[o]) / std[o];
        }
        Ok(Encoder {
            conv_in: Conv::load(be, &e, "conv1", 3, c, 3, true)?,
            layers,
            middle: Middle::load(be, &e, "middle", top)?,
            head_norm: expect_numel(&e, "head.0.gamma", &[top])?.upload_f32(be)?,
            head_conv: Conv::load(be, &e, "head.2", top, z2, 3, true)?,
            quant: Conv::from_host(
                be,
                &HostTensor::from_f32(vec![cfg.z_dim, z2, 1, 1], &qw),
                &HostTensor::from_f32(vec![cfg.z_dim], &qb),
            )?,
        })
    }

    /// Encode `x` [B, 3, H, W], at most `frame_batch` frames at a time (0: all at once).
    pub fn encode(&self, be: &B, x: &B::Tensor, frame_batch: usize) -> Result<B::Tensor> {
        chunk_frames(be, x, frame_batch, |x| {
            let mut h = self.conv_in.run(be, x, 1, PAD1)?;
            for l in &self.layers {
                h = l.run(be, &h)?;
            }
            h = self.middle.run(be, &h)?;
            h = be.channel_rms_norm(&h, &self.head_norm, true)?;
            h = self.head_conv.run(be, &h, 1, PAD1)?;
            self.quant.run(be, &h, 1, PAD0)
        })
    }
}

fn latent_stats(z: usize) -> Result<(&'static [f32], &'static [f32])> {
    if z != 16 {
        return Err(ModelError::Config(format!(
            "VAE z_dim {z}: only the Wan latent statistics (z_dim 16) are known"
        )));
    }
    Ok((&LATENTS_MEAN, &LATENTS_STD))
}

impl<B: Backend> Decoder<B> {
    /// Load from a source whose keys start at `decoder.` / `conv2.`.
    pub fn load(be: &B, src: &dyn WeightSource, cfg: &VaeConfig) -> Result<Self> {
        let c = cfg.dim;
        let z = cfg.z_dim;
        let d = Prefixed {
            inner: src,
            prefix: "decoder.".into(),
        };
        let n = cfg.dim_mult.len();
        let mut dims = vec![cfg.dim_mult[n - 1] * c];
        dims.extend(cfg.dim_mult.iter().rev().map(|m| m * c));
        let mut layers = Vec::new();
        let mut idx = 0;
        for i in 0..n {
            let mut a = dims[i];
            let b = dims[i + 1];
            if i > 0 {
                a /= 2;
            }
            for _ in 0..=cfg.num_res_blocks {
                layers.push(Layer::Res(Res::load(be, &d, &format!("upsamples.{idx}"), a, b)?));
                a = b;
                idx += 1;
            }
            if i + 1 != n {
                layers.push(Layer::Up(Conv::load(
                    be,
                    &d,
                    &format!("upsamples.{idx}.resample.1"),
                    b,
                    b / 2,
                    3,
                    false,
                )?));
                idx += 1;
            }
        }
        // conv2 (1x1, z -> z) with z * std + mean folded in.
        let w = expect(src, "conv2.weight", &[z, z, 1, 1, 1])?.to_f32();
        let b = expect(src, "conv2.bias", &[z])?.to_f32();
        let (mean, std) = latent_stats(z)?;
        let mut pw = vec![0f32; z * z];
        let mut pb = vec![0f32; z];
        for o in 0..z {
            let mut acc = b[o] as f64;
            for i in 0..z {
                pw[o * z + i] = w[o * z + i] * std[i];
                acc += w[o * z + i] as f64 * mean[i] as f64;
            }
            pb[o] = acc as f32;
        }
        let last = *dims.last().unwrap();
        Ok(Decoder {
            post_quant: Conv::from_host(
                be,
                &HostTensor::from_f32(vec![z, z, 1, 1], &pw),
                &HostTensor::from_f32(vec![z], &pb),
            )?,
            conv_in: Conv::load(be, &d, "conv1", z, dims[0], 3, true)?,
            middle: Middle::load(be, &d, "middle", dims[0])?,
            layers,
            head_norm: expect_numel(&d, "head.0.gamma", &[last])?.upload_f32(be)?,
            head_conv: Conv::load(be, &d, "head.2", last, 3, 3, true)?,
        })
    }

    /// Decode `z` [B, z_dim, h, w], at most `frame_batch` frames at a time (0: all at once).
    pub fn decode(&self, be: &B, z: &B::Tensor, frame_batch: usize) -> Result<B::Tensor> {
        chunk_frames(be, z, frame_batch, |z| {
            let mut h = self.post_quant.run(be, z, 1, PAD0)?;
            h = self.conv_in.run(be, &h, 1, PAD1)?;
            h = self.middle.run(be, &h)?;
            for l in &self.layers {
                h = l.run(be, &h)?;
            }
            h = be.channel_rms_norm(&h, &self.head_norm, true)?;
            self.head_conv.run(be, &h, 1, PAD1)
        })
    }
}

/// A full VAE (both halves).
pub struct Vae<B: Backend> {
    pub encoder: Encoder<B>,
    pub decoder: Decoder<B>,
}

impl<B: Backend> Vae<B> {
    pub fn load(be: &B, src: &dyn WeightSource, cfg: &VaeConfig) -> Result<Self> {
        Ok(Vae {
            encoder: Encoder::load(be, src, cfg)?,
            decoder: Decoder::load(be, src, cfg)?,
        })
    }
}
