//! The sinusoidal timestep embedding.

use super::{CpuBackend, CpuTensor};
use crate::error::{Error, Result};

pub(super) fn timestep_embedding(be: &CpuBackend, t: f32, dim: usize) -> Result<CpuTensor> {
    if dim == 0 || !dim.is_multiple_of(2) {
        return Err(Error::Invalid {
            op: "timestep_embedding",
            detail: format!("dim {dim} must be even and positive"),
        });
    }
    let half = dim / 2;
    let mut out = vec![0f32; dim];
    for i in 0..half {
        let f = 10000f64.powf(-(i as f64) / half as f64);
        out[i] = (t as f64 * f).cos() as f32;
        out[half + i] = (t as f64 * f).sin() as f32;
    }
    Ok(be.make(&[dim], out))
}
