//! The registry's harness: the ops as cases, their inputs, running a case on a backend, the
//! error measure, the op families and their case lists, and the CPU references.

use std::sync::OnceLock;

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use tc3r_gpu::cpu::CpuBackend;
use tc3r_gpu::{Act, Backend, Binary, DType, TensorLike, Unary};

use super::{attention, channel, conv2d, copy, elementwise, embedding, gemm, norm, patch, resize, rope, upsample};
use super::{SEED, SPLIT_SEED};

#[derive(Clone, Debug)]
pub(crate) enum Op {
    Linear {
        bias: bool,
        act: Act,
    },
    LoraMerge {
        scale: f32,
    },
    /// `lora_merge_host`: the operands handed over as stored bytes (on lavapipe, merged on the
    /// host; elsewhere uploaded and merged on the device).
    LoraMergeHost {
        scale: f32,
    },
    LayerNorm {
        weight: bool,
        bias: bool,
    },
    RmsNorm,
    LayerNormModulate,
    Modulate,
    GatedResidual,
    Unary(Unary),
    Binary(Binary),
    ChannelMean,
    Rope {
        theta: f32,
    },
    Rope2d {
        theta: f32,
    },
    Attention {
        scale: f32,
    },
    Patchify {
        frames: usize,
        h: usize,
        w: usize,
    },
    Unpatchify {
        frames: usize,
        hp: usize,
        wp: usize,
    },
    Conv2d {
        bias: bool,
        stride: usize,
        pad: [usize; 4],
    },
    ChannelRmsNorm {
        silu: bool,
    },
    Upsample,
    ResizeBilinear {
        h: usize,
        w: usize,
    },
    Permute(Vec<usize>),
    Slice {
        axis: usize,
        start: usize,
        end: usize,
    },
    Concat {
        axis: usize,
    },
    Timestep {
        t: f32,
        dim: usize,
    },
}

impl Op {
    pub(crate) fn name(&self) -> &'static str {
        match self {
            Op::Linear { .. } => "linear",
            Op::LoraMerge { .. } => "lora_merge",
            Op::LoraMergeHost { .. } => "lora_merge_host",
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

    /// Whether the op takes an output dtype (`*_as`; the plain method is `*_as` with f32).
    pub(crate) fn has_out_dtype(&self) -> bool {
        matches!(
            self,
            Op::Linear { .. } | Op::LayerNorm { .. } | Op::LayerNormModulate | Op::Attention { .. }
        )
    }
}

/// A family of ops and its cases: those of the registry (`cases`, drawing any random shapes
/// from the generator it is given) and those of the split paths (`split`: each with whether
/// the split result must equal the unsplit one bit for bit).
pub(crate) struct Family {
    pub(crate) name: &'static str,
    pub(crate) cases: fn(&mut ChaCha8Rng) -> Vec<Case>,
    pub(crate) split: fn() -> Vec<(Case, bool)>,
}

/// Every family, in the order the registry runs them.
pub(crate) const FAMILIES: &[Family] = &[
    Family {
        name: "gemm",
        cases: gemm::cases,
        split: gemm::split_cases,
    },
    Family {
        name: "norm",
        cases: norm::cases,
        split: norm::split_cases,
    },
    Family {
        name: "elementwise",
        cases: elementwise::cases,
        split: elementwise::split_cases,
    },
    Family {
        name: "channel",
        cases: channel::cases,
        split: channel::split_cases,
    },
    Family {
        name: "rope",
        cases: rope::cases,
        split: rope::split_cases,
    },
    Family {
        name: "attention",
        cases: attention::cases,
        split: attention::split_cases,
    },
    Family {
        name: "patch",
        cases: patch::cases,
        split: patch::split_cases,
    },
    Family {
        name: "conv2d",
        cases: conv2d::cases,
        split: conv2d::split_cases,
    },
    Family {
        name: "upsample",
        cases: upsample::cases,
        split: upsample::split_cases,
    },
    Family {
        name: "resize",
        cases: resize::cases,
        split: resize::split_cases,
    },
    Family {
        name: "copy",
        cases: copy::cases,
        split: copy::split_cases,
    },
    Family {
        name: "embedding",
        cases: embedding::cases,
        split: embedding::split_cases,
    },
];

/// The generator of a family's shapes and inputs: its own stream per family (from `seed` and
/// the family's name), so that a case added to one family changes no other family's inputs.
pub(crate) fn family_rng(seed: u64, family: &str) -> ChaCha8Rng {
    let h = family.bytes().fold(0xcbf2_9ce4_8422_2325u64, |h, b| {
        (h ^ b as u64).wrapping_mul(0x100_0000_01b3)
    });
    ChaCha8Rng::seed_from_u64(seed ^ h)
}

/// Every registry case with its inputs, family by family: each family's cases, then their
/// inputs, drawn from its generator (so a case's data does not depend on which cases a test
/// keeps).
pub(crate) fn registry_cases(seed: u64) -> Vec<(Case, Vec<Vec<u8>>)> {
    let mut all = Vec::new();
    for f in FAMILIES {
        let mut rng = family_rng(seed, f.name);
        let cases = (f.cases)(&mut rng);
        for c in cases {
            let data = c.inputs.iter().map(|i| gen(&mut rng, i)).collect();
            all.push((c, data));
        }
    }
    all
}

/// Every split-path case with its inputs and whether it must be exact, as [`registry_cases`].
pub(crate) fn split_registry_cases(seed: u64) -> Vec<(Case, bool, Vec<Vec<u8>>)> {
    let mut all = Vec::new();
    for f in FAMILIES {
        let mut rng = family_rng(seed, f.name);
        for (mut c, exact) in (f.split)() {
            c.label = if c.label.is_empty() {
                "split".into()
            } else {
                format!("split {}", c.label)
            };
            let data = c.inputs.iter().map(|i| gen(&mut rng, i)).collect();
            all.push((c, exact, data));
        }
    }
    all
}

#[derive(Clone, Debug)]
pub(crate) enum Fill {
    /// Uniform in [-a, a].
    Uniform(f32),
    /// Integers in 0..n (RoPE positions).
    Int(u32),
}

#[derive(Clone, Debug)]
pub(crate) struct Input {
    pub(crate) shape: Vec<usize>,
    pub(crate) dtype: DType,
    pub(crate) fill: Fill,
}

pub(crate) fn inp(shape: &[usize]) -> Input {
    Input {
        shape: shape.to_vec(),
        dtype: DType::F32,
        fill: Fill::Uniform(1.0),
    }
}

/// A weight of `dtype`, uniform in [-0.5, 0.5].
pub(crate) fn winp(shape: &[usize], dtype: DType) -> Input {
    Input {
        shape: shape.to_vec(),
        dtype,
        fill: Fill::Uniform(0.5),
    }
}

pub(crate) struct Case {
    pub(crate) op: Op,
    pub(crate) inputs: Vec<Input>,
    pub(crate) tol: f32,
    pub(crate) label: String,
    /// conv2d: the weight (input 1) comes from `upload_conv2d_weight` (laid out once for its
    /// stride, blocked for 3x3 stride 1 on the GPU) instead of `upload_raw`.
    pub(crate) prepared: bool,
    /// The output dtype asked of linear_as, layer_norm_as, layer_norm_modulate_as and
    /// attention_as (f32: the plain linear, layer_norm, ... are called instead).
    pub(crate) out: DType,
}

impl Case {
    /// The `Backend` method [`run`] calls for this case.
    pub(crate) fn method(&self) -> &'static str {
        if self.op.has_out_dtype() && self.out != DType::F32 {
            match self.op {
                Op::Linear { .. } => "linear_as",
                Op::LayerNorm { .. } => "layer_norm_as",
                Op::LayerNormModulate => "layer_norm_modulate_as",
                _ => "attention_as",
            }
        } else {
            self.op.name()
        }
    }
}

pub(crate) fn case(op: Op, inputs: Vec<Input>, tol: f32) -> Case {
    Case {
        op,
        inputs,
        tol,
        label: String::new(),
        prepared: false,
        out: DType::F32,
    }
}

/// `c` labelled as drawn from the seeded generator.
pub(crate) fn random(mut c: Case) -> Case {
    c.label = "random".into();
    c
}

/// The stated error bound of f16 activation storage: one rounding to f16 of an output (at most
/// 2^-10 of the largest magnitude; both backends round the same f32 value to nearest even, so
/// they differ only where the f32 results fall on either side of a rounding boundary). An f16
/// input alone adds nothing: both sides widen the same halves exactly.
pub(crate) const F16_STORE_TOL: f32 = 2e-3;

/// `c` with its activation inputs `act` stored as f16 and its output as `out` (where the op
/// takes an output dtype; rms_norm and rope3d keep their input's).
pub(crate) fn f16_act(mut c: Case, act: &[usize], out: DType) -> Case {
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
pub(crate) fn expected_out(c: &Case) -> DType {
    match c.op {
        Op::Linear { .. } | Op::LayerNorm { .. } | Op::LayerNormModulate | Op::Attention { .. } => c.out,
        Op::RmsNorm | Op::Rope { .. } | Op::Slice { .. } | Op::Concat { .. } => c.inputs[0].dtype,
        Op::LoraMerge { .. } | Op::LoraMergeHost { .. } => c.inputs[0].dtype,
        _ => DType::F32,
    }
}

pub(crate) fn encode(dtype: DType, vals: &[f32]) -> Vec<u8> {
    tc3r_dtype::from_f32(dtype, vals).unwrap()
}

pub(crate) fn gen(rng: &mut ChaCha8Rng, i: &Input) -> Vec<u8> {
    let n: usize = i.shape.iter().product();
    let vals: Vec<f32> = (0..n)
        .map(|_| match i.fill {
            Fill::Uniform(a) => rng.gen_range(-a..=a),
            Fill::Int(k) => rng.gen_range(0..k) as f32,
        })
        .collect();
    encode(i.dtype, &vals)
}

pub(crate) fn run<B: Backend>(be: &B, c: &Case, data: &[Vec<u8>]) -> tc3r_gpu::Result<Vec<f32>> {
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
    // The plain method where the output is f32, the `*_as` one otherwise (see Case::method).
    let plain = c.out == DType::F32;
    let out = match &c.op {
        Op::Linear { bias, act } => {
            let b = if *bias { Some(&t[2]) } else { None };
            if plain {
                be.linear(&t[0], &t[1], b, *act)?
            } else {
                be.linear_as(&t[0], &t[1], b, *act, c.out)?
            }
        }
        Op::LoraMerge { scale } => be.lora_merge(&t[0], &t[1], &t[2], *scale)?,
        Op::LoraMergeHost { scale } => {
            let stored = |k: usize| tc3r_gpu::Stored {
                shape: &c.inputs[k].shape,
                dtype: c.inputs[k].dtype,
                bytes: &data[k],
            };
            be.lora_merge_host(stored(0), stored(1), stored(2), *scale)?
        }
        Op::LayerNorm { weight, bias } => {
            let w = if *weight { Some(&t[1]) } else { None };
            let b = if *bias { Some(&t[1 + *weight as usize]) } else { None };
            if plain {
                be.layer_norm(&t[0], w, b, 1e-6)?
            } else {
                be.layer_norm_as(&t[0], w, b, 1e-6, c.out)?
            }
        }
        Op::RmsNorm => be.rms_norm(&t[0], &t[1], 1e-6)?,
        Op::LayerNormModulate if plain => be.layer_norm_modulate(&t[0], &t[1], &t[2], 1e-6)?,
        Op::LayerNormModulate => be.layer_norm_modulate_as(&t[0], &t[1], &t[2], 1e-6, c.out)?,
        Op::Modulate => be.modulate(&t[0], &t[1], &t[2])?,
        Op::GatedResidual => be.gated_residual(&t[0], &t[1], &t[2])?,
        Op::Unary(u) => be.unary(&t[0], *u)?,
        Op::Binary(b) => be.binary(&t[0], &t[1], *b)?,
        Op::ChannelMean => be.channel_mean(&t[0])?,
        Op::Rope { theta } => be.rope3d(&t[0], &t[1], *theta)?,
        Op::Rope2d { theta } => be.rope2d(&t[0], &t[1], *theta)?,
        Op::Attention { scale } if plain => be.attention(&t[0], &t[1], &t[2], *scale)?,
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

/// A case's result on the CPU reference (its error as text).
pub(crate) type Reference = Result<Vec<f32>, String>;

/// The CPU reference of every registry case ([`registry_cases`] of [`SEED`]), computed once per
/// test binary and shared by the tests that compare a device configuration with it: the same
/// cases and inputs each time, and the reference is deterministic.
pub(crate) fn registry_references() -> &'static [Reference] {
    static REFS: OnceLock<Vec<Reference>> = OnceLock::new();
    REFS.get_or_init(|| {
        let (cpu, t0) = (CpuBackend::new(), std::time::Instant::now());
        let cases = registry_cases(SEED);
        let refs: Vec<Reference> = cases
            .iter()
            .map(|(c, d)| run(&cpu, c, d).map_err(|e| e.to_string()))
            .collect();
        println!(
            "registry: CPU references of {} cases in {:.1} s",
            refs.len(),
            t0.elapsed().as_secs_f64()
        );
        refs
    })
}

/// The CPU reference of every split-path case ([`split_registry_cases`] of [`SPLIT_SEED`]),
/// as [`registry_references`].
pub(crate) fn split_references() -> &'static [Reference] {
    static REFS: OnceLock<Vec<Reference>> = OnceLock::new();
    REFS.get_or_init(|| {
        let (cpu, t0) = (CpuBackend::new(), std::time::Instant::now());
        let cases = split_registry_cases(SPLIT_SEED);
        let refs: Vec<Reference> = cases
            .iter()
            .map(|(c, _, d)| run(&cpu, c, d).map_err(|e| e.to_string()))
            .collect();
        println!(
            "split registry: CPU references of {} cases in {:.1} s",
            refs.len(),
            t0.elapsed().as_secs_f64()
        );
        refs
    })
}

pub(crate) fn nerr(a: &[f32], b: &[f32]) -> f32 {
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
