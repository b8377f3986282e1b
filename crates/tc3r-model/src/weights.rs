//! The released files as weight sources: the checkpoint's validated plan seen through the
//! [`WeightSource`] trait, and the model built from it.

use std::borrow::Cow;

use crate::checkpoint::{VaeRole, VarBuilder, Weights};
use tc3r_gpu::{Backend, DType};

use crate::error::{ModelError, Result};
use crate::model::{ModelSources, TrackModel};
use crate::source::{HostTensor, LoraPair, WeightSource};

fn host(t: tc3r_weights::RawTensor<'_>) -> Result<HostTensor<'_>> {
    match t.dtype {
        DType::F32 | DType::F16 | DType::BF16 => Ok(HostTensor {
            dtype: t.dtype,
            shape: t.shape,
            bytes: t.bytes,
        }),
        DType::F64 => Ok(HostTensor::from_f32(t.shape.clone(), &t.to_f32_vec()?)),
        other => Err(ModelError::Weights(format!(
            "tensor `{}` has dtype {other:?}; weights must be floating point",
            t.key
        ))),
    }
}

/// A host copy of `t` a backend can hold: f32, f16 and bf16 as stored, f64 narrowed to f32;
/// other dtypes are refused.
pub fn host_tensor(t: tc3r_weights::RawTensor<'_>) -> Result<HostTensor<'static>> {
    let t = host(t)?;
    Ok(HostTensor {
        dtype: t.dtype,
        shape: t.shape,
        bytes: Cow::Owned(t.bytes.into_owned()),
    })
}

impl WeightSource for VarBuilder<'_> {
    fn tensor(&self, key: &str) -> Result<HostTensor<'_>> {
        host(self.get_unchecked(key)?)
    }
    fn contains(&self, key: &str) -> bool {
        VarBuilder::contains(self, key)
    }
    fn lora(&self, key: &str) -> Result<Option<LoraPair<'_>>> {
        Ok(match VarBuilder::lora(self, key)? {
            None => None,
            Some(l) => Some(LoraPair {
                a: host(l.a)?,
                b: host(l.b)?,
                scale: l.scale,
            }),
        })
    }
    fn release(&self, key: &str) {
        VarBuilder::release(self, key)
    }
}

impl<B: Backend> TrackModel<B> {
    /// Build the model from planned checkpoint files and the null text context [L, text_dim].
    pub fn from_weights(be: &B, w: &Weights, null_context: &HostTensor<'_>) -> Result<Self> {
        Self::from_weights_with_progress(be, w, null_context, &|_, _| {})
    }

    /// [`TrackModel::from_weights`] with load progress (see [`TrackModel::load_with_progress`]).
    pub fn from_weights_with_progress(
        be: &B,
        w: &Weights,
        null_context: &HostTensor<'_>,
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
        TrackModel::load_with_progress(be, &src, dc, vc, w.config().timestep as f32, null_context, progress)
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
