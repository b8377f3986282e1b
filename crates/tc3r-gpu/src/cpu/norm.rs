//! LayerNorm, RMSNorm and LayerNorm + modulate over the last axis, in f64.

use super::{need_act, need_f32, need_vec, rows_of, CpuBackend, CpuTensor};
use crate::backend::{check_activation_out, Backend, DType};
use crate::error::{Error, Result};

pub(super) fn layer_norm(
    be: &CpuBackend,
    x: &CpuTensor,
    weight: Option<&CpuTensor>,
    bias: Option<&CpuTensor>,
    eps: f32,
    out_dtype: DType,
) -> Result<CpuTensor> {
    const OP: &str = "layer_norm";
    need_act(OP, x)?;
    let (m, d) = rows_of(OP, x)?;
    for (name, t) in [("weight", weight), ("bias", bias)] {
        if let Some(t) = t {
            need_f32(OP, t)?;
            need_vec(OP, name, t, d)?;
        }
    }
    let mut out = vec![0f32; m * d];
    for i in 0..m {
        let r = &x.data()[i * d..(i + 1) * d];
        let mean = r.iter().map(|&v| v as f64).sum::<f64>() / d as f64;
        let var = r.iter().map(|&v| (v as f64 - mean).powi(2)).sum::<f64>() / d as f64;
        let inv = 1.0 / (var + eps as f64).sqrt();
        for j in 0..d {
            let mut y = (r[j] as f64 - mean) * inv;
            if let Some(w) = weight {
                y *= w.data()[j] as f64;
            }
            if let Some(b) = bias {
                y += b.data()[j] as f64;
            }
            out[i * d + j] = y as f32;
        }
    }
    be.make_as(OP, &x.shape, out, out_dtype)
}

pub(super) fn rms_norm(be: &CpuBackend, x: &CpuTensor, weight: &CpuTensor, eps: f32) -> Result<CpuTensor> {
    const OP: &str = "rms_norm";
    need_act(OP, x)?;
    let (m, d) = rows_of(OP, x)?;
    need_f32(OP, weight)?;
    need_vec(OP, "weight", weight, d)?;
    let mut out = vec![0f32; m * d];
    for i in 0..m {
        let r = &x.data()[i * d..(i + 1) * d];
        let ms = r.iter().map(|&v| (v as f64).powi(2)).sum::<f64>() / d as f64;
        let inv = 1.0 / (ms + eps as f64).sqrt();
        for j in 0..d {
            out[i * d + j] = (r[j] as f64 * inv * weight.data()[j] as f64) as f32;
        }
    }
    be.make_as(OP, &x.shape, out, x.dtype)
}

pub(super) fn layer_norm_modulate(
    be: &CpuBackend,
    x: &CpuTensor,
    shift: &CpuTensor,
    scale: &CpuTensor,
    eps: f32,
    out_dtype: DType,
) -> Result<CpuTensor> {
    const OP: &str = "layer_norm_modulate";
    check_activation_out(OP, out_dtype, &x.shape)?;
    let y = be.layer_norm_as(x, None, None, eps, DType::F32)?;
    let m = be.modulate(&y, shift, scale).map_err(|e| match e {
        Error::Shape { detail, .. } => Error::Shape { op: OP, detail },
        e => e,
    })?;
    if out_dtype == DType::F32 {
        return Ok(m);
    }
    be.make_as(OP, &m.shape, m.data().to_vec(), out_dtype)
}
