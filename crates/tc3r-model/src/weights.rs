//! The model built from the released files (the checkpoint's validated plan, a
//! [`crate::WeightSource`]), and the null text context read from its file.

use std::borrow::Cow;

use tc3r_gpu::Backend;

use crate::checkpoint::{VaeRole, Weights};
use crate::dit::WeightsMode;
use crate::error::{ModelError, Result};
use crate::model::{ModelSources, TrackModel};
use crate::source::HostTensor;

/// A host copy of `t` a backend can hold: f32, f16 and bf16 as stored, f64 narrowed to f32;
/// other dtypes are refused.
pub fn host_tensor(t: tc3r_weights::RawTensor<'_>) -> Result<HostTensor<'static>> {
    let t = HostTensor::from_raw(t)?;
    Ok(HostTensor {
        dtype: t.dtype,
        shape: t.shape,
        bytes: Cow::Owned(t.bytes.into_owned()),
    })
}

impl<B: Backend> TrackModel<B> {
    /// Build the model from planned checkpoint files and the null text context [L, text_dim].
    pub fn from_weights(be: &B, w: &Weights, null_context: &HostTensor<'_>) -> Result<Self> {
        Self::from_weights_with_progress(be, w, null_context, WeightsMode::Resident, &|_, _| {})
    }

    /// [`TrackModel::from_weights`] with the DiT blocks kept as `mode` says and load progress
    /// (see [`TrackModel::load_with_progress`]).
    pub fn from_weights_with_progress(
        be: &B,
        w: &Weights,
        null_context: &HostTensor<'_>,
        mode: WeightsMode,
        progress: &dyn Fn(usize, usize),
    ) -> Result<Self> {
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
        TrackModel::load_with_progress(
            be,
            &src,
            dc,
            vc,
            w.config().timestep as f32,
            null_context,
            mode,
            progress,
        )
    }
}

/// Read the null text context (`null_context` tensor, [L, text_dim]) from a safetensors file.
pub fn read_null_context(path: &std::path::Path) -> Result<HostTensor<'static>> {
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
