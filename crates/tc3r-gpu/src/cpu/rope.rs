//! Rotary position embeddings: 3D (`rope3d`, the DiT's) and 2D rotate-half (`rope2d`, DA3's).

use super::{need_act, need_f32, need_rank, CpuBackend, CpuTensor};
use crate::error::{shape_err, Error, Result};

pub(super) fn rope3d(be: &CpuBackend, x: &CpuTensor, pos: &CpuTensor, theta: f32) -> Result<CpuTensor> {
    const OP: &str = "rope3d";
    need_act(OP, x)?;
    need_rank(OP, "x", x, 3)?;
    let (n, h, d) = (x.shape[0], x.shape[1], x.shape[2]);
    if pos.shape != [n, 3] {
        return shape_err(
            OP,
            format!("pos must be [{n}, 3] for x {:?}, got {:?}", x.shape, pos.shape),
        );
    }
    let parts = [d - 2 * (d / 3), d / 3, d / 3];
    if parts.iter().any(|m| m % 2 != 0) {
        return shape_err(
            OP,
            format!("head dim {d} splits into {parts:?}; every part must be even"),
        );
    }
    let mut out = x.data().to_vec();
    for t in 0..n {
        let mut off = 0;
        for (axis, &m) in parts.iter().enumerate() {
            let p = pos.data()[t * 3 + axis] as f64;
            for i in 0..m / 2 {
                let ang = p * (theta as f64).powf(-((2 * i) as f64) / m as f64);
                let (s, c) = ang.sin_cos();
                for hh in 0..h {
                    let base = (t * h + hh) * d + off + 2 * i;
                    let (a, b) = (x.data()[base] as f64, x.data()[base + 1] as f64);
                    out[base] = (a * c - b * s) as f32;
                    out[base + 1] = (a * s + b * c) as f32;
                }
            }
            off += m;
        }
    }
    be.make_as(OP, &x.shape, out, x.dtype)
}

pub(super) fn rope2d(be: &CpuBackend, x: &CpuTensor, pos: &CpuTensor, theta: f32) -> Result<CpuTensor> {
    const OP: &str = "rope2d";
    need_f32(OP, x)?;
    need_f32(OP, pos)?;
    need_rank(OP, "x", x, 3)?;
    let (n, h, d) = (x.shape[0], x.shape[1], x.shape[2]);
    if pos.shape != [n, 2] {
        return shape_err(
            OP,
            format!("pos must be [{n}, 2] for x {:?}, got {:?}", x.shape, pos.shape),
        );
    }
    if d % 4 != 0 {
        return shape_err(
            OP,
            format!(
                "head dim {d} of x {:?} must be a multiple of 4 (two halves of pairs)",
                x.shape
            ),
        );
    }
    if theta.is_nan() || theta <= 0.0 {
        return Err(Error::Invalid {
            op: OP,
            detail: format!("theta {theta} must be positive"),
        });
    }
    let m = d / 2;
    let mut out = x.data().to_vec();
    for t in 0..n {
        for part in 0..2 {
            let p = pos.data()[t * 2 + part] as f64;
            for j in 0..m / 2 {
                let ang = p * (theta as f64).powf(-((2 * j) as f64) / m as f64);
                let (s, c) = ang.sin_cos();
                for hh in 0..h {
                    let i0 = (t * h + hh) * d + part * m + j;
                    let i1 = i0 + m / 2;
                    let (a, b) = (x.data()[i0] as f64, x.data()[i1] as f64);
                    out[i0] = (a * c - b * s) as f32;
                    out[i1] = (b * c + a * s) as f32;
                }
            }
        }
    }
    Ok(be.make(&x.shape, out))
}
