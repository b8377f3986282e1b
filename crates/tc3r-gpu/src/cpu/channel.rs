//! Channel mean and channel RMS norm (+ SiLU) of image batches.

use super::{need_f32, need_rank, need_vec, silu, CpuBackend, CpuTensor};
use crate::backend::TensorLike;
use crate::error::Result;

pub(super) fn channel_mean(be: &CpuBackend, x: &CpuTensor) -> Result<CpuTensor> {
    const OP: &str = "channel_mean";
    need_f32(OP, x)?;
    need_rank(OP, "x", x, 3)?;
    let (b, c, p) = (x.shape[0], x.shape[1], x.shape[2]);
    let mut out = vec![0f32; b * p];
    for bi in 0..b {
        for pi in 0..p {
            let s: f64 = (0..c).map(|ci| x.data()[(bi * c + ci) * p + pi] as f64).sum();
            out[bi * p + pi] = (s / c as f64) as f32;
        }
    }
    Ok(be.make(&[b, p], out))
}

pub(super) fn channel_rms_norm(
    be: &CpuBackend,
    x: &CpuTensor,
    gamma: &CpuTensor,
    silu_after: bool,
) -> Result<CpuTensor> {
    const OP: &str = "channel_rms_norm";
    need_f32(OP, x)?;
    need_rank(OP, "x", x, 4)?;
    let (b, c, p) = (x.shape[0], x.shape[1], x.shape[2] * x.shape[3]);
    need_vec(OP, "gamma", gamma, c)?;
    let mut out = vec![0f32; x.numel()];
    for bi in 0..b {
        for pi in 0..p {
            let idx = |ci: usize| (bi * c + ci) * p + pi;
            let norm = (0..c)
                .map(|ci| (x.data()[idx(ci)] as f64).powi(2))
                .sum::<f64>()
                .sqrt()
                .max(1e-12);
            for ci in 0..c {
                let y = x.data()[idx(ci)] as f64 / norm * (c as f64).sqrt() * gamma.data()[ci] as f64;
                out[idx(ci)] = if silu_after { silu(y) } else { y } as f32;
            }
        }
    }
    Ok(be.make(&x.shape, out))
}
