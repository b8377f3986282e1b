//! `embedding.wgsl`: the DiT's sinusoidal timestep embedding.

use super::{grid1d, shape_err, uniform, WG1D};
use crate::gpu::pipeline::Bind;
use crate::gpu::{GpuBackend, GpuTensor};
use crate::{DType, Result};
use tc3r_shaders::EMBEDDING;

const BINDS: &[Bind] = &[Bind::Rw, Bind::Uniform];

uniform!(
    /// `Params` of `embedding.wgsl`: half the dimension, and the timestep.
    EmbeddingParams {
        half: u32,
        t: f32,
        _p0: u32,
        _p1: u32,
    }
);

/// `[cos(t f_i), sin(t f_i)]` of size `dim` (even).
pub(crate) fn timestep_embedding(be: &GpuBackend, t: f32, dim: usize) -> Result<GpuTensor> {
    const OP: &str = "timestep_embedding";
    if dim == 0 || !dim.is_multiple_of(2) {
        return shape_err(OP, format!("dim {dim} must be even and positive"));
    }
    let out = be.alloc(OP, &[dim], DType::F32)?;
    let kernel = be.kernel(EMBEDDING, "timestep_embedding", BINDS, &[("WG", WG1D as f64)])?;
    let params = EmbeddingParams {
        half: super::u(dim / 2),
        t,
        ..bytemuck::Zeroable::zeroed()
    };
    be.dispatch(OP, &kernel, &[Some(&out)], &params, grid1d(dim / 2, WG1D))?;
    Ok(out)
}
