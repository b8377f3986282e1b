//! The Wan VAE run per frame (frames as the batch axis): every causal 3D convolution reduces
//! to its last temporal slice, so the whole network is 2D (docs/model.md §3).

use tc3r_gpu::{Backend, Binary, DType, TensorLike};

use crate::error::{ModelError, Result};
use tc3r_weights::RawTensor;

use crate::source::{expect, expect_numel, Upload, VarBuilder, WeightSource};
use crate::tally::{RunShape, Tally};

/// The fixed Wan latent statistics.
pub use crate::checkpoint::config::{WAN_LATENTS_MEAN as LATENTS_MEAN, WAN_LATENTS_STD as LATENTS_STD};

/// VAE sizes: the one definition, resolved by the planner of [`crate::checkpoint`] (the same for
/// all three VAEs).
pub use crate::checkpoint::VaeConfig;

struct Conv<B: Backend> {
    w: B::Tensor,
    b: B::Tensor,
}

/// What a stored convolution is: `cin` -> `cout` channels, a `k` x `k` kernel run at one
/// `stride` (the backend may lay the weight out for it), and whether it is stored as a causal
/// 3D kernel (of which the last temporal slice is used) or as a 2D one.
#[derive(Clone, Copy)]
struct ConvShape {
    cin: usize,
    cout: usize,
    k: usize,
    stride: usize,
    causal: bool,
}

impl ConvShape {
    /// A causal 3D kernel run at stride 1.
    fn causal(cin: usize, cout: usize, k: usize) -> Self {
        ConvShape {
            cin,
            cout,
            k,
            stride: 1,
            causal: true,
        }
    }

    /// A plain 2D kernel.
    fn plain(cin: usize, cout: usize, k: usize, stride: usize) -> Self {
        ConvShape {
            cin,
            cout,
            k,
            stride,
            causal: false,
        }
    }
}

impl<B: Backend> Conv<B> {
    fn load(be: &B, src: &dyn WeightSource, key: &str, shape: ConvShape) -> Result<Self> {
        let ConvShape {
            cin,
            cout,
            k,
            stride,
            causal,
        } = shape;
        let w = src.tensor(&format!("{key}.weight"))?;
        let w = if causal {
            let kt = if k == 1 { 1 } else { 3 };
            check(&format!("{key}.weight"), &w, &[cout, cin, kt, k, k])?;
            w.causal_last_slice()?
        } else {
            check(&format!("{key}.weight"), &w, &[cout, cin, k, k])?;
            w
        };
        let b = expect(src, &format!("{key}.bias"), &[cout])?;
        Self::from_host(be, &w, &b, stride)
    }

    fn from_host(be: &B, w: &RawTensor<'_>, b: &RawTensor<'_>, stride: usize) -> Result<Self> {
        Ok(Conv {
            w: be.upload_conv2d_weight(&w.shape, w.dtype, &w.bytes, stride)?,
            b: b.upload_f32(be)?,
        })
    }

    fn run(&self, be: &B, x: &B::Tensor, stride: usize, pad: [usize; 4]) -> Result<B::Tensor> {
        Ok(be.conv2d(x, &self.w, Some(&self.b), stride, pad)?)
    }
}

fn check(key: &str, t: &RawTensor<'_>, shape: &[usize]) -> Result<()> {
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
            Some(Conv::load(
                be,
                src,
                &format!("{key}.shortcut"),
                ConvShape::causal(a, b, 1),
            )?)
        } else {
            None
        };
        Ok(Res {
            norm0: expect_numel(src, &format!("{key}.residual.0.gamma"), &[a])?.upload_f32(be)?,
            conv0: Conv::load(be, src, &format!("{key}.residual.2"), ConvShape::causal(a, b, 3))?,
            norm1: expect_numel(src, &format!("{key}.residual.3.gamma"), &[b])?.upload_f32(be)?,
            conv1: Conv::load(be, src, &format!("{key}.residual.6"), ConvShape::causal(b, b, 3))?,
            shortcut,
        })
    }

    /// Consumes `x`; at most three activations are alive at once (see [`plan_res`]).
    fn run(&self, be: &B, x: B::Tensor) -> Result<B::Tensor> {
        let n0 = be.channel_rms_norm(&x, &self.norm0, true)?;
        let s = match &self.shortcut {
            Some(c) => {
                let s = c.run(be, &x, 1, PAD0)?;
                drop(x);
                s
            }
            None => x,
        };
        let c0 = self.conv0.run(be, &n0, 1, PAD1)?;
        drop(n0);
        let n1 = be.channel_rms_norm(&c0, &self.norm1, true)?;
        drop(c0);
        let c1 = self.conv1.run(be, &n1, 1, PAD1)?;
        drop(n1);
        Ok(be.binary(&c1, &s, Binary::Add)?)
    }
}

/// [`Res::run`]'s allocations on `x` (`x_bytes`, `a` channels, consumed) for `fb` frames of `p`
/// pixels; returns the output's bytes.
fn plan_res(t: &mut Tally, x_bytes: u64, fb: usize, a: usize, b: usize, p: usize, lim: u64) -> u64 {
    let n0 = t.alloc(fb * a * p);
    t.channel_rms_norm_scratch(&[fb, a, p, 1], lim);
    let s = if a != b {
        let s = t.alloc(fb * b * p);
        t.free(x_bytes);
        s
    } else {
        x_bytes
    };
    let c0 = t.alloc(fb * b * p);
    t.free(n0);
    let n1 = t.alloc(fb * b * p);
    t.channel_rms_norm_scratch(&[fb, b, p, 1], lim);
    t.free(c0);
    let c1 = t.alloc(fb * b * p);
    t.free(n1);
    let out = t.alloc(fb * b * p);
    t.free(c1);
    t.free(s);
    out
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
            qkv: Conv::load(be, src, &format!("{key}.to_qkv"), ConvShape::plain(c, 3 * c, 1, 1))?,
            proj: Conv::load(be, src, &format!("{key}.proj"), ConvShape::plain(c, c, 1, 1))?,
            c,
        })
    }

    /// Consumes `x` (see [`plan_attn`]).
    fn run(&self, be: &B, x: B::Tensor) -> Result<B::Tensor> {
        let s = x.shape().to_vec();
        let (b, c, p) = (s[0], self.c, s[2] * s[3]);
        let n = be.channel_rms_norm(&x, &self.norm, false)?;
        let qkv = self.qkv.run(be, &n, 1, PAD0)?.reshape(&[b, 3 * c, p])?;
        drop(n);
        let part = |i: usize| -> Result<B::Tensor> {
            let t = be.slice(&qkv, 1, i * c, (i + 1) * c)?;
            Ok(be.permute(&t, &[0, 2, 1])?.reshape(&[b, p, 1, c])?)
        };
        let (q, k, v) = (part(0)?, part(1)?, part(2)?);
        drop(qkv);
        let a = be.attention(&q, &k, &v, 1.0 / (c as f32).sqrt())?.reshape(&[b, p, c])?;
        drop((q, k, v));
        let ap = be.permute(&a, &[0, 2, 1])?.reshape(&s)?;
        drop(a);
        let o = self.proj.run(be, &ap, 1, PAD0)?;
        drop(ap);
        Ok(be.binary(&o, &x, Binary::Add)?)
    }
}

/// [`Attn::run`]'s allocations on `x` (`x_bytes`, consumed).
fn plan_attn(t: &mut Tally, x_bytes: u64, fb: usize, c: usize, p: usize, lim: u64) -> u64 {
    let e = fb * c * p;
    let n = t.alloc(e);
    t.channel_rms_norm_scratch(&[fb, c, p, 1], lim);
    let qkv = t.alloc(3 * e);
    t.free(n);
    let mut qkv_parts = [0u64; 3];
    for q in qkv_parts.iter_mut() {
        let s = t.alloc(e);
        *q = t.alloc(e);
        t.free(s);
    }
    t.free(qkv);
    let a = t.alloc(e);
    let q = [fb, p, 1, c];
    t.attention_scratch(&q, &q, &q, [DType::F32; 2], lim);
    for q in qkv_parts {
        t.free(q);
    }
    let ap = t.alloc(e);
    t.free(a);
    let o = t.alloc(e);
    t.free(ap);
    let out = t.alloc(e);
    t.free(o);
    t.free(x_bytes);
    out
}

enum Layer<B: Backend> {
    Res(Res<B>),
    Down(Conv<B>),
    Up(Conv<B>),
}

impl<B: Backend> Layer<B> {
    /// Consumes `x`.
    fn run(&self, be: &B, x: B::Tensor) -> Result<B::Tensor> {
        match self {
            Layer::Res(r) => r.run(be, x),
            Layer::Down(c) => c.run(be, &x, 2, [0, 1, 0, 1]),
            Layer::Up(c) => {
                let u = be.upsample_nearest2(&x)?;
                drop(x);
                c.run(be, &u, 1, PAD1)
            }
        }
    }
}

/// The layer sequence of a VAE half, shared by loading and memory planning.
#[derive(Clone, Copy, Debug, PartialEq)]
enum Spec {
    /// Residual block from `a` to `b` channels.
    Res(usize, usize),
    /// Stride-2 3x3 convolution keeping `c` channels (halves the size).
    Down(usize),
    /// Nearest x2 upsampling of `c` channels, then a 3x3 convolution to `c / 2`.
    Up(usize),
}

/// Channel widths of the encoder stages: `c, c*m0, c*m1, ...`.
fn encoder_specs(cfg: &VaeConfig) -> Vec<Spec> {
    let c = cfg.dim;
    let mut dims = vec![c];
    dims.extend(cfg.dim_mult.iter().map(|m| m * c));
    let mut specs = Vec::new();
    for i in 0..cfg.dim_mult.len() {
        let (mut a, b) = (dims[i], dims[i + 1]);
        for _ in 0..cfg.num_res_blocks {
            specs.push(Spec::Res(a, b));
            a = b;
        }
        if i + 1 != cfg.dim_mult.len() {
            specs.push(Spec::Down(b));
        }
    }
    specs
}

fn decoder_dims(cfg: &VaeConfig) -> Vec<usize> {
    let n = cfg.dim_mult.len();
    let mut dims = vec![cfg.dim_mult[n - 1] * cfg.dim];
    dims.extend(cfg.dim_mult.iter().rev().map(|m| m * cfg.dim));
    dims
}

fn decoder_specs(cfg: &VaeConfig) -> Vec<Spec> {
    let n = cfg.dim_mult.len();
    let dims = decoder_dims(cfg);
    let mut specs = Vec::new();
    for i in 0..n {
        let mut a = dims[i];
        let b = dims[i + 1];
        if i > 0 {
            a /= 2;
        }
        for _ in 0..=cfg.num_res_blocks {
            specs.push(Spec::Res(a, b));
            a = b;
        }
        if i + 1 != n {
            specs.push(Spec::Up(b));
        }
    }
    specs
}

/// A layer's allocations on `x` (`x_bytes`, consumed) for `fb` frames at `h` x `w`; returns the
/// output's bytes and size.
fn plan_layer(t: &mut Tally, spec: Spec, x_bytes: u64, fb: usize, h: usize, w: usize, lim: u64) -> (u64, usize, usize) {
    match spec {
        Spec::Res(a, b) => (plan_res(t, x_bytes, fb, a, b, h * w, lim), h, w),
        Spec::Down(c) => {
            let (ho, wo) = (h.saturating_sub(2) / 2 + 1, w.saturating_sub(2) / 2 + 1);
            let out = t.alloc(fb * c * ho * wo);
            t.free(x_bytes);
            (out, ho, wo)
        }
        Spec::Up(c) => {
            let u = t.alloc(fb * c * 4 * h * w);
            t.free(x_bytes);
            let out = t.alloc(fb * (c / 2) * 4 * h * w);
            t.free(u);
            (out, 2 * h, 2 * w)
        }
    }
}

fn plan_middle(t: &mut Tally, x_bytes: u64, fb: usize, c: usize, p: usize, lim: u64) -> u64 {
    let x = plan_res(t, x_bytes, fb, c, c, p, lim);
    let x = plan_attn(t, x, fb, c, p, lim);
    plan_res(t, x, fb, c, c, p, lim)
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
    fn run(&self, be: &B, x: B::Tensor) -> Result<B::Tensor> {
        let x = self.res0.run(be, x)?;
        let x = self.attn.run(be, x)?;
        self.res1.run(be, x)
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

/// Run `f` on at most `batch` frames of `x` at a time (0: all) and concatenate. `f` gets its
/// input by value: a copied chunk it may drop early, or (one pass) a share of `x`.
fn chunk_frames<B: Backend>(
    be: &B,
    x: &B::Tensor,
    batch: usize,
    f: impl Fn(B::Tensor) -> Result<B::Tensor>,
) -> Result<B::Tensor> {
    let n = x.shape()[0];
    if batch == 0 || batch >= n {
        return f(x.clone());
    }
    let mut outs = Vec::new();
    let mut s = 0;
    while s < n {
        let e = (s + batch).min(n);
        outs.push(f(be.slice(x, 0, s, e)?)?);
        s = e;
    }
    let refs: Vec<&B::Tensor> = outs.iter().collect();
    Ok(be.concat(&refs, 0)?)
}

/// Which half of the VAE a plan is for.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum VaeHalf {
    /// Frames [B, 3, H, W] -> latents [B, z, H/8, W/8].
    Encoder,
    /// Latents -> frames.
    Decoder,
}

/// The allocations of one pass of `pass.frames` frames at full resolution (model pixels):
/// an `owned_input` (its bytes, already counted) is dropped after the first convolution; the
/// caller's input otherwise stays. Returns the output's bytes (left alive).
fn plan_pass(t: &mut Tally, cfg: &VaeConfig, half: VaeHalf, owned_input: Option<u64>, pass: &RunShape) -> u64 {
    let &RunShape {
        frames: fb,
        height: h,
        width: w,
        max_binding: lim,
    } = pass;
    let drop_input = |t: &mut Tally| {
        if let Some(b) = owned_input {
            t.free(b)
        }
    };
    let f = cfg.factor();
    let z = cfg.z_dim;
    match half {
        VaeHalf::Encoder => {
            let mut x = t.alloc(fb * cfg.dim * h * w);
            drop_input(t);
            let (mut hh, mut ww) = (h, w);
            for spec in encoder_specs(cfg) {
                (x, hh, ww) = plan_layer(t, spec, x, fb, hh, ww, lim);
            }
            let top = cfg.dim * cfg.dim_mult.last().copied().unwrap_or(1);
            let p = hh * ww;
            x = plan_middle(t, x, fb, top, p, lim);
            let n = t.alloc(fb * top * p);
            t.channel_rms_norm_scratch(&[fb, top, p, 1], lim);
            t.free(x);
            let c = t.alloc(fb * 2 * z * p);
            t.free(n);
            let q = t.alloc(fb * z * p);
            t.free(c);
            q
        }
        VaeHalf::Decoder => {
            let (lh, lw) = (h / f, w / f);
            let dims = decoder_dims(cfg);
            let pq = t.alloc(fb * z * lh * lw);
            drop_input(t);
            let mut x = t.alloc(fb * dims[0] * lh * lw);
            t.free(pq);
            x = plan_middle(t, x, fb, dims[0], lh * lw, lim);
            let (mut hh, mut ww) = (lh, lw);
            for spec in decoder_specs(cfg) {
                (x, hh, ww) = plan_layer(t, spec, x, fb, hh, ww, lim);
            }
            let last = dims.last().copied().unwrap_or(cfg.dim);
            let n = t.alloc(fb * last * hh * ww);
            t.channel_rms_norm_scratch(&[fb, last, hh * ww, 1], lim);
            t.free(x);
            let out = t.alloc(fb * 3 * hh * ww);
            t.free(n);
            out
        }
    }
}

/// The allocations of [`Encoder::encode`] / [`Decoder::decode`] on a clip of `shape`,
/// `frame_batch` frames at a time (0: all), the input being counted and kept by the caller (ops
/// beyond the binding window take scratch tensors). Returns the output's bytes (left alive).
pub fn plan_vae(t: &mut Tally, cfg: &VaeConfig, half: VaeHalf, shape: &RunShape, frame_batch: usize) -> u64 {
    let &RunShape {
        frames,
        height: h,
        width: w,
        ..
    } = shape;
    if frame_batch == 0 || frame_batch >= frames {
        return plan_pass(t, cfg, half, None, shape);
    }
    let f = cfg.factor();
    let per_frame_in = match half {
        VaeHalf::Encoder => 3 * h * w,
        VaeHalf::Decoder => cfg.z_dim * (h / f) * (w / f),
    };
    let per_frame_out = match half {
        VaeHalf::Encoder => cfg.z_dim * (h / f) * (w / f),
        VaeHalf::Decoder => 3 * h * w,
    };
    let mut outs = Vec::new();
    let mut s = 0;
    while s < frames {
        let e = (s + frame_batch).min(frames);
        let chunk = t.alloc((e - s) * per_frame_in);
        outs.push(plan_pass(t, cfg, half, Some(chunk), &shape.with_frames(e - s)));
        s = e;
    }
    let out = t.alloc(frames * per_frame_out);
    for o in outs {
        t.free(o);
    }
    out
}

/// Peak bytes and the largest single tensor (unrounded bytes) of one pass of `fb` frames of
/// either half from nothing alive (its input chunk included): the working set a frame batch
/// adds on top of what the caller holds, on a device whose binding window is `max_binding` bytes.
pub fn pass_working_set<B: Backend>(
    cfg: &VaeConfig,
    half: VaeHalf,
    fb: usize,
    h: usize,
    w: usize,
    max_binding: u64,
) -> (u64, u64) {
    let mut t = Tally::new::<B>();
    let f = cfg.factor();
    let input = match half {
        VaeHalf::Encoder => t.alloc(fb * 3 * h * w),
        VaeHalf::Decoder => t.alloc(fb * cfg.z_dim * (h / f) * (w / f)),
    };
    let pass = RunShape {
        frames: fb,
        height: h,
        width: w,
        max_binding,
    };
    plan_pass(&mut t, cfg, half, Some(input), &pass);
    (t.peak(), t.largest())
}

impl<B: Backend> Encoder<B> {
    /// Load from a source whose keys start at `encoder.` / `conv1.` (the VAE's `model.` scope).
    pub fn load(be: &B, src: &dyn WeightSource, cfg: &VaeConfig) -> Result<Self> {
        let c = cfg.dim;
        let e = VarBuilder::new(src).pp("encoder");
        let mut layers = Vec::new();
        for (idx, spec) in encoder_specs(cfg).into_iter().enumerate() {
            layers.push(match spec {
                Spec::Res(a, b) => Layer::Res(Res::load(be, &e, &format!("downsamples.{idx}"), a, b)?),
                Spec::Down(b) | Spec::Up(b) => Layer::Down(Conv::load(
                    be,
                    &e,
                    &format!("downsamples.{idx}.resample.1"),
                    ConvShape::plain(b, b, 3, 2),
                )?),
            });
        }
        let top = c * cfg.dim_mult.last().copied().unwrap_or(1);
        let z2 = 2 * cfg.z_dim;
        // conv1 (1x1, 2z -> 2z): keep the mean half and fold (mu - mean) / std into it.
        let w = expect(src, "conv1.weight", &[z2, z2, 1, 1, 1])?.to_f32_vec()?;
        let b = expect(src, "conv1.bias", &[z2])?.to_f32_vec()?;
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
            conv_in: Conv::load(be, &e, "conv1", ConvShape::causal(3, c, 3))?,
            layers,
            middle: Middle::load(be, &e, "middle", top)?,
            head_norm: expect_numel(&e, "head.0.gamma", &[top])?.upload_f32(be)?,
            head_conv: Conv::load(be, &e, "head.2", ConvShape::causal(top, z2, 3))?,
            quant: Conv::from_host(
                be,
                &RawTensor::from_f32("quant_conv.weight", vec![cfg.z_dim, z2, 1, 1], &qw),
                &RawTensor::from_f32("quant_conv.bias", vec![cfg.z_dim], &qb),
                1,
            )?,
        })
    }

    /// Encode `x` [B, 3, H, W], at most `frame_batch` frames at a time (0: all at once).
    /// Memory: see [`plan_vae`].
    pub fn encode(&self, be: &B, x: &B::Tensor, frame_batch: usize) -> Result<B::Tensor> {
        chunk_frames(be, x, frame_batch, |x| {
            let mut h = self.conv_in.run(be, &x, 1, PAD1)?;
            drop(x);
            for l in &self.layers {
                h = l.run(be, h)?;
            }
            h = self.middle.run(be, h)?;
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
        let z = cfg.z_dim;
        let d = VarBuilder::new(src).pp("decoder");
        let dims = decoder_dims(cfg);
        let mut layers = Vec::new();
        for (idx, spec) in decoder_specs(cfg).into_iter().enumerate() {
            layers.push(match spec {
                Spec::Res(a, b) => Layer::Res(Res::load(be, &d, &format!("upsamples.{idx}"), a, b)?),
                Spec::Up(b) | Spec::Down(b) => Layer::Up(Conv::load(
                    be,
                    &d,
                    &format!("upsamples.{idx}.resample.1"),
                    ConvShape::plain(b, b / 2, 3, 1),
                )?),
            });
        }
        // conv2 (1x1, z -> z) with z * std + mean folded in.
        let w = expect(src, "conv2.weight", &[z, z, 1, 1, 1])?.to_f32_vec()?;
        let b = expect(src, "conv2.bias", &[z])?.to_f32_vec()?;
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
                &RawTensor::from_f32("post_quant_conv.weight", vec![z, z, 1, 1], &pw),
                &RawTensor::from_f32("post_quant_conv.bias", vec![z], &pb),
                1,
            )?,
            conv_in: Conv::load(be, &d, "conv1", ConvShape::causal(z, dims[0], 3))?,
            middle: Middle::load(be, &d, "middle", dims[0])?,
            layers,
            head_norm: expect_numel(&d, "head.0.gamma", &[last])?.upload_f32(be)?,
            head_conv: Conv::load(be, &d, "head.2", ConvShape::causal(last, 3, 3))?,
        })
    }

    /// Decode `z` [B, z_dim, h, w], at most `frame_batch` frames at a time (0: all at once).
    /// Memory: see [`plan_vae`].
    pub fn decode(&self, be: &B, z: &B::Tensor, frame_batch: usize) -> Result<B::Tensor> {
        chunk_frames(be, z, frame_batch, |z| {
            let mut h = self.post_quant.run(be, &z, 1, PAD0)?;
            drop(z);
            h = self.conv_in.run(be, &h, 1, PAD1)?;
            h = self.middle.run(be, h)?;
            for l in &self.layers {
                h = l.run(be, h)?;
            }
            h = be.channel_rms_norm(&h, &self.head_norm, true)?;
            self.head_conv.run(be, &h, 1, PAD1)
        })
    }
}

fn weight_class<B: Backend>(numel: usize, dtype: DType) -> u64 {
    B::tensor_bytes(numel, dtype)
}

/// Bytes a loaded conv run at stride 1 keeps: its weight `[cout, cin, k, k]` in the storage
/// dtype as backend `B` lays it out ([`Backend::conv2d_weight_numel`]: on wgpu a 3x3 weight blocked, its
/// `cout` padded to a multiple of 8), its bias f32.
fn conv_bytes<B: Backend>(cin: usize, cout: usize, k: usize, dtype: DType) -> u64 {
    conv_bytes_at::<B>(cin, cout, k, 1, dtype)
}

fn conv_bytes_at<B: Backend>(cin: usize, cout: usize, k: usize, stride: usize, dtype: DType) -> u64 {
    weight_class::<B>(B::conv2d_weight_numel(&[cout, cin, k, k], stride), dtype) + weight_class::<B>(cout, DType::F32)
}

fn res_bytes<B: Backend>(a: usize, b: usize, dtype: DType) -> u64 {
    let shortcut = if a != b { conv_bytes::<B>(a, b, 1, dtype) } else { 0 };
    weight_class::<B>(a, DType::F32)
        + conv_bytes::<B>(a, b, 3, dtype)
        + weight_class::<B>(b, DType::F32)
        + conv_bytes::<B>(b, b, 3, dtype)
        + shortcut
}

fn middle_bytes<B: Backend>(c: usize, dtype: DType) -> u64 {
    2 * res_bytes::<B>(c, c, dtype)
        + weight_class::<B>(c, DType::F32)
        + conv_bytes::<B>(c, 3 * c, 1, dtype)
        + conv_bytes::<B>(c, c, 1, dtype)
}

/// Bytes one loaded VAE half keeps on the device (as backend `B` counts them), its weights stored as
/// `dtype` (the folded 1x1 latent convolutions are f32), the 3x3 stride-1 ones in the wgpu
/// backend's blocked layout (output channels padded to a multiple of 8).
pub fn resident_bytes<B: Backend>(cfg: &VaeConfig, half: VaeHalf, dtype: DType) -> u64 {
    let c = cfg.dim;
    let z = cfg.z_dim;
    let f32 = |n: usize| weight_class::<B>(n, DType::F32);
    let layer = |s: Spec| match s {
        Spec::Res(a, b) => res_bytes::<B>(a, b, dtype),
        Spec::Down(b) => conv_bytes_at::<B>(b, b, 3, 2, dtype),
        Spec::Up(b) => conv_bytes::<B>(b, b / 2, 3, dtype),
    };
    match half {
        VaeHalf::Encoder => {
            let top = c * cfg.dim_mult.last().copied().unwrap_or(1);
            conv_bytes::<B>(3, c, 3, dtype)
                + encoder_specs(cfg).into_iter().map(layer).sum::<u64>()
                + middle_bytes::<B>(top, dtype)
                + f32(top)
                + conv_bytes::<B>(top, 2 * z, 3, dtype)
                + f32(z * 2 * z)
                + f32(z)
        }
        VaeHalf::Decoder => {
            let dims = decoder_dims(cfg);
            let last = dims.last().copied().unwrap_or(c);
            f32(z * z)
                + f32(z)
                + conv_bytes::<B>(z, dims[0], 3, dtype)
                + middle_bytes::<B>(dims[0], dtype)
                + decoder_specs(cfg).into_iter().map(layer).sum::<u64>()
                + f32(last)
                + conv_bytes::<B>(last, 3, 3, dtype)
        }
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
