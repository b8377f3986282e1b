//! The whole TrackCraft3R network set: two encoders, the DiT, two decoders.

use tc3r_gpu::{Backend, DType, TensorLike, Unary};

use crate::dit::{Activations, Dit, DitConfig, DitTrace, WeightsMode};
use crate::error::{ModelError, Result};
use crate::merge_cache::{CacheOutcome, MergeCache};
use crate::source::WeightSource;
pub use crate::tally::RunShape;
use crate::tally::Tally;
use crate::vae::{plan_vae, Decoder, Encoder, VaeConfig, VaeHalf};
use tc3r_weights::RawTensor;

/// Where each network's weights come from (VAE sources scoped at their `model.` prefix).
pub struct ModelSources<'a> {
    pub dit: &'a dyn WeightSource,
    pub vae: &'a dyn WeightSource,
    pub vae_pj: &'a dyn WeightSource,
    pub vae_vis: &'a dyn WeightSource,
}

/// The loaded model.
pub struct TrackModel<B: Backend> {
    pub rgb_encoder: Encoder<B>,
    pub pointmap_encoder: Encoder<B>,
    pub dit: Dit<B>,
    pub delta_decoder: Decoder<B>,
    pub vis_decoder: Decoder<B>,
    pub vae_cfg: VaeConfig,
}

/// Intermediate tensors of one forward pass, kept when asked for (tests, debugging).
pub struct Trace<T> {
    /// [T, z, h, w] each.
    pub rgb_latents: Option<T>,
    pub pj_latents: Option<T>,
    pub dit: DitTrace<T>,
    /// [2z, T, h, w].
    pub dit_output: Option<T>,
    /// [T, 3, H, W] each.
    pub delta_decoded: Option<T>,
    pub vis_decoded: Option<T>,
}

impl<T> Default for Trace<T> {
    fn default() -> Self {
        Trace {
            rgb_latents: None,
            pj_latents: None,
            dit: DitTrace::default(),
            dit_output: None,
            delta_decoded: None,
            vis_decoded: None,
        }
    }
}

/// What one forward pass returns (on the backend).
pub struct Forward<T> {
    /// [T, 3, H, W] decoded residual, normalized pointmap space.
    pub delta: T,
    /// [T, H*W] visibility probability.
    pub visibility: T,
}

/// How [`TrackModel::load_with`] loads the networks: the null text context the DiT folds in,
/// where its blocks live, and the merged-weights cache to use.
#[derive(Clone, Debug)]
pub struct LoadOptions<'a> {
    /// The null text context [L, text_dim] (folded into the DiT's constants).
    pub null_context: &'a RawTensor<'a>,
    pub weights: WeightsMode,
    /// The merged-weights cache ([`crate::merge_cache`]): `None` merges every LoRA pair.
    pub cache: Option<MergeCache>,
}

impl<'a> LoadOptions<'a> {
    /// `null_context`, the blocks kept as `weights` says, no cache.
    pub fn new(null_context: &'a RawTensor<'a>, weights: WeightsMode) -> Self {
        LoadOptions {
            null_context,
            weights,
            cache: None,
        }
    }
}

impl<B: Backend> TrackModel<B> {
    pub fn load(
        be: &B,
        src: &ModelSources<'_>,
        dit_cfg: &DitConfig,
        vae_cfg: &VaeConfig,
        timestep: f32,
        null_context: &RawTensor<'_>,
    ) -> Result<Self> {
        let opts = LoadOptions::new(null_context, WeightsMode::Resident);
        Ok(Self::load_with(be, src, dit_cfg, vae_cfg, timestep, &opts, &|_, _| {})?.0)
    }

    /// Load as `opts` says (the DiT folded for `timestep`), calling `progress(done, total)` as the parts land on the device:
    /// the four VAE halves, then each DiT block (total = 4 + DiT layers; a DiT from the cache
    /// lands whole). Returns the model and what happened to the cache: a valid cache file
    /// gives the DiT without a merge; otherwise the weights are merged and, with a cache
    /// asked for, the file is written (a failure to write is reported, not an error).
    pub fn load_with(
        be: &B,
        src: &ModelSources<'_>,
        dit_cfg: &DitConfig,
        vae_cfg: &VaeConfig,
        timestep: f32,
        opts: &LoadOptions<'_>,
        progress: &dyn Fn(usize, usize),
    ) -> Result<(Self, CacheOutcome)> {
        if dit_cfg.in_dim != 2 * vae_cfg.z_dim || dit_cfg.out_dim != 2 * vae_cfg.z_dim {
            return Err(ModelError::Config(format!(
                "DiT in/out channels {}/{} must be twice the VAE latent channels {}",
                dit_cfg.in_dim, dit_cfg.out_dim, vae_cfg.z_dim
            )));
        }
        let total = 4 + dit_cfg.num_layers;
        let step = |done: usize| progress(done, total);
        let rgb_encoder = Encoder::load(be, src.vae, vae_cfg)?;
        step(1);
        let pointmap_encoder = Encoder::load(be, src.vae_pj, vae_cfg)?;
        step(2);
        let delta_decoder = Decoder::load(be, src.vae, vae_cfg)?;
        step(3);
        let vis_decoder = Decoder::load(be, src.vae_vis, vae_cfg)?;
        step(4);
        let (dit, outcome) = Self::load_dit(be, src.dit, dit_cfg, timestep, opts, &|i| step(4 + i))?;
        let m = TrackModel {
            rgb_encoder,
            pointmap_encoder,
            delta_decoder,
            vis_decoder,
            dit,
            vae_cfg: vae_cfg.clone(),
        };
        be.flush()?;
        Ok((m, outcome))
    }

    /// The DiT from the cache when it is valid, else merged from `src` (and cached).
    fn load_dit(
        be: &B,
        src: &dyn WeightSource,
        cfg: &DitConfig,
        timestep: f32,
        opts: &LoadOptions<'_>,
        progress: &dyn Fn(usize),
    ) -> Result<(Dit<B>, CacheOutcome)> {
        let merge = || Dit::load_with_progress(be, src, cfg, timestep, opts.null_context, opts.weights, progress);
        let Some(cache) = &opts.cache else {
            return Ok((merge()?, CacheOutcome::Disabled));
        };
        let stale = if cache.path.exists() {
            match Dit::load_cache(be, cfg, cache, opts.weights) {
                Ok(dit) => {
                    progress(cfg.num_layers);
                    return Ok((dit, CacheOutcome::Hit(cache.path.clone())));
                }
                Err(e) => Some(e.to_string()),
            }
        } else {
            None
        };
        let dit = merge()?;
        let outcome = match (dit.write_cache(be, cache), stale) {
            (Err(e), _) => CacheOutcome::WriteFailed {
                path: cache.path.clone(),
                reason: e.to_string(),
            },
            (Ok(()), None) => CacheOutcome::Written(cache.path.clone()),
            (Ok(()), Some(reason)) => CacheOutcome::Rebuilt {
                path: cache.path.clone(),
                reason,
            },
        };
        Ok((dit, outcome))
    }

    /// Run the networks on `rgb` and `pointmap`, both [T, 3, H, W] (model range / normalized).
    /// `frame_batch` bounds how many frames a VAE pass holds at once (0: all). The inputs stay
    /// alive (they are the caller's); [`TrackModel::run`] takes them and frees them early.
    pub fn forward(
        &self,
        be: &B,
        rgb: &B::Tensor,
        pointmap: &B::Tensor,
        frame_batch: usize,
        trace: Option<&mut Trace<B::Tensor>>,
    ) -> Result<Forward<B::Tensor>> {
        self.forward_cancellable(be, rgb, pointmap, frame_batch, trace, &|| false)
    }

    /// [`TrackModel::forward`], calling `cancelled` between the stages (encoders, each DiT
    /// block, each decoder) and returning [`ModelError::Cancelled`] as soon as it says true.
    pub fn forward_cancellable(
        &self,
        be: &B,
        rgb: &B::Tensor,
        pointmap: &B::Tensor,
        frame_batch: usize,
        trace: Option<&mut Trace<B::Tensor>>,
        cancelled: &dyn Fn() -> bool,
    ) -> Result<Forward<B::Tensor>> {
        self.run(be, rgb.clone(), pointmap.clone(), frame_batch, trace, cancelled)
    }

    /// [`TrackModel::forward_cancellable`] taking the inputs: each is freed once encoded (if
    /// the caller holds no other share of it), and every stage keeps only what the next needs.
    /// [`plan_forward`] replays its allocations.
    pub fn run(
        &self,
        be: &B,
        rgb: B::Tensor,
        pointmap: B::Tensor,
        frame_batch: usize,
        mut trace: Option<&mut Trace<B::Tensor>>,
        cancelled: &dyn Fn() -> bool,
    ) -> Result<Forward<B::Tensor>> {
        let geo = self.encode(be, rgb, pointmap, frame_batch, trace.as_deref_mut(), cancelled)?;
        // The encoders' freed buffers are of other sizes than the DiT's: hand them back.
        be.release_cached();
        let out = self
            .dit
            .forward_cancellable(be, &geo, trace.as_deref_mut().map(|t| &mut t.dit), cancelled)?;
        drop(geo);
        be.flush()?;
        be.release_cached();
        self.decode(be, out, frame_batch, trace, cancelled)
    }

    /// The encoder stage of [`TrackModel::run`]: both encoders, then the DiT input
    /// [2z, T, h, w] (RGB latents then pointmap latents). Validates the inputs.
    pub fn encode(
        &self,
        be: &B,
        rgb: B::Tensor,
        pointmap: B::Tensor,
        frame_batch: usize,
        trace: Option<&mut Trace<B::Tensor>>,
        cancelled: &dyn Fn() -> bool,
    ) -> Result<B::Tensor> {
        let s = rgb.shape().to_vec();
        let f = self.vae_cfg.factor() * 2;
        if s.len() != 4 || s[1] != 3 || s[2] % f != 0 || s[3] % f != 0 || pointmap.shape() != s.as_slice() {
            return Err(ModelError::Input(format!(
                "rgb {s:?} and pointmap {:?} must both be [T, 3, H, W] with H and W multiples of {f}",
                pointmap.shape()
            )));
        }
        check(cancelled)?;
        let rl = self.rgb_encoder.encode(be, &rgb, frame_batch)?;
        drop(rgb);
        check(cancelled)?;
        let pl = self.pointmap_encoder.encode(be, &pointmap, frame_batch)?;
        drop(pointmap);
        be.flush()?;
        let cat = be.concat(&[&rl, &pl], 1)?;
        match trace {
            Some(tr) => {
                tr.rgb_latents = Some(rl);
                tr.pj_latents = Some(pl);
            }
            None => drop((rl, pl)),
        }
        Ok(be.permute(&cat, &[1, 0, 2, 3])?)
    }

    /// The decoder stage of [`TrackModel::run`] on the DiT output `out` [2z, T, h, w].
    pub fn decode(
        &self,
        be: &B,
        out: B::Tensor,
        frame_batch: usize,
        trace: Option<&mut Trace<B::Tensor>>,
        cancelled: &dyn Fn() -> bool,
    ) -> Result<Forward<B::Tensor>> {
        let s = out.shape().to_vec();
        let z = self.vae_cfg.z_dim;
        if s.len() != 4 || s[0] != 2 * z {
            return Err(ModelError::Input(format!(
                "DiT output must be [{}, T, h, w], got {s:?}",
                2 * z
            )));
        }
        check(cancelled)?;
        let f = self.vae_cfg.factor();
        let (t, h, w) = (s[1], s[2] * f, s[3] * f);
        let lat = be.permute(&out, &[1, 0, 2, 3])?;
        let kept_out = if trace.is_some() {
            Some(out)
        } else {
            drop(out);
            None
        };
        let zd = be.slice(&lat, 1, 0, z)?;
        let delta = self.delta_decoder.decode(be, &zd, frame_batch)?;
        drop(zd);
        check(cancelled)?;
        let zv = be.slice(&lat, 1, z, 2 * z)?;
        drop(lat);
        let vis = self.vis_decoder.decode(be, &zv, frame_batch)?;
        drop(zv);
        let mean = be.channel_mean(&vis.reshape(&[t, 3, h * w])?)?;
        let prob = be.unary(&mean, Unary::Sigmoid)?;
        drop(mean);
        be.flush()?;
        if let Some(tr) = trace {
            tr.dit_output = kept_out;
            tr.delta_decoded = Some(delta.clone());
            tr.vis_decoded = Some(vis);
        }
        Ok(Forward {
            delta,
            visibility: prob,
        })
    }
}

fn check(cancelled: &dyn Fn() -> bool) -> Result<()> {
    if cancelled() {
        Err(ModelError::Cancelled)
    } else {
        Ok(())
    }
}

/// Peak live activation bytes of each stage of [`TrackModel::run`] (weights excluded).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct StagePeaks {
    /// Both encoders and the DiT input, with the two input clips alive at the start.
    pub encode: u64,
    /// The DiT, its input held.
    pub dit: u64,
    /// Both decoders and the visibility probability.
    pub decode: u64,
    /// The largest single activation, unrounded bytes.
    pub largest: u64,
}

/// Replay [`TrackModel::run`] on a clip of `shape` (the two input clips [T, 3, H, W] counted as
/// alive and handed over), `frame_batch` frames per VAE pass (0: all), with the DiT blocks and
/// activations of `blocks` ([`WeightPlan::streamed_block`] bytes per streamed block, counted in
/// the DiT stage, 0: resident; [`WeightPlan::activations`]); `blocks.resident` is not counted
/// (stage peaks exclude the weights).
pub fn plan_forward<B: Backend>(
    dit: &DitConfig,
    vae: &VaeConfig,
    shape: &RunShape,
    frame_batch: usize,
    blocks: &WeightPlan,
) -> StagePeaks {
    let mut t = Tally::new::<B>();
    let &RunShape {
        frames,
        height: h,
        width: w,
        ..
    } = shape;
    let f = vae.factor();
    let (lh, lw) = (h / f, w / f);
    let z = vae.z_dim;
    let rgb = t.alloc(frames * 3 * h * w);
    let pts = t.alloc(frames * 3 * h * w);
    let rl = plan_vae(&mut t, vae, VaeHalf::Encoder, shape, frame_batch);
    t.free(rgb);
    let pl = plan_vae(&mut t, vae, VaeHalf::Encoder, shape, frame_batch);
    t.free(pts);
    let cat = t.alloc(frames * 2 * z * lh * lw);
    t.free(rl);
    t.free(pl);
    let geo = t.alloc(frames * 2 * z * lh * lw);
    t.free(cat);
    let encode = t.peak();
    t.reset_peak();
    let out = crate::dit::plan_forward(&mut t, dit, frames, lh, lw, shape.max_binding, blocks);
    t.free(geo);
    let dit_peak = t.peak();
    t.reset_peak();
    let lat = t.alloc(frames * 2 * z * lh * lw);
    t.free(out);
    let zd = t.alloc(frames * z * lh * lw);
    let _delta = plan_vae(&mut t, vae, VaeHalf::Decoder, shape, frame_batch);
    t.free(zd);
    let zv = t.alloc(frames * z * lh * lw);
    t.free(lat);
    let vis = plan_vae(&mut t, vae, VaeHalf::Decoder, shape, frame_batch);
    t.free(zv);
    let mean = t.alloc(frames * h * w);
    let _prob = t.alloc(frames * h * w);
    t.free(mean);
    t.free(vis);
    StagePeaks {
        encode,
        dit: dit_peak,
        decode: t.peak(),
        largest: t.largest(),
    }
}

/// Bytes the loaded model keeps on the device with resident weights (as backend `B` counts
/// them, [`Backend::tensor_bytes`]): [`weight_bytes`] in [`WeightsMode::Resident`].
pub fn resident_weight_bytes<B: Backend>(dit: &DitConfig, vae: &VaeConfig, dtype: DType, context_len: usize) -> u64 {
    weight_bytes::<B>(dit, vae, dtype, context_len, WeightsMode::Resident).resident
}

/// How a loaded model occupies the device, as the planner counts it: the weights' bytes that
/// stay resident between passes, when the DiT blocks are streamed the bytes of one block (the
/// forward holds up to two), and how the DiT stores its transient activations (the one
/// run-time choice besides the weights that changes the plan). A plain `u64` converts to
/// resident bytes without streaming, f32 activations.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct WeightPlan {
    /// Bytes the loaded model keeps on the device.
    pub resident: u64,
    /// One streamed DiT block's bytes ([`crate::dit::block_bytes`]); 0 when resident.
    pub streamed_block: u64,
    /// The DiT's activation storage ([`Dit::set_activations`]).
    pub activations: Activations,
}

impl From<u64> for WeightPlan {
    fn from(resident: u64) -> Self {
        WeightPlan {
            resident,
            streamed_block: 0,
            activations: Activations::F32,
        }
    }
}

impl WeightPlan {
    /// The same plan with the DiT's activations stored as `a`.
    pub fn with_activations(self, a: Activations) -> WeightPlan {
        WeightPlan { activations: a, ..self }
    }
}

/// Bytes the loaded model keeps on the device with the DiT blocks kept as `mode` says: the
/// DiT and the four VAE halves with their matrices stored as `dtype` (3x3 stride-1
/// convolutions in the backend's layout, see [`crate::vae::resident_bytes`]) and the folded
/// constants for a null context of `context_len` tokens, plus one streamed block's bytes. The
/// load itself briefly holds a few more (embedding MLPs, LoRA factors); see
/// [`crate::dit::resident_bytes`].
pub fn weight_bytes<B: Backend>(
    dit: &DitConfig,
    vae: &VaeConfig,
    dtype: DType,
    context_len: usize,
    mode: WeightsMode,
) -> WeightPlan {
    let vaes = 2 * crate::vae::resident_bytes::<B>(vae, VaeHalf::Encoder, dtype)
        + 2 * crate::vae::resident_bytes::<B>(vae, VaeHalf::Decoder, dtype);
    WeightPlan {
        resident: crate::dit::resident_bytes::<B>(dit, dtype, context_len, mode) + vaes,
        streamed_block: match mode {
            WeightsMode::Resident => 0,
            WeightsMode::Streamed => crate::dit::block_bytes::<B>(dit, dtype, context_len),
        },
        activations: Activations::F32,
    }
}
