//! 3D rotary position embedding.

use super::{need_act, need_rank, CpuBackend, CpuTensor};
use crate::error::{shape_err, Result};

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
