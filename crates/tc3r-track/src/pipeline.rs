//! One clip through the model: preprocessing, the networks, and the track map in frame-0
//! camera space (docs/model.md §1-§7).

use std::collections::BTreeMap;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;

use tc3r_gpu::{Backend, TensorLike};
use tc3r_model::{Activations, RunShape, Trace, TrackModel, WeightPlan, WeightsMode};

use crate::clip::Clip;
use crate::preprocess::{hwc_to_chw, pointmap_of_valid, rgb_to_model, PreprocessConfig};
use crate::Result;

/// A named host tensor (shape, values).
pub type Stage = (Vec<usize>, Vec<f32>);

/// Tracks of every frame-0 pixel for one clip.
#[derive(Clone, Debug)]
pub struct ClipTracks {
    /// (T, H, W, 3), frame-0 camera coordinates.
    pub track_map: Vec<f32>,
    /// (T, H, W) probability.
    pub visibility: Vec<f32>,
    /// (T, H, W, 3) reconstruction pointmap (the input depth back-projected), frame-0 camera.
    pub recon_map: Vec<f32>,
    pub frames: usize,
    pub height: usize,
    pub width: usize,
    /// Intermediate stages by their golden names, when asked for.
    pub stages: BTreeMap<String, Stage>,
}

/// Options of a clip run.
#[derive(Clone, Debug, Default)]
pub struct RunOptions {
    pub preprocess: PreprocessConfig,
    /// Frames per VAE pass (0: [`vae_frame_batch_for`] with the device's binding limit and
    /// [`VAE_WORKING_SET_BUDGET`]).
    pub frame_batch: usize,
    /// Peak GPU tensor memory to stay under, in bytes (0: none). With `frame_batch` 0 the VAE
    /// pass is the largest whose planned peak (the device's live bytes before the clip plus
    /// [`memory_estimate_for`]) fits; a clip that does not fit even one frame per pass fails with
    /// [`crate::TrackError::Memory`] before any GPU work. See [`frame_batch_for_budget`].
    pub max_memory: u64,
    /// Keep every intermediate stage (slow: each is read back).
    pub capture_stages: bool,
    /// Set it to stop with [`crate::TrackError::Cancelled`] (or the model's `Cancelled`):
    /// checked between clips, before each network stage and before each DiT block.
    pub cancel: Option<Arc<AtomicBool>>,
}

impl RunOptions {
    /// Whether the cancel flag is set.
    pub fn is_cancelled(&self) -> bool {
        self.cancel.as_ref().is_some_and(|c| c.load(Ordering::Relaxed))
    }
}

/// The check handed to the model when a cancel flag is given. A GPU backend records work far
/// ahead of its execution, so each check first waits for the recorded work (a one-element
/// round trip through the queue): cancelling then takes effect within one stage or DiT block
/// of device time instead of after the whole clip. Errors of the round trip are left to the
/// next real op to report.
fn cancel_check<B: Backend>(be: &B, flag: &AtomicBool) -> bool {
    if flag.load(Ordering::Relaxed) {
        return true;
    }
    let _ = be.upload(&[1], &[0.0]).and_then(|t| be.download(&t));
    flag.load(Ordering::Relaxed)
}

/// Bytes one VAE pass may take (its input chunk, every activation it holds at once and its
/// output; see [`tc3r_model::vae::pass_working_set`]): the budget [`vae_frame_batch`] fills.
/// For the released model at 448 x 448 it admits 2 frames per pass, about as much as the DiT
/// stage holds, so the VAE does not raise the clip's peak.
pub const VAE_WORKING_SET_BUDGET: u64 = 512 << 20;

/// The most frames per VAE pass [`vae_frame_batch_for`] considers.
pub const MAX_FRAME_BATCH: usize = 256;

/// Frames per VAE pass for the released VAE layout of width `vae_dim` (see
/// [`vae_frame_batch_for`]) at model resolution `h` x `w`, with [`VAE_WORKING_SET_BUDGET`]
/// and a binding limit of `limit` bytes.
pub fn vae_frame_batch<B: Backend>(limit: u64, vae_dim: usize, h: usize, w: usize) -> usize {
    let cfg = tc3r_model::VaeConfig {
        dim: vae_dim,
        ..Default::default()
    };
    vae_frame_batch_for::<B>(&cfg, limit, VAE_WORKING_SET_BUDGET, h, w)
}

/// The largest frame batch (at least 1, at most [`MAX_FRAME_BATCH`]) whose encoder and decoder
/// passes each stay within `budget` bytes of working set and whose largest single activation
/// fits the binding limit `limit`.
pub fn vae_frame_batch_for<B: Backend>(
    vae: &tc3r_model::VaeConfig,
    limit: u64,
    budget: u64,
    h: usize,
    w: usize,
) -> usize {
    use tc3r_model::vae::{pass_working_set, VaeHalf};
    let fits = |fb: usize| {
        [VaeHalf::Encoder, VaeHalf::Decoder].into_iter().all(|half| {
            let (peak, largest) = pass_working_set::<B>(vae, half, fb, h, w, limit);
            peak <= budget && largest <= limit
        })
    };
    let mut fb = 1;
    while fb < MAX_FRAME_BATCH && fits(fb + 1) {
        fb += 1;
    }
    fb
}

/// Predicted peak GPU tensor memory of one clip, in bytes (what `Backend::memory()` reports:
/// live tensors at their pool size classes, not the pool's free buffers).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct MemoryEstimate {
    /// The resident weights as given (the caller's number; [`tc3r_model::model::weight_bytes`]
    /// gives what the loaded model keeps).
    pub weights: u64,
    /// DiT stage: its peak live activations (self-attention of a block: the residual stream,
    /// q, k, v and the attention output, plus the held input, positions and small tensors),
    /// and with streamed weights the one or two blocks on the device at that moment.
    pub dit: u64,
    /// VAE stages: the larger peak of the encoders (both input clips, then one) and the
    /// decoders (the residual output kept while the visibility decoder runs), each with one
    /// pass of `frame_batch` frames.
    pub vae: u64,
    pub frame_batch: usize,
    /// `weights + max(dit, vae)`.
    pub peak: u64,
}

/// The memory plan of [`track_clip`] for `t` frames at `h` x `w` with `frame_batch` frames per
/// VAE pass (0: all), on a device without a binding limit below the DiT's FFN chunk budget (see
/// [`memory_estimate_for`]). An upper bound of the measured peak (`weights` being at least the
/// loaded model's resident bytes).
pub fn memory_estimate<B: Backend>(
    dit: &tc3r_model::DitConfig,
    vae: &tc3r_model::VaeConfig,
    weights: impl Into<WeightPlan>,
    t: usize,
    h: usize,
    w: usize,
    frame_batch: usize,
) -> MemoryEstimate {
    let shape = RunShape {
        frames: t,
        height: h,
        width: w,
        max_binding: u64::MAX,
    };
    memory_estimate_for::<B>(&PlanInput { dit, vae, shape }, weights, frame_batch)
}

/// [`memory_estimate`] for the model and clip of `input` on a device whose binding limit is
/// `input.shape.max_binding` bytes (it bounds the DiT's FFN chunks and sets the scratch tensors
/// of the ops that split beyond it), `frame_batch` frames per VAE pass (0: all). Replays the
/// allocations of [`track_clip`] ([`tc3r_model::model::plan_forward`]).
pub fn memory_estimate_for<B: Backend>(
    input: &PlanInput<'_>,
    weights: impl Into<WeightPlan>,
    frame_batch: usize,
) -> MemoryEstimate {
    let wb = weights.into();
    let weights = wb.resident;
    let t = input.shape.frames;
    let fb = if frame_batch == 0 { t } else { frame_batch.min(t) }.max(1);
    let p = tc3r_model::model::plan_forward::<B>(input.dit, input.vae, &input.shape, fb, &wb);
    let vae_act = p.encode.max(p.decode);
    MemoryEstimate {
        weights,
        dit: p.dit,
        vae: vae_act,
        frame_batch: fb,
        peak: weights + p.dit.max(vae_act),
    }
}

/// The memory plan for the model and clip of `input` with the largest VAE frame batch (at most
/// the clip's frames, and within the binding limit) whose predicted peak — `resident` bytes
/// already on the device plus the clip's activations — stays within `budget`.
/// [`crate::TrackError::Memory`] names the smallest possible peak when even one frame per pass
/// does not fit.
pub fn frame_batch_for_budget<B: Backend>(
    input: &PlanInput<'_>,
    resident: impl Into<WeightPlan>,
    budget: u64,
) -> Result<MemoryEstimate> {
    let resident = resident.into();
    let RunShape {
        frames: t,
        height: h,
        width: w,
        max_binding,
    } = input.shape;
    let top = vae_frame_batch_for::<B>(input.vae, max_binding, u64::MAX, h, w).min(t.max(1));
    for fb in (1..=top).rev() {
        let e = memory_estimate_for::<B>(input, resident, fb);
        if e.peak <= budget {
            return Ok(e);
        }
    }
    let e = memory_estimate_for::<B>(input, resident, 1);
    Err(crate::TrackError::Memory {
        needed: e.peak,
        budget,
        detail: format!(
            "{t} frames at {h}x{w}: resident {} MiB + DiT {} MiB or VAE {} MiB at 1 frame per pass",
            e.weights >> 20,
            e.dit >> 20,
            e.vae >> 20
        ),
    })
}

/// The candidates [`weights_for_budget`] tries, in order, for a requested weights mode and
/// activation storage (`None`: either): f32 activations before f16 (exact before rounded),
/// resident weights before streamed (fastest first) within each, so the last candidate is
/// the one with the smallest peak.
pub fn budget_candidates(
    mode: Option<WeightsMode>,
    activations: Option<Activations>,
) -> Vec<(WeightsMode, Activations)> {
    let modes = mode.map_or(vec![WeightsMode::Resident, WeightsMode::Streamed], |m| vec![m]);
    let acts = activations.map_or(vec![Activations::F32, Activations::F16], |a| vec![a]);
    acts.iter().flat_map(|&a| modes.iter().map(move |&m| (m, a))).collect()
}

/// The model and clip a memory plan is for: the network configs, and the clip's frames at
/// model resolution on the device's binding limit.
#[derive(Clone, Copy, Debug)]
pub struct PlanInput<'a> {
    pub dit: &'a tc3r_model::DitConfig,
    pub vae: &'a tc3r_model::VaeConfig,
    /// The clip at model resolution and the device's binding limit.
    pub shape: RunShape,
}

impl<'a> PlanInput<'a> {
    /// The plan input of `frames` frames at `height` x `width` model pixels on a device whose
    /// binding limit is `max_binding` bytes.
    pub fn new(
        dit: &'a tc3r_model::DitConfig,
        vae: &'a tc3r_model::VaeConfig,
        frames: usize,
        height: usize,
        width: usize,
        max_binding: u64,
    ) -> PlanInput<'a> {
        let shape = RunShape {
            frames,
            height,
            width,
            max_binding,
        };
        PlanInput { dit, vae, shape }
    }
}

/// The weights mode and activation storage for a memory `budget`: the first of `candidates`
/// (in [`budget_candidates`]' order) whose planned peak for the clip of `input` fits, with
/// its estimate at the largest VAE frame batch that fits ([`frame_batch_for_budget`]); the
/// weights are the model's as `dtype` with a null context of `context_len` tokens. When none
/// fits: the memory error of the last candidate (the smallest peak in that order), its detail
/// naming the mode and the activations.
pub fn weights_for_budget<B: Backend>(
    input: &PlanInput<'_>,
    dtype: tc3r_gpu::DType,
    context_len: usize,
    candidates: &[(WeightsMode, Activations)],
    budget: u64,
) -> Result<(WeightsMode, Activations, MemoryEstimate)> {
    let mut last = None;
    for &(mode, act) in candidates {
        let plan =
            tc3r_model::model::weight_bytes::<B>(input.dit, input.vae, dtype, context_len, mode).with_activations(act);
        match frame_batch_for_budget::<B>(input, plan, budget) {
            Ok(e) => return Ok((mode, act, e)),
            Err(crate::TrackError::Memory { needed, budget, detail }) => {
                last = Some(crate::TrackError::Memory {
                    needed,
                    budget,
                    detail: format!("{mode} weights, {act} activations, {detail}"),
                })
            }
            Err(e) => return Err(e),
        }
    }
    Err(last.unwrap_or_else(|| crate::TrackError::Input("no weights mode to choose from".into())))
}

fn grab<B: Backend>(be: &B, stages: &mut BTreeMap<String, Stage>, name: &str, t: &B::Tensor) -> Result<()> {
    stages.insert(name.to_string(), (t.shape().to_vec(), be.download(t)?));
    Ok(())
}

/// Track one clip at model resolution.
pub fn track_clip<B: Backend>(be: &B, model: &TrackModel<B>, clip: &Clip, opts: &RunOptions) -> Result<ClipTracks> {
    clip.validate()?;
    track_valid_clip(be, model, clip, opts)
}

/// [`track_clip`] of a clip that passed [`Clip::validate`].
pub(crate) fn track_valid_clip<B: Backend>(
    be: &B,
    model: &TrackModel<B>,
    clip: &Clip,
    opts: &RunOptions,
) -> Result<ClipTracks> {
    if opts.is_cancelled() {
        return Err(crate::TrackError::Cancelled);
    }
    let (t, h, w) = (clip.frames, clip.height, clip.width);
    let batch = if opts.frame_batch > 0 {
        opts.frame_batch
    } else if opts.max_memory > 0 {
        let weights = WeightPlan {
            resident: be.memory().0,
            streamed_block: model.dit.streamed_block_bytes(),
            activations: model.dit.activations(),
        };
        let (dc, vc) = (&model.dit.cfg, &model.vae_cfg);
        let shape = RunShape {
            frames: t,
            height: h,
            width: w,
            max_binding: be.max_binding_bytes(),
        };
        frame_batch_for_budget::<B>(
            &PlanInput {
                dit: dc,
                vae: vc,
                shape,
            },
            weights,
            opts.max_memory,
        )?
        .frame_batch
    } else {
        vae_frame_batch_for::<B>(&model.vae_cfg, be.max_binding_bytes(), VAE_WORKING_SET_BUDGET, h, w)
    };
    let pm = pointmap_of_valid(clip, &opts.preprocess)?;
    let rgb = be.upload(&[t, 3, h, w], &rgb_to_model(&clip.rgb, t, h, w))?;
    let pts = be.upload(&[t, 3, h, w], &hwc_to_chw(&pm.normalized, t, h, w))?;
    let mut trace = Trace::default();
    // The model frees the inputs once encoded; stage capture keeps a share of the RGB input.
    let rgb_kept = opts.capture_stages.then(|| rgb.clone());
    let traced = opts.capture_stages.then_some(&mut trace);
    let fwd = match opts.cancel.as_deref() {
        Some(flag) => model.run(be, rgb, pts, batch, traced, &|| cancel_check(be, flag))?,
        None => model.run(be, rgb, pts, batch, traced, &|| false)?,
    };
    let delta = be.download(&fwd.delta)?;
    let visibility = be.download(&fwd.visibility)?;
    let denom = pm.scale + 1e-6;
    let hw = h * w;
    let mut track_map = vec![0f32; t * hw * 3];
    for j in 0..t {
        for p in 0..hw {
            for c in 0..3 {
                let d = delta[(j * 3 + c) * hw + p] as f64;
                let n0 = pm.normalized[p * 3 + c] as f64;
                track_map[(j * hw + p) * 3 + c] = ((d + n0) * denom + pm.mean[c]) as f32;
            }
        }
    }
    let mut stages = BTreeMap::new();
    if opts.capture_stages {
        stages.insert("recon_map".into(), (vec![t, h, w, 3], pm.recon.clone()));
        stages.insert("pointmap_normalized".into(), (vec![t, h, w, 3], pm.normalized.clone()));
        stages.insert(
            "pointmap_mean".into(),
            (vec![3], pm.mean.iter().map(|&m| m as f32).collect()),
        );
        stages.insert("pointmap_scale".into(), (vec![1], vec![pm.scale as f32]));
        let to_cfirst = |x: &B::Tensor| be.permute(x, &[1, 0, 2, 3]);
        if let Some(rgb) = &rgb_kept {
            grab(be, &mut stages, "rgb_normalized", &to_cfirst(rgb)?)?;
        }
        let dit = &model.dit;
        grab(be, &mut stages, "time_embedding", &dit.time_embedding)?;
        grab(be, &mut stages, "t_mod", &dit.t_mod)?;
        grab(be, &mut stages, "context_embedded", &dit.context)?;
        let named = [
            ("rgb_latents", trace.rgb_latents.as_ref(), true),
            ("pj_latents", trace.pj_latents.as_ref(), true),
            ("patch_tokens", trace.dit.patch_tokens.as_ref(), false),
            ("block0_output", trace.dit.block0_output.as_ref(), false),
            ("dit_output", trace.dit_output.as_ref(), false),
            ("delta_decoded", trace.delta_decoded.as_ref(), true),
            ("vis_decoded", trace.vis_decoded.as_ref(), true),
        ];
        for (name, tensor, channel_first) in named {
            if let Some(x) = tensor {
                if channel_first {
                    grab(be, &mut stages, name, &to_cfirst(x)?)?;
                } else {
                    grab(be, &mut stages, name, x)?;
                }
            }
        }
    }
    Ok(ClipTracks {
        track_map,
        visibility,
        recon_map: pm.recon,
        frames: t,
        height: h,
        width: w,
        stages,
    })
}
