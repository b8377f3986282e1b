//! One clip through the model: preprocessing, the networks, and the track map in frame-0
//! camera space (SPEC sections 1-7).

use std::collections::BTreeMap;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;

use tc3r_gpu::{Backend, TensorLike};
use tc3r_model::{Trace, TrackModel};

use crate::preprocess::{hwc_to_chw, pointmap, rgb_to_model, Clip, PreprocessConfig};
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
    /// Frames per VAE pass (0: derived from the device's buffer limit).
    pub frame_batch: usize,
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

/// Bytes the VAE's per-frame working set may take in one pass (see [`vae_frame_batch`]).
pub const VAE_WORKING_SET_BUDGET: u64 = 1 << 30;

/// Frames per VAE pass: the largest single activation (2c channels at full resolution, before
/// the last upsampling convolution) must fit the binding limit `limit`, and the working set of
/// a full-resolution residual block (6 tensors of c channels per frame, see [`memory_estimate`])
/// must stay within [`VAE_WORKING_SET_BUDGET`]. At least one frame.
pub fn vae_frame_batch(limit: u64, vae_dim: usize, h: usize, w: usize) -> usize {
    let largest = (2 * vae_dim * h * w * 4) as u64;
    let working = (6 * vae_dim * h * w * 4) as u64;
    (limit / largest.max(1))
        .min(VAE_WORKING_SET_BUDGET / working.max(1))
        .max(1) as usize
}

/// Predicted peak GPU tensor memory of one clip, in bytes (f32 activations, pool size classes).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct MemoryEstimate {
    /// The weights as given (the caller's number: storage dtype, merged LoRA).
    pub weights: u64,
    /// DiT stage: residual stream, q/k/v (before and after RoPE), attention outputs, the FFN
    /// hidden state, the held latents and patches (the tensors live at the FFN of a block).
    pub dit: u64,
    /// VAE stage: the held inputs/outputs plus `frame_batch` frames of a full-resolution
    /// residual block (its input, two norms, two convolutions and the sum, c channels each).
    pub vae: u64,
    pub frame_batch: usize,
    /// `weights + max(dit, vae)`.
    pub peak: u64,
}

/// The memory plan of [`track_clip`] for `t` frames at `h` x `w` with `frame_batch` frames per
/// VAE pass (0: all). Every tensor is counted at its buffer-pool size class.
pub fn memory_estimate(
    dit: &tc3r_model::DitConfig,
    vae: &tc3r_model::VaeConfig,
    weights: u64,
    t: usize,
    h: usize,
    w: usize,
    frame_batch: usize,
) -> MemoryEstimate {
    let class = |elems: usize| tc3r_gpu::gpu::size_class((elems * 4) as u64);
    let fb = if frame_batch == 0 { t } else { frame_batch.min(t) }.max(1);
    let (lh, lw) = (h / 8, w / 8);
    let z = vae.z_dim;
    let latent = class(t * z * lh * lw);
    let n = 2 * t * (lh / 2) * (lw / 2);
    let nd = class(n * dit.dim);
    // Held through the DiT: rgb/pointmap inputs, both latents, their concat, the dual input
    // (x5, the repeated frame 0, patches), RoPE positions.
    let frames = class(t * 3 * h * w);
    let held = 2 * frames + 4 * latent + 2 * class(2 * t * 2 * z * lh * lw) + class(t * 2 * z * lh * lw) + class(n * 3);
    // At a block's FFN: x, y1, q and k before and after RoPE, v, the self-attention output,
    // y2, q2, the cross-attention output, y3, the FFN hidden state and its projection.
    let dit_act = held + 13 * nd + class(n * dit.ffn_dim);
    // VAE: inputs, latents, the DiT output and its permute, the delta decode kept while the
    // visibility decoder runs (chunks plus their concat), and the batch's working set.
    let c = vae.dim;
    let vae_held = 2 * frames + 6 * latent + 3 * frames;
    let vae_act = vae_held + 6 * fb as u64 * class(c * h * w);
    MemoryEstimate {
        weights,
        dit: dit_act,
        vae: vae_act,
        frame_batch: fb,
        peak: weights + dit_act.max(vae_act),
    }
}

fn grab<B: Backend>(be: &B, stages: &mut BTreeMap<String, Stage>, name: &str, t: &B::Tensor) -> Result<()> {
    stages.insert(name.to_string(), (t.shape().to_vec(), be.download(t)?));
    Ok(())
}

/// Track one clip at model resolution.
pub fn track_clip<B: Backend>(be: &B, model: &TrackModel<B>, clip: &Clip, opts: &RunOptions) -> Result<ClipTracks> {
    clip.validate()?;
    if opts.is_cancelled() {
        return Err(crate::TrackError::Cancelled);
    }
    let (t, h, w) = (clip.frames, clip.height, clip.width);
    let pm = pointmap(clip, &opts.preprocess)?;
    let rgb = be.upload(&[t, 3, h, w], &rgb_to_model(&clip.rgb, t, h, w))?;
    let pts = be.upload(&[t, 3, h, w], &hwc_to_chw(&pm.normalized, t, h, w))?;
    let batch = if opts.frame_batch > 0 {
        opts.frame_batch
    } else {
        vae_frame_batch(be.max_binding_bytes(), model.vae_cfg.dim, h, w)
    };
    let mut trace = Trace::default();
    let traced = opts.capture_stages.then_some(&mut trace);
    let fwd = match opts.cancel.as_deref() {
        Some(flag) => model.forward_cancellable(be, &rgb, &pts, batch, traced, &|| cancel_check(be, flag))?,
        None => model.forward(be, &rgb, &pts, batch, traced)?,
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
        grab(be, &mut stages, "rgb_normalized", &to_cfirst(&rgb)?)?;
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
