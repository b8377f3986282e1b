//! `shaders/attention.wgsl`: flash attention (online softmax, K/V tiles in workgroup memory).

use super::{shape_err, want_f32, Uniform};
use crate::gpu::pipeline::{Bind, ATTENTION};
use crate::gpu::{GpuBackend, GpuTensor};
use crate::{DType, Result};

const BINDS: &[Bind] = &[Bind::Ro, Bind::Ro, Bind::Ro, Bind::Rw, Bind::Uniform];
const BQ: usize = 16;
/// Output columns per workgroup (`DVC` in the shader); larger dv runs several chunks.
const DVC: usize = 128;

/// Op struct of the attention shader. Uniform: `nq, nk, h, d, dv, scale, _, _`.
pub(crate) struct Attention;

impl Attention {
    /// Key-tile length and head-dim chunk: 32 keys per tile (fewer barriers per key) when it
    /// fits the device's workgroup memory, else 16. The chunk stays at 32: on llvmpipe (Mesa
    /// 22.3, LLVM 15) chunks of 64 or 128 gave wrong results once Nk * d passed ~1.5M elements,
    /// a miscompile or kernel bug not yet understood, while 32 matches the reference everywhere.
    fn tiles(limit: usize, _d: usize) -> (usize, usize) {
        let dc = 32;
        for bkv in [32, 16] {
            let bytes = 4 * (BQ * dc + bkv * dc + bkv * DVC + BQ * bkv + 3 * BQ);
            if bytes <= limit {
                return (bkv, dc);
            }
        }
        (16, dc)
    }

    pub(crate) fn run(be: &GpuBackend, q: &GpuTensor, k: &GpuTensor, v: &GpuTensor, scale: f32) -> Result<GpuTensor> {
        const OP: &str = "attention";
        want_f32(OP, "q", q)?;
        want_f32(OP, "k", k)?;
        want_f32(OP, "v", v)?;
        let (&[b, nq, h, d], &[bk, nk, hk, dk], &[bv, nv, hv, dv]) = (&q.shape[..], &k.shape[..], &v.shape[..]) else {
            return shape_err(
                OP,
                format!("q {:?}, k {:?}, v {:?} must be [B, N, H, d]", q.shape, k.shape, v.shape),
            );
        };
        if bk != b || bv != b || hk != h || hv != h || dk != d || nv != nk {
            return shape_err(
                OP,
                format!(
                    "q {:?}, k {:?}, v {:?} disagree (B, H, d of q and k; N of k and v)",
                    q.shape, k.shape, v.shape
                ),
            );
        }
        if nk == 0 {
            return shape_err(OP, format!("k {:?} has no keys", k.shape));
        }
        let out = be.alloc(OP, &[b, nq, h, dv], DType::F32)?;
        let (bkv, dc) = Self::tiles(be.limits().max_compute_workgroup_storage_size as usize, d);
        let consts = [
            ("BQ", BQ as f64),
            ("BKV", bkv as f64),
            ("DC", dc as f64),
            ("WG", (BQ * 8) as f64),
        ];
        let kernel = be.kernel(ATTENTION, "attention", BINDS, &consts)?;
        let u = Uniform::new().u(nq).u(nk).u(h).u(d).u(dv).f(scale).u(0).u(0);
        let groups = [nq.div_ceil(BQ) as u32, (b * h) as u32, dv.div_ceil(DVC) as u32];
        be.dispatch(OP, &kernel, &[Some(q), Some(k), Some(v), Some(&out)], u.bytes(), groups)?;
        Ok(out)
    }
}
