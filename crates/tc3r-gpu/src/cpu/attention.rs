//! Attention with the full score row in f64 (no flash-style tiling).

use super::{need_act, need_rank, CpuBackend, CpuTensor};
use crate::backend::DType;
use crate::error::{shape_err, Result};

pub(super) fn attention(
    be: &CpuBackend,
    q: &CpuTensor,
    k: &CpuTensor,
    v: &CpuTensor,
    scale: f32,
    out_dtype: DType,
) -> Result<CpuTensor> {
    const OP: &str = "attention";
    for (name, t) in [("q", q), ("k", k), ("v", v)] {
        need_act(OP, t)?;
        need_rank(OP, name, t, 4)?;
    }
    let (b, nq, h, d) = (q.shape[0], q.shape[1], q.shape[2], q.shape[3]);
    let nk = k.shape[1];
    let dv = v.shape[3];
    if k.shape != [b, nk, h, d] || v.shape[..3] != [b, nk, h] || nk == 0 {
        return shape_err(
            OP,
            format!(
                "q {:?}, k {:?}, v {:?}: need k [B, Nk, H, d] and v [B, Nk, H, dv] with Nk > 0",
                q.shape, k.shape, v.shape
            ),
        );
    }
    let (qd, kd, vd) = (q.data(), k.data(), v.data());
    let mut out = vec![0f32; b * nq * h * dv];
    let mut scores = vec![0f64; nk];
    for bi in 0..b {
        for hh in 0..h {
            for i in 0..nq {
                let qo = ((bi * nq + i) * h + hh) * d;
                let mut mx = f64::NEG_INFINITY;
                for (j, s) in scores.iter_mut().enumerate() {
                    let ko = ((bi * nk + j) * h + hh) * d;
                    let dot: f64 = (0..d).map(|c| qd[qo + c] as f64 * kd[ko + c] as f64).sum();
                    *s = dot * scale as f64;
                    mx = mx.max(*s);
                }
                let mut den = 0.0;
                for s in scores.iter_mut() {
                    *s = (*s - mx).exp();
                    den += *s;
                }
                let oo = ((bi * nq + i) * h + hh) * dv;
                for c in 0..dv {
                    let acc: f64 = (0..nk)
                        .map(|j| scores[j] * vd[((bi * nk + j) * h + hh) * dv + c] as f64)
                        .sum();
                    out[oo + c] = (acc / den) as f32;
                }
            }
        }
    }
    be.make_as(OP, &[b, nq, h, dv], out, out_dtype)
}
