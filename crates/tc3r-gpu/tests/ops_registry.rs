//! Op registry test (in the style of llama.cpp's test-backend-ops): every op of the
//! [`Backend`] trait runs on the wgpu backend and on the CPU reference with the same seeded
//! random inputs; the normalized error `max|a - b| / max(max|b|, 1e-6)` must stay within a
//! per-op tolerance.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use tc3r_gpu::cpu::CpuBackend;
use tc3r_gpu::gpu::{GpuBackend, GpuOptions, KernelFamily, Precision};
use tc3r_gpu::{Act, Backend, Binary, DType, TensorLike, Unary};

#[derive(Clone, Debug)]
enum Op {
    Linear { bias: bool, act: Act },
    LoraMerge { scale: f32 },
    LayerNorm { weight: bool, bias: bool },
    RmsNorm,
    LayerNormModulate,
    Modulate,
    GatedResidual,
    Unary(Unary),
    Binary(Binary),
    ChannelMean,
    Rope { theta: f32 },
    Rope2d { theta: f32 },
    Attention { scale: f32 },
    Patchify { frames: usize, h: usize, w: usize },
    Unpatchify { frames: usize, hp: usize, wp: usize },
    Conv2d { bias: bool, stride: usize, pad: [usize; 4] },
    ChannelRmsNorm { silu: bool },
    Upsample,
    ResizeBilinear { h: usize, w: usize },
    Permute(Vec<usize>),
    Slice { axis: usize, start: usize, end: usize },
    Concat { axis: usize },
    Timestep { t: f32, dim: usize },
}

impl Op {
    fn name(&self) -> &'static str {
        match self {
            Op::Linear { .. } => "linear",
            Op::LoraMerge { .. } => "lora_merge",
            Op::LayerNorm { .. } => "layer_norm",
            Op::RmsNorm => "rms_norm",
            Op::LayerNormModulate => "layer_norm_modulate",
            Op::Modulate => "modulate",
            Op::GatedResidual => "gated_residual",
            Op::Unary(_) => "unary",
            Op::Binary(_) => "binary",
            Op::ChannelMean => "channel_mean",
            Op::Rope { .. } => "rope3d",
            Op::Rope2d { .. } => "rope2d",
            Op::Attention { .. } => "attention",
            Op::Patchify { .. } => "patchify",
            Op::Unpatchify { .. } => "unpatchify",
            Op::Conv2d { .. } => "conv2d",
            Op::ChannelRmsNorm { .. } => "channel_rms_norm",
            Op::Upsample => "upsample_nearest2",
            Op::ResizeBilinear { .. } => "resize_bilinear",
            Op::Permute(_) => "permute",
            Op::Slice { .. } => "slice",
            Op::Concat { .. } => "concat",
            Op::Timestep { .. } => "timestep_embedding",
        }
    }
}

/// Every trait op; the test fails if one has no case.
const ALL_OPS: &[&str] = &[
    "linear",
    "lora_merge",
    "layer_norm",
    "rms_norm",
    "layer_norm_modulate",
    "modulate",
    "gated_residual",
    "unary",
    "binary",
    "channel_mean",
    "rope3d",
    "rope2d",
    "attention",
    "patchify",
    "unpatchify",
    "conv2d",
    "channel_rms_norm",
    "upsample_nearest2",
    "resize_bilinear",
    "permute",
    "slice",
    "concat",
    "timestep_embedding",
];

#[derive(Clone, Debug)]
enum Fill {
    /// Uniform in [-a, a].
    Uniform(f32),
    /// Integers in 0..n (RoPE positions).
    Int(u32),
}

#[derive(Clone, Debug)]
struct Input {
    shape: Vec<usize>,
    dtype: DType,
    fill: Fill,
}

fn inp(shape: &[usize]) -> Input {
    Input {
        shape: shape.to_vec(),
        dtype: DType::F32,
        fill: Fill::Uniform(1.0),
    }
}

fn winp(shape: &[usize], dtype: DType) -> Input {
    Input {
        shape: shape.to_vec(),
        dtype,
        fill: Fill::Uniform(0.5),
    }
}

struct Case {
    op: Op,
    inputs: Vec<Input>,
    tol: f32,
    label: String,
    /// conv2d: the weight (input 1) comes from `upload_conv2d_weight` (laid out once for its
    /// stride, blocked for 3x3 stride 1 on the GPU) instead of `upload_raw`.
    prepared: bool,
    /// The output dtype asked of linear_as, layer_norm_as, layer_norm_modulate_as and
    /// attention_as.
    out: DType,
}

fn case(op: Op, inputs: Vec<Input>, tol: f32) -> Case {
    Case {
        op,
        inputs,
        tol,
        label: String::new(),
        prepared: false,
        out: DType::F32,
    }
}

/// The stated error bound of f16 activation storage: one rounding to f16 of an output (at most
/// 2^-10 of the largest magnitude; both backends round the same f32 value to nearest even, so
/// they differ only where the f32 results fall on either side of a rounding boundary). An f16
/// input alone adds nothing: both sides widen the same halves exactly.
const F16_STORE_TOL: f32 = 2e-3;

/// `c` with its activation inputs `act` stored as f16 and its output as `out` (where the op
/// takes an output dtype; rms_norm and rope3d keep their input's).
fn f16_act(mut c: Case, act: &[usize], out: DType) -> Case {
    for &i in act {
        c.inputs[i].dtype = DType::F16;
    }
    c.out = out;
    // An f16 output is rounded once (copies and residual adds of f16 inputs are not).
    let rounds = !matches!(
        c.op,
        Op::Slice { .. } | Op::Concat { .. } | Op::Binary(_) | Op::GatedResidual
    );
    let stored = rounds && (out == DType::F16 || (matches!(c.op, Op::RmsNorm | Op::Rope { .. }) && act.contains(&0)));
    if stored {
        c.tol = c.tol.max(F16_STORE_TOL);
    }
    c.label = format!("f16 act{}", if out == DType::F16 { "->f16" } else { "" });
    c
}

/// The dtype the op must return for `c`.
fn expected_out(c: &Case) -> DType {
    match c.op {
        Op::Linear { .. } | Op::LayerNorm { .. } | Op::LayerNormModulate | Op::Attention { .. } => c.out,
        Op::RmsNorm | Op::Rope { .. } | Op::Slice { .. } | Op::Concat { .. } => c.inputs[0].dtype,
        Op::LoraMerge { .. } => c.inputs[0].dtype,
        _ => DType::F32,
    }
}

fn encode(dtype: DType, vals: &[f32]) -> Vec<u8> {
    tc3r_dtype::from_f32(dtype, vals).unwrap()
}

fn gen(rng: &mut ChaCha8Rng, i: &Input) -> Vec<u8> {
    let n: usize = i.shape.iter().product();
    let vals: Vec<f32> = (0..n)
        .map(|_| match i.fill {
            Fill::Uniform(a) => rng.gen_range(-a..=a),
            Fill::Int(k) => rng.gen_range(0..k) as f32,
        })
        .collect();
    encode(i.dtype, &vals)
}

fn run<B: Backend>(be: &B, c: &Case, data: &[Vec<u8>]) -> tc3r_gpu::Result<Vec<f32>> {
    let t: Vec<B::Tensor> = c
        .inputs
        .iter()
        .zip(data)
        .enumerate()
        .map(|(k, (i, d))| match c.op {
            Op::Conv2d { stride, .. } if c.prepared && k == 1 => be.upload_conv2d_weight(&i.shape, i.dtype, d, stride),
            _ => be.upload_raw(&i.shape, i.dtype, d),
        })
        .collect::<tc3r_gpu::Result<_>>()?;
    let out = match &c.op {
        Op::Linear { bias, act } => be.linear_as(&t[0], &t[1], if *bias { Some(&t[2]) } else { None }, *act, c.out)?,
        Op::LoraMerge { scale } => be.lora_merge(&t[0], &t[1], &t[2], *scale)?,
        Op::LayerNorm { weight, bias } => {
            let w = if *weight { Some(&t[1]) } else { None };
            let b = if *bias { Some(&t[1 + *weight as usize]) } else { None };
            be.layer_norm_as(&t[0], w, b, 1e-6, c.out)?
        }
        Op::RmsNorm => be.rms_norm(&t[0], &t[1], 1e-6)?,
        Op::LayerNormModulate => be.layer_norm_modulate_as(&t[0], &t[1], &t[2], 1e-6, c.out)?,
        Op::Modulate => be.modulate(&t[0], &t[1], &t[2])?,
        Op::GatedResidual => be.gated_residual(&t[0], &t[1], &t[2])?,
        Op::Unary(u) => be.unary(&t[0], *u)?,
        Op::Binary(b) => be.binary(&t[0], &t[1], *b)?,
        Op::ChannelMean => be.channel_mean(&t[0])?,
        Op::Rope { theta } => be.rope3d(&t[0], &t[1], *theta)?,
        Op::Rope2d { theta } => be.rope2d(&t[0], &t[1], *theta)?,
        Op::Attention { scale } => be.attention_as(&t[0], &t[1], &t[2], *scale, c.out)?,
        Op::Patchify { frames, h, w } => be.patchify(&t[0], *frames, *h, *w)?,
        Op::Unpatchify { frames, hp, wp } => be.unpatchify(&t[0], *frames, *hp, *wp)?,
        Op::Conv2d { bias, stride, pad } => {
            be.conv2d(&t[0], &t[1], if *bias { Some(&t[2]) } else { None }, *stride, *pad)?
        }
        Op::ChannelRmsNorm { silu } => be.channel_rms_norm(&t[0], &t[1], *silu)?,
        Op::Upsample => be.upsample_nearest2(&t[0])?,
        Op::ResizeBilinear { h, w } => be.resize_bilinear(&t[0], *h, *w)?,
        Op::Permute(p) => be.permute(&t[0], p)?,
        Op::Slice { axis, start, end } => be.slice(&t[0], *axis, *start, *end)?,
        Op::Concat { axis } => {
            let parts: Vec<&B::Tensor> = t.iter().collect();
            be.concat(&parts, *axis)?
        }
        Op::Timestep { t, dim } => be.timestep_embedding(*t, *dim)?,
    };
    assert_eq!(out.dtype(), expected_out(c), "{} {:?}: output dtype", be.name(), c.op);
    be.download(&out)
}

fn nerr(a: &[f32], b: &[f32]) -> f32 {
    if a.len() != b.len() {
        return f32::INFINITY;
    }
    let mut d = 0.0f32;
    let mut m = 0.0f32;
    for (x, y) in a.iter().zip(b) {
        let e = (x - y).abs();
        d = if e.is_nan() { f32::INFINITY } else { d.max(e) };
        m = m.max(y.abs());
    }
    d / m.max(1e-6)
}

fn linear(m: &[usize], k: usize, n: usize, dt: DType, bias: bool, act: Act) -> Case {
    let mut xs = m.to_vec();
    xs.push(k);
    let mut ins = vec![inp(&xs), winp(&[n, k], dt)];
    if bias {
        ins.push(inp(&[n]));
    }
    case(Op::Linear { bias, act }, ins, 1e-4)
}

#[allow(clippy::too_many_arguments)]
fn conv(
    b: usize,
    c: usize,
    hw: (usize, usize),
    o: usize,
    k: usize,
    stride: usize,
    pad: [usize; 4],
    dt: DType,
    bias: bool,
) -> Case {
    let mut ins = vec![inp(&[b, c, hw.0, hw.1]), winp(&[o, c, k, k], dt)];
    if bias {
        ins.push(inp(&[o]));
    }
    case(Op::Conv2d { bias, stride, pad }, ins, 1e-4)
}

/// A [`conv`] case with the weight from `upload_conv2d_weight` (see [`Case::prepared`]).
fn prepared(mut cs: Case) -> Case {
    cs.prepared = true;
    cs.label = "prepared".into();
    cs
}

fn attn(b: usize, nq: usize, nk: usize, h: usize, d: usize, dv: usize) -> Case {
    case(
        Op::Attention {
            scale: 1.0 / (d as f32).sqrt(),
        },
        vec![inp(&[b, nq, h, d]), inp(&[b, nk, h, d]), inp(&[b, nk, h, dv])],
        1e-4,
    )
}

/// LayerNorm of `x` with the optional affine vectors of its last axis.
fn layer_norm(x: &[usize], weight: bool, bias: bool) -> Case {
    let d = x.last().copied().unwrap_or(1);
    let mut ins = vec![inp(x)];
    ins.extend((0..weight as usize + bias as usize).map(|_| inp(&[d])));
    case(Op::LayerNorm { weight, bias }, ins, 1e-4)
}

/// A unary op over values in [-8, 8] (both tails of the activations).
fn unary(op: Unary) -> Case {
    let x = Input {
        shape: vec![1001],
        dtype: DType::F32,
        fill: Fill::Uniform(8.0),
    };
    case(Op::Unary(op), vec![x], 1e-5)
}

/// Channel RMS norm of `x` [B, C, H, W] with its gamma [C].
fn channel_rms_norm(x: &[usize], silu: bool) -> Case {
    case(Op::ChannelRmsNorm { silu }, vec![inp(x), inp(&[x[1]])], 1e-5)
}

fn slice(x: &[usize], axis: usize, start: usize, end: usize) -> Case {
    case(Op::Slice { axis, start, end }, vec![inp(x)], 1e-6)
}

fn rope(n: usize, h: usize, d: usize) -> Case {
    let pos = Input {
        shape: vec![n, 3],
        dtype: DType::F32,
        fill: Fill::Int(24),
    };
    case(Op::Rope { theta: 10000.0 }, vec![inp(&[n, h, d]), pos], 1e-4)
}

/// 2D RoPE of `n` tokens (positions 0..40, DA3's patch grid at 518) with frequency 100.
fn rope2d(n: usize, h: usize, d: usize) -> Case {
    let pos = Input {
        shape: vec![n, 2],
        dtype: DType::F32,
        fill: Fill::Int(40),
    };
    case(Op::Rope2d { theta: 100.0 }, vec![inp(&[n, h, d]), pos], 1e-5)
}

/// Bilinear resize with aligned corners of `x` [B, C, H, W] to `h x w`.
fn resize(x: &[usize], h: usize, w: usize) -> Case {
    case(Op::ResizeBilinear { h, w }, vec![inp(x)], 1e-6)
}

fn cases(rng: &mut ChaCha8Rng) -> Vec<Case> {
    use DType::{BF16, F16, F32};
    let mut v = vec![
        // linear: odd sizes, aligned sizes, activations, weight dtypes, leading dims, model shapes
        linear(&[37], 45, 29, F32, true, Act::None),
        linear(&[37], 45, 29, F32, false, Act::Gelu),
        linear(&[37], 45, 29, F32, true, Act::Silu),
        linear(&[64], 128, 96, F32, true, Act::None),
        linear(&[2, 5], 48, 40, F32, true, Act::Gelu),
        linear(&[1], 256, 1536, F32, true, Act::Silu),
        linear(&[24], 1536, 256, F32, true, Act::None),
        linear(&[37], 45, 29, F16, true, Act::None),
        linear(&[37], 45, 29, BF16, true, Act::Gelu),
        linear(&[33], 64, 70, F16, false, Act::None),
        linear(&[33], 64, 70, BF16, true, Act::Silu),
        linear(&[3], 7, 5, F16, true, Act::None),
        // enough 128 x 128 output tiles for the GPU family's large-tile GEMM (odd edges too)
        linear(&[2047], 37, 2049, F32, true, Act::Gelu),
        linear(&[2100], 24, 2050, BF16, false, Act::None),
        // lora merge, w in every dtype
        case(
            Op::LoraMerge { scale: 0.5 },
            vec![inp(&[29, 45]), inp(&[29, 4]), inp(&[4, 45])],
            1e-4,
        ),
        case(
            Op::LoraMerge { scale: 1.0 },
            vec![winp(&[64, 96], BF16), inp(&[64, 8]), inp(&[8, 96])],
            // stored as bf16: one rounding step apart at most (2^-7 of the largest value)
            8e-3,
        ),
        case(
            Op::LoraMerge { scale: 2.0 },
            vec![winp(&[40, 33], F16), inp(&[40, 3]), inp(&[3, 33])],
            // stored as f16: one rounding step apart at most (2^-10 of the largest value)
            1e-3,
        ),
        // lora merge, pairs in bf16/f16 as released (widened on the device), odd rank
        case(
            Op::LoraMerge { scale: 1.0 },
            vec![winp(&[72, 40], BF16), winp(&[72, 16], BF16), winp(&[16, 40], BF16)],
            8e-3,
        ),
        case(
            Op::LoraMerge { scale: 1.0 },
            vec![inp(&[24, 56]), winp(&[24, 5], BF16), winp(&[5, 56], F16)],
            1e-4,
        ),
        case(
            Op::LoraMerge { scale: 0.25 },
            vec![winp(&[33, 17], F16), winp(&[33, 64], F16), winp(&[64, 17], BF16)],
            1e-3,
        ),
        // norms: width-1536 rows as in the DiT, odd widths
        layer_norm(&[7, 1536], true, true),
        layer_norm(&[7, 1536], false, false),
        layer_norm(&[3, 37], true, false),
        layer_norm(&[2, 2, 45], false, true),
        case(Op::RmsNorm, vec![inp(&[5, 1536]), inp(&[1536])], 1e-4),
        case(Op::RmsNorm, vec![inp(&[3, 45]), inp(&[45])], 1e-4),
        case(
            Op::LayerNormModulate,
            vec![inp(&[6, 1536]), inp(&[1536]), inp(&[1536])],
            1e-4,
        ),
        case(Op::LayerNormModulate, vec![inp(&[4, 37]), inp(&[37]), inp(&[37])], 1e-4),
        case(Op::Modulate, vec![inp(&[5, 37]), inp(&[37]), inp(&[37])], 1e-5),
        case(Op::GatedResidual, vec![inp(&[5, 37]), inp(&[37]), inp(&[5, 37])], 1e-5),
        case(
            Op::GatedResidual,
            vec![inp(&[2, 3, 64]), inp(&[64]), inp(&[2, 3, 64])],
            1e-5,
        ),
        unary(Unary::Gelu),
        unary(Unary::Silu),
        unary(Unary::Sigmoid),
        unary(Unary::GeluErf),
        unary(Unary::Relu),
        unary(Unary::Exp),
        unary(Unary::ExpPlus1),
        case(Op::Binary(Binary::Add), vec![inp(&[3, 77]), inp(&[3, 77])], 1e-6),
        case(Op::Binary(Binary::Mul), vec![inp(&[3, 77]), inp(&[3, 77])], 1e-6),
        case(Op::ChannelMean, vec![inp(&[2, 5, 37])], 1e-5),
        case(Op::ChannelMean, vec![inp(&[1, 3, 60])], 1e-5),
        // rope: head dim 128 (44/42/42), 48, 24
        rope(12, 2, 128),
        rope(7, 3, 48),
        rope(5, 1, 24),
        // rope2d: DA3's head dim 64 (two halves of 16 pairs), the small goldens' 12, and 4
        rope2d(25, 16, 64),
        rope2d(7, 2, 12),
        rope2d(3, 1, 4),
        // bilinear, corners aligned: DPT's x2 fusion steps, to the image size, down, 1-pixel sides
        resize(&[1, 8, 2, 3], 4, 6),
        resize(&[1, 5, 4, 6], 8, 12),
        resize(&[2, 3, 32, 48], 56, 84),
        resize(&[1, 4, 9, 7], 5, 3),
        resize(&[1, 2, 1, 5], 3, 1),
        resize(&[1, 3, 6, 1], 1, 4),
        // attention: odd token counts, head dim 128, VAE mid-block (d = channels = 384 over 6x10)
        attn(1, 37, 29, 2, 64, 64),
        attn(2, 50, 70, 2, 128, 128),
        attn(1, 60, 60, 1, 384, 384),
        attn(1, 20, 33, 3, 45, 48),
        attn(1, 17, 5, 1, 32, 200),
        // patchify / unpatchify
        case(Op::Patchify { frames: 3, h: 6, w: 10 }, vec![inp(&[4, 3, 6, 10])], 1e-6),
        case(Op::Patchify { frames: 1, h: 2, w: 4 }, vec![inp(&[32, 1, 2, 4])], 1e-6),
        case(
            Op::Unpatchify {
                frames: 3,
                hp: 3,
                wp: 5,
            },
            vec![inp(&[45, 20])],
            1e-6,
        ),
        case(
            Op::Unpatchify {
                frames: 2,
                hp: 1,
                wp: 2,
            },
            vec![inp(&[4, 128])],
            1e-6,
        ),
        // conv2d: VAE shapes at 6x10, 1x1, stride-2 downsample with [0,1,0,1], odd channels, dtypes
        conv(1, 96, (6, 10), 96, 3, 1, [1, 1, 1, 1], F32, true),
        conv(1, 192, (6, 10), 192, 3, 1, [1, 1, 1, 1], F32, true),
        conv(1, 384, (6, 10), 384, 3, 1, [1, 1, 1, 1], F32, true),
        conv(1, 96, (6, 10), 192, 1, 1, [0; 4], F32, true),
        conv(1, 32, (6, 10), 32, 1, 1, [0; 4], F32, true),
        conv(1, 96, (6, 10), 96, 3, 2, [0, 1, 0, 1], F32, true),
        conv(1, 3, (6, 10), 96, 3, 1, [1, 1, 1, 1], F32, true),
        conv(1, 96, (6, 10), 3, 3, 1, [1, 1, 1, 1], F32, true),
        conv(2, 5, (7, 9), 7, 3, 1, [1, 1, 1, 1], F32, false),
        conv(1, 5, (7, 9), 7, 3, 2, [0, 1, 0, 1], F32, false),
        conv(1, 96, (6, 10), 96, 3, 1, [1, 1, 1, 1], F16, true),
        conv(1, 96, (6, 10), 96, 3, 1, [1, 1, 1, 1], BF16, true),
        conv(1, 9, (5, 6), 11, 1, 1, [0; 4], BF16, false),
        // 3x3 stride 1 with aligned vec4 input rows (X4: W % 4 == 0, left padding 1), the weight
        // blocked per call and once at upload (its dtype kept, O padded to 8)
        conv(1, 8, (6, 8), 8, 3, 1, [1, 1, 1, 1], F16, true),
        prepared(conv(1, 8, (6, 8), 8, 3, 1, [1, 1, 1, 1], F16, true)),
        conv(1, 7, (5, 12), 13, 3, 1, [1, 1, 1, 1], F32, false),
        prepared(conv(1, 7, (5, 12), 13, 3, 1, [1, 1, 1, 1], F32, false)),
        conv(2, 16, (4, 16), 24, 3, 1, [1, 1, 1, 1], BF16, true),
        prepared(conv(2, 16, (4, 16), 24, 3, 1, [1, 1, 1, 1], BF16, true)),
        // prepared weights on the other paths: no X4 (W 10, 9), odd O, bf16, stride 2 and 1x1
        // (stored as given)
        prepared(conv(1, 96, (6, 10), 96, 3, 1, [1, 1, 1, 1], F16, true)),
        prepared(conv(1, 96, (6, 10), 3, 3, 1, [1, 1, 1, 1], F32, true)),
        prepared(conv(2, 5, (7, 9), 7, 3, 1, [1, 1, 1, 1], BF16, false)),
        prepared(conv(1, 96, (6, 10), 96, 3, 2, [0, 1, 0, 1], F16, true)),
        prepared(conv(1, 9, (5, 6), 11, 1, 1, [0; 4], BF16, false)),
        // channel rms norm (+silu)
        channel_rms_norm(&[1, 96, 6, 10], false),
        channel_rms_norm(&[1, 384, 6, 10], true),
        channel_rms_norm(&[2, 5, 3, 7], true),
        // several images, pixels in whole vec4s (the V4 path), odd channels
        channel_rms_norm(&[3, 7, 4, 6], false),
        case(Op::Upsample, vec![inp(&[1, 3, 5, 7])], 1e-6),
        case(Op::Upsample, vec![inp(&[2, 4, 6, 10])], 1e-6),
        case(Op::Permute(vec![3, 1, 0, 2]), vec![inp(&[2, 3, 4, 5])], 1e-6),
        case(
            Op::Permute(vec![5, 4, 3, 2, 1, 0]),
            vec![inp(&[2, 3, 2, 2, 3, 2])],
            1e-6,
        ),
        case(Op::Permute(vec![1, 0]), vec![inp(&[37, 45])], 1e-6),
        slice(&[4, 37], 1, 5, 30),
        slice(&[3, 5, 7], 0, 1, 3),
        slice(&[2, 3, 32], 2, 0, 16),
        case(
            Op::Concat { axis: 1 },
            vec![inp(&[2, 3, 4]), inp(&[2, 5, 4]), inp(&[2, 1, 4])],
            1e-6,
        ),
        case(Op::Concat { axis: 0 }, vec![inp(&[3, 7]), inp(&[2, 7])], 1e-6),
        case(Op::Concat { axis: 2 }, vec![inp(&[2, 3, 4]), inp(&[2, 3, 5])], 1e-6),
        case(Op::Timestep { t: 4.96875, dim: 256 }, vec![], 1e-5),
        case(Op::Timestep { t: 50.0, dim: 32 }, vec![], 1e-4),
    ];
    // a few random shapes per run, from the seeded generator
    for _ in 0..3 {
        let (m, k, n) = (rng.gen_range(1..80), rng.gen_range(1..90), rng.gen_range(1..80));
        let dt = [F32, F16, BF16][rng.gen_range(0..3)];
        let mut c = linear(&[m], k, n, dt, rng.gen_bool(0.5), Act::None);
        c.label = "random".into();
        v.push(c);
    }
    for _ in 0..2 {
        let (cin, o) = (rng.gen_range(1..20), rng.gen_range(1..24));
        let (h, w) = (rng.gen_range(3..12), rng.gen_range(3..12));
        let (k, stride) = [(1, 1), (3, 1), (3, 2)][rng.gen_range(0..3)];
        let pad = if k == 1 {
            [0; 4]
        } else if stride == 2 {
            [0, 1, 0, 1]
        } else {
            [1; 4]
        };
        let mut c = conv(1, cin, (h, w), o, k, stride, pad, F32, true);
        c.label = "random".into();
        v.push(c);
    }
    for _ in 0..2 {
        let (nq, nk, h) = (rng.gen_range(1..70), rng.gen_range(1..70), rng.gen_range(1..3));
        let d = rng.gen_range(1..140);
        let mut c = attn(1, nq, nk, h, d, d);
        c.label = "random".into();
        v.push(c);
    }
    for _ in 0..2 {
        let (r, d) = (rng.gen_range(1..9), rng.gen_range(1..300));
        let mut c = layer_norm(&[r, d], true, true);
        c.label = "random".into();
        v.push(c);
    }
    v.extend(f16_activation_cases());
    v
}

/// Activations stored as f16 (the DiT's token stream with `--activations f16`): every op that
/// reads or writes them, on the vector and scalar load paths and odd edges.
fn f16_activation_cases() -> Vec<Case> {
    use DType::{BF16, F16, F32};
    let lnm = |x: &[usize]| {
        let d = x[x.len() - 1];
        case(Op::LayerNormModulate, vec![inp(x), inp(&[d]), inp(&[d])], 1e-4)
    };
    vec![
        // linear: f16 x (vector path K % 8, K % 4 only, scalar path), f16 out, both
        f16_act(linear(&[37], 64, 30, F32, true, Act::None), &[0], F32),
        f16_act(linear(&[37], 44, 30, F32, true, Act::Gelu), &[0], F16),
        f16_act(linear(&[33], 45, 30, F16, false, Act::None), &[0], F16),
        f16_act(linear(&[2, 9], 64, 70, BF16, true, Act::Silu), &[], F16),
        f16_act(linear(&[65], 128, 96, BF16, true, Act::Gelu), &[0], F16),
        f16_act(linear(&[2047], 40, 2050, F32, true, Act::None), &[0], F16),
        // norms: f32 -> f16, f16 -> f16, f16 -> f32 (odd row counts, D below and above WG)
        f16_act(layer_norm(&[7, 48], true, true), &[], F16),
        f16_act(layer_norm(&[5, 1536], true, true), &[0], F16),
        f16_act(layer_norm(&[9, 30], false, false), &[0], F32),
        f16_act(lnm(&[11, 1536]), &[], F16),
        f16_act(lnm(&[3, 46]), &[0], F16),
        f16_act(case(Op::RmsNorm, vec![inp(&[13, 1536]), inp(&[1536])], 1e-4), &[0], F16),
        f16_act(case(Op::RmsNorm, vec![inp(&[6, 34]), inp(&[34])], 1e-4), &[0], F16),
        f16_act(rope(23, 3, 128), &[0], F16),
        f16_act(rope(9, 2, 24), &[0], F16),
        // attention: self (q, k, v f16), cross (q f16, k/v f32); d % 4 == 0 and not; f16 out
        f16_act(attn(1, 70, 90, 2, 128, 128), &[0, 1, 2], F32),
        f16_act(attn(1, 37, 45, 3, 22, 22), &[0, 1, 2], F32),
        f16_act(attn(2, 17, 9, 1, 16, 16), &[0], F32),
        f16_act(attn(1, 20, 64, 2, 32, 40), &[1, 2], F32),
        f16_act(attn(1, 70, 90, 2, 128, 128), &[0, 1, 2], F16),
        f16_act(attn(1, 37, 45, 3, 22, 22), &[0], F16),
        f16_act(attn(1, 20, 40, 1, 32, 200), &[0, 1, 2], F16),
        // the residual adds: b / y stored as f16, the output f32
        f16_act(
            case(Op::Binary(Binary::Add), vec![inp(&[3, 2001]), inp(&[3, 2001])], 1e-6),
            &[1],
            F32,
        ),
        f16_act(
            case(
                Op::GatedResidual,
                vec![inp(&[37, 48]), inp(&[48]), inp(&[37, 48])],
                1e-5,
            ),
            &[2],
            F32,
        ),
        // slice: rows, and an even range of the (even) last axis; concat likewise
        f16_act(slice(&[40, 96], 0, 7, 31), &[0], F16),
        f16_act(slice(&[6, 5, 20], 2, 4, 18), &[0], F16),
        f16_act(
            case(
                Op::Concat { axis: 0 },
                vec![inp(&[7, 48]), inp(&[9, 48]), inp(&[2, 48])],
                1e-6,
            ),
            &[0, 1, 2],
            F16,
        ),
        f16_act(
            case(Op::Concat { axis: 1 }, vec![inp(&[5, 20]), inp(&[5, 6])], 1e-6),
            &[0, 1],
            F16,
        ),
    ]
}

fn gpu() -> GpuBackend {
    GpuBackend::new(GpuOptions::default()).expect("a wgpu adapter (set TRACKCRAFT3R_ADAPTER to pick one)")
}

/// The device with a kernel family and precision forced.
fn forced(kernels: KernelFamily, precision: Precision) -> tc3r_gpu::Result<GpuBackend> {
    GpuBackend::new(GpuOptions {
        kernels,
        precision,
        ..Default::default()
    })
}

/// Every case on the device with its optional features (so the subgroup kernels where the
/// adapter has a fixed subgroup size, as lavapipe's 8).
#[test]
fn ops_registry() {
    let gpu = gpu();
    println!("features: {:?}", gpu.features());
    registry(&gpu, |_| true);
}

/// The kernels that have a subgroup variant, again with no optional features: the portable
/// entry points, which are what a device without subgroups runs.
#[test]
fn ops_registry_portable() {
    let gpu = GpuBackend::new(GpuOptions {
        no_optional_features: true,
        ..Default::default()
    })
    .expect("a wgpu adapter");
    assert_eq!(gpu.features().subgroup_size, None);
    registry(&gpu, |c| {
        matches!(c.op.name(), "linear" | "lora_merge" | "conv2d" | "attention")
    });
}

/// The GPU kernel family forced on this device (lavapipe in CI, whose own family is the CPU
/// one): its GEMM (linear layers, LoRA merges) and attention through workgroup-memory tiles,
/// and every other op, against the CPU reference.
#[test]
fn ops_registry_gpu_family() {
    let gpu = forced(KernelFamily::Gpu, Precision::Auto).expect("a wgpu adapter");
    assert_eq!(gpu.kernel_family(), KernelFamily::Gpu);
    registry(&gpu, |_| true);
}

/// f16 precision (the GPU family's tiled GEMM, convolution and attention with f16 operands and
/// f32 accumulation), forced on this device: every case against the CPU reference, within
/// [`F16_TOL`] for the ops it rounds and the usual tolerance for the rest. Where the device
/// lacks SHADER_F16, asking for f16 must fail with an error instead.
#[test]
fn ops_registry_f16_precision() {
    let be = match forced(KernelFamily::Gpu, Precision::F16) {
        Ok(be) => be,
        Err(e) => {
            let plain = gpu();
            assert!(!plain.features().shader_f16, "f16 refused on a device that has it: {e}");
            println!("no SHADER_F16 here, f16 refused: {e}");
            return;
        }
    };
    assert_eq!(be.precision(), Precision::F16);
    registry_tol(&be, |_| true, |c| if f16_op(c) { c.tol.max(F16_TOL) } else { c.tol });
}

/// The split paths at f16 precision: windows change which rows and keys a dispatch sees, not
/// the rounding.
#[test]
fn ops_registry_split_f16_precision() {
    let make = || forced(KernelFamily::Gpu, Precision::F16);
    if make().is_err() {
        return; // no SHADER_F16 (ops_registry_f16_precision checks the refusal)
    }
    split_registry_tol(
        || make().expect("a wgpu adapter with SHADER_F16"),
        |c| if f16_op(c) { c.tol.max(F16_TOL) } else { c.tol },
    );
}

/// The GPU family's tiled kernels are created without wgpu's bounds checks (trusted: every
/// index is guarded or proven in range); created with them, every registry case of their ops
/// gives the same bits, the edge shapes (odd sizes, partial tiles, split windows) included.
#[test]
fn trusted_kernels_equal_checked() {
    let make = |checked_shaders| {
        GpuBackend::new(GpuOptions {
            kernels: KernelFamily::Gpu,
            precision: Precision::F32,
            checked_shaders,
            ..Default::default()
        })
        .expect("a wgpu adapter")
    };
    let (trusted, checked) = (make(false), make(true));
    let mut rng = ChaCha8Rng::seed_from_u64(0x7c3a_2025);
    let mut n = 0;
    for c in cases(&mut rng) {
        let data: Vec<Vec<u8>> = c.inputs.iter().map(|inp| gen(&mut rng, inp)).collect();
        if !matches!(c.op.name(), "linear" | "lora_merge" | "conv2d" | "attention") {
            continue;
        }
        let (t, k) = (run(&trusted, &c, &data).unwrap(), run(&checked, &c, &data).unwrap());
        let bits = |v: &[f32]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
        assert!(
            bits(&t) == bits(&k),
            "{} {:?}: trusted and checked kernels differ",
            c.op.name(),
            c.op
        );
        n += 1;
    }
    assert!(n >= 20, "only {n} cases of the tiled ops");
}

/// The GPU family's two GEMM tilings (64 x 64, and 128 x 128 where there are enough tiles)
/// and the CPU family's register tiles all sum each output as one FMA chain in K order: a
/// linear layer gives the same bits on each (f32), the large tiles' edges included.
#[test]
fn gemm_tilings_give_the_same_bits() {
    let make = |kernels| forced(kernels, Precision::F32).expect("a wgpu adapter");
    let (cpu_f, gpu_f) = (make(KernelFamily::Cpu), make(KernelFamily::Gpu));
    let mut rng = ChaCha8Rng::seed_from_u64(0x6e33);
    for (m, k, n, large) in [(2047usize, 37usize, 2049usize, true), (300, 45, 70, false)] {
        let c = linear(&[m], k, n, DType::F32, true, Act::Gelu);
        let data: Vec<Vec<u8>> = c.inputs.iter().map(|inp| gen(&mut rng, inp)).collect();
        gpu_f.start_profile().unwrap();
        let g = run(&gpu_f, &c, &data).unwrap();
        let kernels: Vec<String> = gpu_f.take_profile().unwrap().into_iter().map(|k| k.kernel).collect();
        let want = if large { ":gemm_tiled128" } else { ":gemm_tiled" };
        assert!(
            kernels.iter().any(|k| k.ends_with(want)),
            "{m}x{n}: no {want} in {kernels:?}"
        );
        let r = run(&cpu_f, &c, &data).unwrap();
        let bits = |v: &[f32]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
        assert!(
            bits(&g) == bits(&r),
            "{m}x{k} * {k}x{n}: the GPU family's GEMM differs from the CPU family's"
        );
    }
}

/// Precision follows the family and the device unless an option or TRACKCRAFT3R_PRECISION
/// names one; f16 where it cannot run is an error.
#[test]
fn precision_by_family_and_device() {
    use wgpu::DeviceType::{Cpu, DiscreteGpu, IntegratedGpu};
    let (gpu_f, cpu_f) = (KernelFamily::Gpu, KernelFamily::Cpu);
    if std::env::var_os(tc3r_gpu::gpu::PRECISION_ENV).is_none() {
        for t in [DiscreteGpu, IntegratedGpu] {
            assert_eq!(Precision::Auto.resolve(gpu_f, t, true).unwrap(), Precision::F16);
            assert_eq!(Precision::Auto.resolve(gpu_f, t, false).unwrap(), Precision::F32);
            assert_eq!(Precision::Auto.resolve(cpu_f, t, true).unwrap(), Precision::F32);
        }
        // A CPU device's f16 is no faster: f32 there even with the GPU family forced.
        assert_eq!(Precision::Auto.resolve(gpu_f, Cpu, true).unwrap(), Precision::F32);
    }
    assert_eq!(
        Precision::F32.resolve(gpu_f, DiscreteGpu, true).unwrap(),
        Precision::F32
    );
    assert_eq!(Precision::F16.resolve(gpu_f, Cpu, true).unwrap(), Precision::F16);
    assert!(Precision::F16.resolve(gpu_f, DiscreteGpu, false).is_err());
    assert!(Precision::F16.resolve(cpu_f, DiscreteGpu, true).is_err());
    assert_eq!("F16".parse::<Precision>().unwrap(), Precision::F16);
    assert!("bf16".parse::<Precision>().is_err());
}

/// The family follows the device type unless an option or TRACKCRAFT3R_KERNELS names one.
#[test]
fn kernel_family_by_device_type_and_option() {
    use wgpu::DeviceType;
    if std::env::var_os(tc3r_gpu::gpu::KERNELS_ENV).is_none() {
        assert_eq!(KernelFamily::Auto.resolve(DeviceType::Cpu).unwrap(), KernelFamily::Cpu);
        for t in [
            DeviceType::DiscreteGpu,
            DeviceType::IntegratedGpu,
            DeviceType::VirtualGpu,
        ] {
            assert_eq!(KernelFamily::Auto.resolve(t).unwrap(), KernelFamily::Gpu);
        }
    }
    assert_eq!(
        KernelFamily::Cpu.resolve(DeviceType::DiscreteGpu).unwrap(),
        KernelFamily::Cpu
    );
    assert_eq!(KernelFamily::Gpu.resolve(DeviceType::Cpu).unwrap(), KernelFamily::Gpu);
}

/// Each family dispatches its own kernels for the ops it owns (so a family whose kernel
/// silently fell back to the other's would fail here, not only run slower).
#[test]
fn each_family_dispatches_its_kernels() {
    // Kernel names are `shader:entry` (`shader (f16):entry` for the f16 variants); the
    // families' entry points differ.
    let f16 = gpu().features().shader_f16;
    for (family, precision, gemm, attention, conv) in [
        (KernelFamily::Cpu, Precision::F32, ":gemm", ":attention", ":conv2d"),
        (
            KernelFamily::Gpu,
            Precision::F32,
            ":gemm_tiled",
            ":attention_tiled",
            ":conv2d_tiled",
        ),
        (
            KernelFamily::Gpu,
            Precision::F16,
            " (f16):gemm_tiled",
            " (f16):attention_tiled",
            " (f16):conv2d_tiled",
        ),
    ] {
        if precision == Precision::F16 && !f16 {
            continue;
        }
        let be = forced(family, precision).expect("a wgpu adapter");
        let x = be.upload(&[1, 40, 2, 32], &vec![0.5; 40 * 64]).unwrap();
        let w = be.upload(&[16, 32], &vec![0.25; 16 * 32]).unwrap();
        be.start_profile().unwrap();
        let y = be
            .linear(
                &tc3r_gpu::TensorLike::reshape(&x, &[80, 32]).unwrap(),
                &w,
                None,
                Act::None,
            )
            .unwrap();
        let o = be.attention(&x, &x, &x, 0.2).unwrap();
        // A 1x1 conv of ones over 40 channels of 0.5 sums to 20 at every pixel.
        let cw = be.upload(&[3, 40, 1, 1], &[1.0; 120]).unwrap();
        let c = be
            .conv2d(
                &tc3r_gpu::TensorLike::reshape(&x, &[1, 40, 8, 8]).unwrap(),
                &cw,
                None,
                1,
                [0; 4],
            )
            .unwrap();
        assert!(be.download(&c).unwrap().iter().all(|&e| (e - 20.0).abs() < 1e-4));
        // Every key equal: the output is v's row, whichever kernel ran.
        assert!(be.download(&o).unwrap().iter().all(|&e| (e - 0.5).abs() < 1e-6));
        assert!(be.download(&y).unwrap().iter().all(|&e| (e - 4.0).abs() < 1e-5));
        let kernels: Vec<String> = be.take_profile().unwrap().into_iter().map(|k| k.kernel).collect();
        for want in [gemm, attention, conv] {
            assert!(
                kernels.iter().any(|k| k.ends_with(want)),
                "{family:?} family, {precision:?}: no {want} among the dispatched kernels {kernels:?}"
            );
        }
    }
}

fn registry(gpu: &GpuBackend, keep: impl Fn(&Case) -> bool) {
    registry_tol(gpu, keep, |c| c.tol);
}

/// The stated error bound of f16 precision (`Precision::F16`): the largest error, relative to
/// the reference's largest magnitude, of a linear layer, convolution or attention whose
/// operands are rounded to f16 and accumulated in f32 (measured at most 3.5e-4 over the
/// registry's and the split registry's cases on lavapipe).
const F16_TOL: f32 = 2e-3;

/// The ops whose operands f16 precision rounds (the LoRA merge keeps f32).
fn f16_op(c: &Case) -> bool {
    matches!(c.op.name(), "linear" | "conv2d" | "attention")
}

/// The registry with each case's tolerance from `tol`.
fn registry_tol(gpu: &GpuBackend, keep: impl Fn(&Case) -> bool, tol: impl Fn(&Case) -> f32) {
    let seed = 0x7c3a_2025u64;
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let cases = cases(&mut rng);
    for name in ALL_OPS {
        assert!(
            cases.iter().any(|c| c.op.name() == *name),
            "op {name} has no registry case"
        );
    }
    let cpu = CpuBackend::new();
    println!(
        "registry: {} cases on {} vs cpu (seed {seed:#x})",
        cases.len(),
        gpu.name()
    );
    let mut failed = Vec::new();
    for (i, c) in cases.iter().enumerate() {
        // Inputs are drawn for every case, so a case's data does not depend on the filter.
        let data: Vec<Vec<u8>> = c.inputs.iter().map(|inp| gen(&mut rng, inp)).collect();
        if !keep(c) {
            continue;
        }
        let shapes: Vec<String> = c
            .inputs
            .iter()
            .map(|i| {
                format!(
                    "{:?}{}",
                    i.shape,
                    if i.dtype == DType::F32 {
                        String::new()
                    } else {
                        format!(":{:?}", i.dtype)
                    }
                )
            })
            .collect();
        let t0 = std::time::Instant::now();
        let g = run(gpu, c, &data);
        let tg = t0.elapsed();
        let r = run(&cpu, c, &data);
        let (status, err) = match (&g, &r) {
            (Ok(g), Ok(r)) => {
                let e = nerr(g, r);
                (if e <= tol(c) { "ok" } else { "FAIL" }, e)
            }
            _ => ("ERROR", f32::INFINITY),
        };
        println!(
            "[{i:3}] {:<20} {:<8} {:?} {:<58} err {err:9.2e} tol {:.0e} gpu {:6.1} ms  {status}",
            c.op.name(),
            c.label,
            c.op,
            shapes.join(" "),
            tol(c),
            tg.as_secs_f64() * 1e3
        );
        if let Err(e) = &g {
            println!("      gpu error: {e}");
        }
        if let Err(e) = &r {
            println!("      cpu error: {e}");
        }
        if status != "ok" {
            failed.push(i);
        }
    }
    assert!(failed.is_empty(), "failing cases: {failed:?}");
}

/// A weight blocked at upload reads back as given, and is refused where its layout does not fit
/// (another stride, a reshape, any other op) with a typed error.
#[test]
fn blocked_conv_weight_round_trip_and_misuse() {
    let be = gpu();
    let (o, c) = (11, 5);
    let vals: Vec<f32> = (0..o * c * 9).map(|i| i as f32 * 0.25 - 7.0).collect();
    for dt in [DType::F32, DType::F16, DType::BF16] {
        let bytes = encode(dt, &vals);
        let w = be.upload_conv2d_weight(&[o, c, 3, 3], dt, &bytes, 1).unwrap();
        assert!(w.is_conv3x3_blocked());
        assert_eq!(
            be.download(&w).unwrap(),
            tc3r_dtype::to_f32_vec(dt, &bytes).unwrap(),
            "{dt:?}"
        );
        let x = be.upload(&[1, c, 4, 4], &vec![1.0; c * 16]).unwrap();
        assert!(matches!(
            be.conv2d(&x, &w, None, 2, [0, 1, 0, 1]),
            Err(tc3r_gpu::Error::Invalid { op: "conv2d", .. })
        ));
        assert!(matches!(
            tc3r_gpu::TensorLike::reshape(&w, &[o, c * 9]),
            Err(tc3r_gpu::Error::Invalid { .. })
        ));
        let w2 = be
            .upload_conv2d_weight(&[9, 1, 3, 3], DType::F32, &encode(DType::F32, &[0.5; 81]), 1)
            .unwrap();
        assert!(matches!(
            be.unary(&w2, Unary::Silu),
            Err(tc3r_gpu::Error::Invalid { .. })
        ));
    }
    // Other strides and kernels are stored as given.
    let w = be
        .upload_conv2d_weight(&[4, 2, 3, 3], DType::F32, &encode(DType::F32, &[0.5; 72]), 2)
        .unwrap();
    assert!(!w.is_conv3x3_blocked());
    let cpu = CpuBackend::new();
    let w = cpu
        .upload_conv2d_weight(&[4, 2, 3, 3], DType::F32, &encode(DType::F32, &[0.5; 72]), 1)
        .unwrap();
    assert_eq!(cpu.download(&w).unwrap(), vec![0.5; 72]);
}

/// Binding window of the split-path registry: small enough that every case's activations
/// exceed it (its weights still fit).
const SPLIT_WINDOW: u64 = 8192;

/// Cases whose activations exceed [`SPLIT_WINDOW`], and whether the split result must equal
/// the unsplit one bit for bit (every split that keeps each output's summation order; split
/// keys in attention and input-channel slabs in conv2d reassociate sums).
fn split_cases() -> Vec<(Case, bool)> {
    use DType::{BF16, F16, F32};
    let mut v = vec![
        (linear(&[300], 40, 20, F32, true, Act::Gelu), true),
        (linear(&[7, 30], 64, 24, BF16, false, Act::None), true),
        (linear(&[130], 45, 29, F16, true, Act::Silu), true),
        (layer_norm(&[300, 37], true, true), true),
        (case(Op::RmsNorm, vec![inp(&[200, 45]), inp(&[45])], 1e-4), true),
        (
            case(
                Op::LayerNormModulate,
                vec![inp(&[100, 48]), inp(&[48]), inp(&[48])],
                1e-4,
            ),
            true,
        ),
        (
            case(Op::Modulate, vec![inp(&[300, 37]), inp(&[37]), inp(&[37])], 1e-5),
            true,
        ),
        (
            case(
                Op::GatedResidual,
                vec![inp(&[300, 37]), inp(&[37]), inp(&[300, 37])],
                1e-5,
            ),
            true,
        ),
        (case(Op::Unary(Unary::Gelu), vec![inp(&[5001])], 1e-5), true),
        (
            case(Op::Binary(Binary::Add), vec![inp(&[3, 2001]), inp(&[3, 2001])], 1e-6),
            true,
        ),
        (rope(200, 2, 24), true),
        (rope2d(300, 2, 12), true),
        (resize(&[20, 2, 8, 8], 16, 16), true),
        // queries split; keys split (merged by log-sum-exp); batched; dv over several chunks
        (attn(1, 100, 130, 2, 16, 16), false),
        (attn(2, 64, 64, 1, 32, 32), false),
        (attn(1, 40, 50, 1, 32, 200), false),
        (attn(1, 300, 20, 1, 8, 8), true),
        // conv2d: channel slabs (3x3 blocked per call and at upload, f16; 1x1; stride 2), image groups
        (conv(1, 12, (12, 20), 16, 3, 1, [1, 1, 1, 1], F32, true), false),
        (
            prepared(conv(1, 12, (12, 20), 16, 3, 1, [1, 1, 1, 1], F16, true)),
            false,
        ),
        (conv(2, 12, (12, 20), 13, 1, 1, [0; 4], F32, true), false),
        (conv(1, 12, (12, 20), 16, 3, 2, [0, 1, 0, 1], BF16, true), false),
        (conv(6, 4, (8, 12), 6, 3, 1, [1, 1, 1, 1], F32, true), true),
        // output slabs starting inside a block of 8 of the blocked 3x3 weight (o0 = 4)
        (conv(1, 4, (24, 20), 6, 3, 1, [1, 1, 1, 1], F32, true), true),
        (prepared(conv(1, 4, (24, 20), 6, 3, 1, [1, 1, 1, 1], BF16, true)), true),
        (channel_rms_norm(&[2, 12, 12, 20], true), true),
        (channel_rms_norm(&[12, 16, 3, 5], false), true),
        (case(Op::ChannelMean, vec![inp(&[2, 12, 240])], 1e-5), true),
        (case(Op::ChannelMean, vec![inp(&[6, 4, 96])], 1e-5), true),
        (case(Op::Upsample, vec![inp(&[2, 4, 12, 20])], 1e-6), true),
        (
            case(
                Op::Patchify {
                    frames: 3,
                    h: 12,
                    w: 20,
                },
                vec![inp(&[8, 3, 12, 20])],
                1e-6,
            ),
            true,
        ),
        (
            case(
                Op::Unpatchify {
                    frames: 3,
                    hp: 6,
                    wp: 10,
                },
                vec![inp(&[180, 32])],
                1e-6,
            ),
            true,
        ),
        (
            case(Op::Permute(vec![3, 1, 0, 2]), vec![inp(&[6, 8, 10, 12])], 1e-6),
            true,
        ),
        (slice(&[40, 100], 1, 5, 60), true),
        // activations stored as f16 under the same windows
        (f16_act(linear(&[300], 40, 20, F32, true, Act::Gelu), &[0], F16), true),
        (f16_act(linear(&[130], 45, 30, F16, true, Act::None), &[0], F32), true),
        (f16_act(layer_norm(&[300, 38], true, true), &[], F16), true),
        (
            f16_act(case(Op::RmsNorm, vec![inp(&[200, 46]), inp(&[46])], 1e-4), &[0], F16),
            true,
        ),
        (
            f16_act(
                case(
                    Op::LayerNormModulate,
                    vec![inp(&[100, 48]), inp(&[48]), inp(&[48])],
                    1e-4,
                ),
                &[0],
                F16,
            ),
            true,
        ),
        (f16_act(rope(200, 2, 24), &[0], F16), true),
        (f16_act(attn(1, 100, 260, 2, 16, 16), &[0, 1, 2], F32), false),
        (f16_act(attn(1, 300, 20, 1, 8, 8), &[0], F32), true),
        (f16_act(attn(1, 100, 260, 2, 16, 16), &[0, 1, 2], F16), false),
        (
            f16_act(
                case(
                    Op::GatedResidual,
                    vec![inp(&[300, 38]), inp(&[38]), inp(&[300, 38])],
                    1e-5,
                ),
                &[2],
                F32,
            ),
            true,
        ),
        (
            f16_act(
                case(Op::Binary(Binary::Add), vec![inp(&[3, 2002]), inp(&[3, 2002])], 1e-6),
                &[1],
                F32,
            ),
            true,
        ),
        (
            f16_act(
                case(Op::Concat { axis: 0 }, vec![inp(&[80, 100]), inp(&[70, 100])], 1e-6),
                &[0, 1],
                F16,
            ),
            true,
        ),
        (f16_act(slice(&[80, 100], 0, 5, 60), &[0], F16), true),
        (
            case(Op::Concat { axis: 1 }, vec![inp(&[20, 50]), inp(&[20, 70])], 1e-6),
            true,
        ),
    ];
    for (c, _) in v.iter_mut() {
        c.label = if c.label.is_empty() {
            "split".into()
        } else {
            format!("split {}", c.label)
        };
    }
    v
}

/// The split paths: under a binding window of [`SPLIT_WINDOW`] bytes every case runs in
/// more dispatches than without it (counted by the profiler), matches the CPU reference
/// within its tolerance, and matches the unsplit run (bit for bit where the split keeps the
/// summation order).
#[test]
fn ops_registry_split() {
    split_registry(gpu);
}

/// The split paths of the GPU kernel family, forced on this device: its tiled GEMM and
/// attention under the same windows and checks.
#[test]
fn ops_registry_split_gpu_family() {
    split_registry(|| {
        let be = forced(KernelFamily::Gpu, Precision::Auto).expect("a wgpu adapter");
        assert_eq!(be.kernel_family(), KernelFamily::Gpu);
        be
    });
}

fn split_registry(make: impl Fn() -> GpuBackend) {
    split_registry_tol(make, |c| c.tol);
}

fn split_registry_tol(make: impl Fn() -> GpuBackend, tol: impl Fn(&Case) -> f32) {
    let whole = make();
    let split = make().with_binding_limit(SPLIT_WINDOW);
    assert_eq!(split.max_binding_bytes(), SPLIT_WINDOW);
    let cpu = CpuBackend::new();
    let mut rng = ChaCha8Rng::seed_from_u64(0x5b11_7000);
    let mut failed = Vec::new();
    let calls = |be: &GpuBackend, c: &Case, data: &[Vec<u8>]| {
        be.start_profile().unwrap();
        let r = run(be, c, data);
        let n: u64 = be.take_profile().unwrap().iter().map(|k| k.calls).sum();
        (r, n)
    };
    for (i, (c, exact)) in split_cases().iter().enumerate() {
        let data: Vec<Vec<u8>> = c.inputs.iter().map(|inp| gen(&mut rng, inp)).collect();
        let (u, nu) = calls(&whole, c, &data);
        let (s, ns) = calls(&split, c, &data);
        let r = run(&cpu, c, &data);
        let (status, err, diff) = match (&u, &s, &r) {
            (Ok(u), Ok(s), Ok(r)) => {
                let e = nerr(s, r);
                let d = nerr(s, u);
                let ok = e <= tol(c) && ns > nu && (!exact || s == u);
                (if ok { "ok" } else { "FAIL" }, e, d)
            }
            _ => ("ERROR", f32::INFINITY, f32::INFINITY),
        };
        let shapes: Vec<String> = c.inputs.iter().map(|i| format!("{:?}", i.shape)).collect();
        println!(
            "[{i:3}] {:<20} {:<46} err {err:9.2e} tol {:.0e} vs unsplit {diff:9.2e}{} dispatches {nu} -> {ns}  {status}",
            c.op.name(),
            shapes.join(" "),
            tol(c),
            if *exact { " (exact)" } else { "" },
        );
        for e in [&u, &s, &r].into_iter().filter_map(|x| x.as_ref().err()) {
            println!("      error: {e}");
        }
        if status != "ok" {
            failed.push(i);
        }
    }
    assert!(failed.is_empty(), "failing split cases: {failed:?}");
}
