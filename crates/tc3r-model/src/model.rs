//! The whole TrackCraft3R network set: two encoders, the DiT, two decoders.

use tc3r_gpu::{Backend, TensorLike, Unary};

use crate::dit::{Dit, DitConfig, DitTrace};
use crate::source::{HostTensor, WeightSource};
use crate::vae::{Decoder, Encoder, VaeConfig};
use crate::{ModelError, Result};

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

impl<B: Backend> TrackModel<B> {
    pub fn load(
        be: &B,
        src: &ModelSources<'_>,
        dit_cfg: &DitConfig,
        vae_cfg: &VaeConfig,
        timestep: f32,
        null_context: &HostTensor<'_>,
    ) -> Result<Self> {
        if dit_cfg.in_dim != 2 * vae_cfg.z_dim || dit_cfg.out_dim != 2 * vae_cfg.z_dim {
            return Err(ModelError::Config(format!(
                "DiT in/out channels {}/{} must be twice the VAE latent channels {}",
                dit_cfg.in_dim, dit_cfg.out_dim, vae_cfg.z_dim
            )));
        }
        let m = TrackModel {
            rgb_encoder: Encoder::load(be, src.vae, vae_cfg)?,
            pointmap_encoder: Encoder::load(be, src.vae_pj, vae_cfg)?,
            delta_decoder: Decoder::load(be, src.vae, vae_cfg)?,
            vis_decoder: Decoder::load(be, src.vae_vis, vae_cfg)?,
            dit: Dit::load(be, src.dit, dit_cfg, timestep, null_context)?,
            vae_cfg: vae_cfg.clone(),
        };
        be.flush()?;
        Ok(m)
    }

    /// Run the networks on `rgb` and `pointmap`, both [T, 3, H, W] (model range / normalized).
    /// `frame_batch` bounds how many frames a VAE pass holds at once (0: all).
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
        mut trace: Option<&mut Trace<B::Tensor>>,
        cancelled: &dyn Fn() -> bool,
    ) -> Result<Forward<B::Tensor>> {
        let check = || {
            if cancelled() {
                Err(ModelError::Cancelled)
            } else {
                Ok(())
            }
        };
        let s = rgb.shape().to_vec();
        let f = self.vae_cfg.factor() * 2;
        if s.len() != 4 || s[1] != 3 || s[2] % f != 0 || s[3] % f != 0 || pointmap.shape() != s.as_slice() {
            return Err(ModelError::Input(format!(
                "rgb {s:?} and pointmap {:?} must both be [T, 3, H, W] with H and W multiples of {f}",
                pointmap.shape()
            )));
        }
        let (t, h, w) = (s[0], s[2], s[3]);
        let z = self.vae_cfg.z_dim;
        check()?;
        let rl = self.rgb_encoder.encode(be, rgb, frame_batch)?;
        check()?;
        let pl = self.pointmap_encoder.encode(be, pointmap, frame_batch)?;
        be.flush()?;
        let geo = be.permute(&be.concat(&[&rl, &pl], 1)?, &[1, 0, 2, 3])?;
        if let Some(tr) = trace.as_deref_mut() {
            tr.rgb_latents = Some(rl);
            tr.pj_latents = Some(pl);
        }
        let out = self
            .dit
            .forward_cancellable(be, &geo, trace.as_deref_mut().map(|t| &mut t.dit), cancelled)?;
        be.flush()?;
        check()?;
        let lat = be.permute(&out, &[1, 0, 2, 3])?;
        let delta = self.delta_decoder.decode(be, &be.slice(&lat, 1, 0, z)?, frame_batch)?;
        check()?;
        let vis = self
            .vis_decoder
            .decode(be, &be.slice(&lat, 1, z, 2 * z)?, frame_batch)?;
        let prob = be.unary(&be.channel_mean(&vis.reshape(&[t, 3, h * w])?)?, Unary::Sigmoid)?;
        be.flush()?;
        if let Some(tr) = trace {
            tr.dit_output = Some(out);
            tr.delta_decoded = Some(delta.clone());
            tr.vis_decoded = Some(vis);
        }
        Ok(Forward {
            delta,
            visibility: prob,
        })
    }
}
