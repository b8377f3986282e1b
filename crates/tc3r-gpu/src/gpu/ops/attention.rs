//! Flash attention. The CPU kernel family runs `shaders/attention.wgsl` (workgroups of 8,
//! online softmax over key tiles of 64, the score tile in workgroup memory, q/k/v read
//! straight from storage into register blocks), whose entry point is
//! `shaders/attention_subgroup.wgsl` on devices whose subgroups are exactly 8 wide (the
//! workgroup's size), else `shaders/attention_entry.wgsl`. The GPU family runs
//! `shaders/attention_tiled.wgsl` (workgroups of 64, q/k/v tiles loaded together into
//! workgroup memory, any subgroup size). Both take the same bindings, uniform and split modes,
//! and read each of q, k, v as f32 or as an activation stored as f16
//! (`shaders/attention_io.wgsl`, which also holds their bindings and uniform), and store the
//! output as f32 or f16.

use super::{is_f16, shape_err, u, uniform, want_act, want_out};
use crate::gpu::codes::SplitMode;
use crate::gpu::pipeline::Bind;
use crate::gpu::split::{self, Win};
use crate::gpu::{GpuBackend, GpuTensor, KernelFamily, Precision};
use crate::{DType, Result};
use tc3r_shaders::{tiles, Shader, ATTENTION, ATTENTION_SUBGROUP, ATTENTION_TILED};

/// q, k, v, out, uniform, the split-key statistics (the dummy when the keys are not split).
const BINDS: &[Bind] = &[Bind::Ro, Bind::Ro, Bind::Ro, Bind::Rw, Bind::Uniform, Bind::Rw];
/// Query rows per workgroup of the CPU family (8 invocations of 16 rows x 8 keys / 16 columns)
/// and of the GPU family (64 invocations of 4 rows x 4 keys / 16 columns), and output columns
/// per workgroup (larger dv runs several chunks): the kernels' own constants.
const BQ: usize = tiles::attention::BQ as usize;
const BQ_TILED: usize = tiles::attention_tiled::BQ as usize;
const DVC: usize = tiles::attention::DVC as usize;

uniform!(
    /// `Params` of `shaders/attention_io.wgsl`; `slot` is the stats slot a split piece writes.
    AttentionParams {
        nq: u32,
        nk: u32,
        h: u32,
        d: u32,
        dv: u32,
        scale: f32,
        slot: u32,
        _p1: u32,
    }
);

impl AttentionParams {
    /// Matrix-product FLOPs of one dispatch per batch item ([`crate::gpu::Work`]): `q k^T`
    /// and `p v`, 2 per multiply-add.
    pub(crate) fn flops(&self) -> u64 {
        2 * self.h as u64 * self.nq as u64 * self.nk as u64 * (self.d as u64 + self.dv as u64)
    }
}

pub(crate) fn attention(
    be: &GpuBackend,
    q: &GpuTensor,
    k: &GpuTensor,
    v: &GpuTensor,
    scale: f32,
    out_dtype: DType,
) -> Result<GpuTensor> {
    const OP: &str = "attention";
    want_act(OP, "q", q)?;
    want_act(OP, "k", k)?;
    want_act(OP, "v", v)?;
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
    want_out(OP, out_dtype, &[b, nq, h, dv])?;
    let out = be.alloc(OP, &[b, nq, h, dv], out_dtype)?;
    // Vector loads along d / dv where rows are whole vec4s.
    let mut consts = vec![
        ("D4", d.is_multiple_of(4) as u32 as f64),
        ("V4", dv.is_multiple_of(4) as u32 as f64),
        ("Q_F16", is_f16(q.dtype)),
        ("K_F16", is_f16(k.dtype)),
        ("V_F16", is_f16(v.dtype)),
        ("OUT_F16", is_f16(out_dtype)),
    ];
    // Output columns per workgroup (the grid's z): the CPU family's kernel narrows its chunk to
    // DVC / 2 where dv fits in it (NARROW in attention.wgsl: no products past dv).
    let mut chunk = DVC;
    if be.kernel_family() != KernelFamily::Gpu && dv <= DVC / 2 {
        consts.push(("NARROW", 1.0));
        chunk = DVC / 2;
    }
    let (shader, entry, bq): (Shader, &'static str, usize) = if be.kernel_family() == KernelFamily::Gpu {
        let shader = if be.precision() == Precision::F16 {
            ATTENTION_TILED.f16()
        } else {
            ATTENTION_TILED
        };
        (shader, "attention_tiled", BQ_TILED)
    } else if be.features().subgroup_size == Some(8) {
        (ATTENTION_SUBGROUP, "attention", BQ)
    } else {
        (ATTENTION, "attention", BQ)
    };
    let window = be.binding_window();
    if [q, k, v, &out].iter().all(|t| t.byte_len() <= window) {
        let kernel = be.kernel(shader, entry, BINDS, &consts)?;
        let params = AttentionParams {
            nq: u(nq),
            nk: u(nk),
            h: u(h),
            d: u(d),
            dv: u(dv),
            scale,
            slot: 0,
            _p1: 0,
        };
        let groups = [nq.div_ceil(bq) as u32, (b * h) as u32, dv.div_ceil(chunk) as u32];
        let bufs = [q, k, v, &out].map(|t| Some(Win::whole(t)));
        be.dispatch_flops(OP, &kernel, &bufs, &params, groups, b as u64 * params.flops())?;
        return Ok(out);
    }
    // Per batch item, query pieces and, when its keys or values exceed a window, key
    // pieces merged through each row's maximum and sum (see SPLIT in attention_io.wgsl).
    let align = be.window_align();
    let (qb, kb, vb, ob, sb) = (
        (h * d * q.dtype.size()) as u64,
        (h * d * k.dtype.size()) as u64,
        (h * dv * v.dtype.size()) as u64,
        (h * dv * out_dtype.size()) as u64,
        (h * 16) as u64,
    );
    let kv = [k.dtype, v.dtype];
    let scratch = split::attention_scratch_elems(&q.shape, &k.shape, &v.shape, kv, window);
    let stats = if scratch > 0 {
        Some(be.alloc(OP, &[scratch], DType::F32)?)
    } else {
        None
    };
    let qrows = if stats.is_some() {
        vec![qb, ob, sb]
    } else {
        vec![qb, ob]
    };
    let qp = split::chunks_within(OP, &q.shape, nq, &qrows, window, align)?;
    let kp = if stats.is_some() {
        split::chunks_within(OP, &k.shape, nk, &[kb, vb], window, align)?
    } else {
        vec![(0, nk)]
    };
    if b > 1 {
        split::check_batch_aligned(OP, &q.shape, nq, &qrows, align)?;
        split::check_batch_aligned(OP, &k.shape, nk, &[kb, vb], align)?;
    }
    let modes: &[SplitMode] = match (&stats, kp.len()) {
        (None, _) => &[SplitMode::None],
        (Some(_), 1) => &[SplitMode::First],
        _ => &[SplitMode::First, SplitMode::Later],
    };
    let mut kernels = Vec::with_capacity(modes.len());
    for &mode in modes {
        let kernel = if mode == SplitMode::None {
            be.kernel(shader, entry, BINDS, &consts)?
        } else {
            let mut c = consts.to_vec();
            c.push(("SPLIT", mode.value()));
            be.kernel(shader, entry, BINDS, &c)?
        };
        kernels.push((mode, kernel));
    }
    for bi in 0..b {
        for &(qs, qe) in &qp {
            let (q0, q1) = (bi * nq + qs, bi * nq + qe);
            for (j, &(ks, ke)) in kp.iter().enumerate() {
                let (k0, k1) = (bi * nk + ks, bi * nk + ke);
                let mode = match (&stats, j) {
                    (None, _) => SplitMode::None,
                    (Some(_), 0) => SplitMode::First,
                    _ => SplitMode::Later,
                };
                let Some((_, kernel)) = kernels.iter().find(|(m, _)| *m == mode) else {
                    continue;
                };
                let params = AttentionParams {
                    nq: u(qe - qs),
                    nk: u(ke - ks),
                    h: u(h),
                    d: u(d),
                    dv: u(dv),
                    scale,
                    slot: u(j % 2),
                    _p1: 0,
                };
                let bufs = [
                    Some(Win::rows(q, q0, q1, qb)),
                    Some(Win::rows(k, k0, k1, kb)),
                    Some(Win::rows(v, k0, k1, vb)),
                    Some(Win::rows(&out, q0, q1, ob)),
                    stats.as_ref().map(|s| Win::rows(s, q0, q1, sb)),
                ];
                let groups = [(qe - qs).div_ceil(bq) as u32, h as u32, dv.div_ceil(chunk) as u32];
                be.dispatch_flops(OP, kernel, &bufs, &params, groups, params.flops())?;
            }
        }
    }
    Ok(out)
}
