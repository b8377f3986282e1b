//! `shaders/attention.wgsl`: flash attention (online softmax over key tiles of 64, the score
//! tile in workgroup memory, q/k/v read straight from storage into register blocks). The entry
//! point is `shaders/attention_subgroup.wgsl` on devices whose subgroups are exactly 8 wide (the
//! workgroup's size), else `shaders/attention_entry.wgsl`.

use super::{shape_err, want_f32, Uniform};
use crate::gpu::pipeline::{Bind, ATTENTION, ATTENTION_SUBGROUP};
use crate::gpu::{GpuBackend, GpuTensor};
use crate::{DType, Result};

const BINDS: &[Bind] = &[Bind::Ro, Bind::Ro, Bind::Ro, Bind::Rw, Bind::Uniform];
/// Query rows per workgroup (`BQ` in the shader: 8 invocations of 16 rows x 8 keys / 16 columns).
const BQ: usize = 16;
/// Output columns per workgroup (`DVC` in the shader); larger dv runs several chunks.
const DVC: usize = 128;

/// Op struct of the attention shader. Uniform: `nq, nk, h, d, dv, scale, _, _`.
pub(crate) struct Attention;

impl Attention {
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
        // Vector loads along d / dv where rows are whole vec4s.
        let consts = [
            ("D4", d.is_multiple_of(4) as u32 as f64),
            ("V4", dv.is_multiple_of(4) as u32 as f64),
        ];
        let shader = if be.features().subgroup_size == Some(8) {
            ATTENTION_SUBGROUP
        } else {
            ATTENTION
        };
        let kernel = be.kernel(shader, "attention", BINDS, &consts)?;
        let u = Uniform::new().u(nq).u(nk).u(h).u(d).u(dv).f(scale).u(0).u(0);
        let groups = [nq.div_ceil(BQ) as u32, (b * h) as u32, dv.div_ceil(DVC) as u32];
        be.dispatch(OP, &kernel, &[Some(q), Some(k), Some(v), Some(&out)], u.bytes(), groups)?;
        Ok(out)
    }
}
