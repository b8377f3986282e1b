//! The model built from the released files (the checkpoint's validated plan, a
//! [`crate::WeightSource`]), and the null text context read from its file.

use std::path::Path;

use tc3r_gpu::Backend;
use tc3r_weights::{fingerprint, sha256_hex, RawTensor};

use crate::checkpoint::{VaeRole, Weights};
use crate::dit::WeightsMode;
use crate::error::{ModelError, Result};
use crate::merge_cache::{CacheOutcome, MergeCache};
use crate::model::{LoadOptions, ModelSources, TrackModel};

use crate::source::storable;

/// A host copy of `t` a backend can hold: f32, f16 and bf16 as stored, f64 narrowed to f32;
/// other dtypes are refused.
pub fn host_tensor(t: RawTensor<'_>) -> Result<RawTensor<'static>> {
    Ok(storable(t)?.into_owned())
}

impl<B: Backend> TrackModel<B> {
    /// Build the model from planned checkpoint files and the null text context [L, text_dim].
    pub fn from_weights(be: &B, w: &Weights, null_context: &RawTensor<'_>) -> Result<Self> {
        let opts = LoadOptions::new(null_context, WeightsMode::Resident);
        Ok(Self::from_weights_with(be, w, &opts, &|_, _| {})?.0)
    }

    /// [`TrackModel::from_weights`] loaded as `opts` says, with load progress (see
    /// [`TrackModel::load_with`]).
    pub fn from_weights_with(
        be: &B,
        w: &Weights,
        opts: &LoadOptions<'_>,
        progress: &dyn Fn(usize, usize),
    ) -> Result<(Self, CacheOutcome)> {
        let (dc, vc) = (&w.config().dit, &w.config().vae);
        let (dit, vae, pj, vis) = (
            w.dit(),
            w.vae(VaeRole::Rgb),
            w.vae(VaeRole::Pointmap),
            w.vae(VaeRole::Visibility),
        );
        let src = ModelSources {
            dit: &dit,
            vae: &vae,
            vae_pj: &pj,
            vae_vis: &vis,
        };
        TrackModel::load_with(be, &src, dc, vc, w.config().timestep as f32, opts, progress)
    }
}

/// The merged-weights cache of `w` with `null_context` on the backend whose identity is `backend`
/// ([`Backend::identity`]: on the GPU, the adapter, driver, kernel family and precision), in
/// `dir`: keyed by both files' fingerprints, the model configuration, the null context's bytes
/// and the backend.
pub fn merge_cache_for(dir: &Path, w: &Weights, null_context: &RawTensor<'_>, backend: &str) -> Result<MergeCache> {
    let (base, ckpt) = w.sources();
    let config = serde_json::to_string(w.config()).map_err(|e| ModelError::Config(e.to_string()))?;
    let null = format!(
        "{} {:?} {}",
        null_context.dtype,
        null_context.shape,
        sha256_hex(&null_context.bytes)
    );
    Ok(MergeCache::new(
        dir,
        &[
            ("base", fingerprint(base)?),
            ("checkpoint", fingerprint(ckpt)?),
            ("config", config),
            ("null_context", null),
            ("backend", backend.to_string()),
        ],
    ))
}

/// Read the null text context (`null_context` tensor, [L, text_dim]) from a safetensors file.
pub fn read_null_context(path: &std::path::Path) -> Result<RawTensor<'static>> {
    let f = tc3r_weights::TensorFile::open(path)?;
    let t = f.tensor("null_context").map_err(|e| {
        ModelError::Weights(format!(
            "{}: {e}; expected a `null_context` tensor (make one with `trackcraft3r null-context`)",
            path.display()
        ))
    })?;
    let t = host_tensor(t)?;
    if t.shape.len() != 2 {
        return Err(ModelError::WeightShape {
            key: "null_context".into(),
            expected: vec![512, 4096],
            found: t.shape,
        });
    }
    Ok(t)
}
