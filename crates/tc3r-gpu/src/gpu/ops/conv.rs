//! `shaders/conv2d.wgsl`: 2D convolution (implicit GEMM, any kernel / stride / zero padding).
//! The entry point is `shaders/conv2d_subgroup.wgsl` on devices with one fixed subgroup size of
//! at least 8, else `shaders/conv2d_entry.wgsl`.

use super::{check_u32, dtype_code, shape_err, tile_workgroup, want_f32, Uniform};
use crate::gpu::pipeline::{Bind, CONV2D, CONV2D_SUBGROUP};
use crate::gpu::{GpuBackend, GpuTensor};
use crate::{DType, Error, Result};

/// x, weight, bias, out, uniform, x again (vec4 view), the blocked weight for ROW3.
const BINDS: &[Bind] = &[
    Bind::Ro,
    Bind::Ro,
    Bind::Ro,
    Bind::Rw,
    Bind::Uniform,
    Bind::Ro,
    Bind::Ro,
];
/// Output channels x pixels per invocation (`TM` x `TN` in the shader).
const TM: usize = 8;
const TN: usize = 8;

/// Op struct of the conv2d shader. Uniform: `batch, c, h, w, o, ho, wo, kh, kw, stride,
/// pad_top, pad_left`.
pub(crate) struct Conv2d;

impl Conv2d {
    pub(crate) fn run(
        be: &GpuBackend,
        x: &GpuTensor,
        w: &GpuTensor,
        b: Option<&GpuTensor>,
        stride: usize,
        pad: [usize; 4],
    ) -> Result<GpuTensor> {
        const OP: &str = "conv2d";
        want_f32(OP, "x", x)?;
        check_u32(OP, w)?;
        let (&[bn, c, h, wd], &[o, cw, kh, kw]) = (&x.shape[..], &w.shape[..]) else {
            return shape_err(
                OP,
                format!(
                    "x {:?} must be [B, C, H, W] and weight {:?} [O, C, kh, kw]",
                    x.shape, w.shape
                ),
            );
        };
        if c != cw {
            return shape_err(
                OP,
                format!("x {:?} has {c} channels but weight {:?} expects {cw}", x.shape, w.shape),
            );
        }
        if stride == 0 {
            return Err(Error::Invalid {
                op: OP,
                detail: "stride must be at least 1".into(),
            });
        }
        let [pt, pb, pl, pr] = pad;
        let (hp, wp) = (h + pt + pb, wd + pl + pr);
        if kh == 0 || kw == 0 || hp < kh || wp < kw {
            return shape_err(
                OP,
                format!(
                    "kernel {kh}x{kw} of weight {:?} does not fit x {:?} padded by {pad:?}",
                    w.shape, x.shape
                ),
            );
        }
        if let Some(b) = b {
            want_f32(OP, "bias", b)?;
            if b.shape != [o] {
                return shape_err(OP, format!("bias {:?} must be [{o}] for weight {:?}", b.shape, w.shape));
            }
        }
        // 3x3 stride 1: tiles of 8 consecutive pixels of one output row (shared input loads).
        let row3 = kh == 3 && kw == 3 && stride == 1;
        if w.conv3x3_blocked && !row3 {
            return Err(Error::Invalid {
                op: OP,
                detail: format!(
                    "weight {:?} was uploaded blocked for 3x3 stride 1, not stride {stride}",
                    w.shape
                ),
            });
        }
        let ho = (hp - kh) / stride + 1;
        let wo = (wp - kw) / stride + 1;
        let out = be.alloc(OP, &[bn, o, ho, wo], DType::F32)?;
        // 8 x 8 invocations of 8 channels x 8 pixels; see tile_workgroup.
        let (wg_x, wg_y, subgroup) = tile_workgroup(be, o);
        // Aligned vec4 input loads: rows of whole vec4s, output column 0 reads input column -1.
        let x4 = row3 && wd.is_multiple_of(4) && pl == 1;
        let consts = [
            ("WG_X", wg_x as f64),
            ("WG_Y", wg_y as f64),
            ("W_DTYPE", dtype_code(w.dtype)),
            ("HAS_BIAS", b.is_some() as u32 as f64),
            ("ROW3", row3 as u32 as f64),
            ("X4", x4 as u32 as f64),
            // The blocked weight keeps its dtype; one blocked per call is f32.
            ("WP_DTYPE", if w.conv3x3_blocked { dtype_code(w.dtype) } else { 0.0 }),
        ];
        let shader = if subgroup { CONV2D_SUBGROUP } else { CONV2D };
        let kernel = be.kernel(shader, "conv2d", BINDS, &consts)?;
        let u = Uniform::new()
            .u(bn)
            .u(c)
            .u(h)
            .u(wd)
            .u(o)
            .u(ho)
            .u(wo)
            .u(kh)
            .u(kw)
            .u(stride)
            .u(pt)
            .u(pl);
        let tiles = if row3 {
            bn * ho * wo.div_ceil(TN)
        } else {
            (bn * ho * wo).div_ceil(TN)
        };
        let groups = [tiles.div_ceil(wg_x) as u32, o.div_ceil(wg_y * TM) as u32, 1];
        if row3 && w.conv3x3_blocked {
            // Blocked once at upload (`Backend::upload_conv2d_weight`): nothing to prepare.
            let bufs = [Some(x), None, b, Some(&out), Some(x), Some(w)];
            be.dispatch(OP, &kernel, &bufs, u.bytes(), groups)?;
        } else if row3 {
            // A weight uploaded as given: one pass blocks it into a temporary of f32 (see
            // pack_w3), alive from after `out` to the end of the call.
            let n = o.div_ceil(TM) * TM * c * 9;
            let packed = be.alloc(OP, &[n], DType::F32)?;
            let pack = be.kernel(CONV2D, "pack_w3", BINDS, &[("W_DTYPE", dtype_code(w.dtype))])?;
            let pack_groups = [1, c as u32, o.div_ceil(TM) as u32];
            be.dispatch(OP, &pack, &[None, Some(w), None, Some(&packed)], u.bytes(), pack_groups)?;
            let bufs = [Some(x), None, b, Some(&out), Some(x), Some(&packed)];
            be.dispatch(OP, &kernel, &bufs, u.bytes(), groups)?;
        } else {
            be.dispatch(OP, &kernel, &[Some(x), Some(w), b, Some(&out)], u.bytes(), groups)?;
        }
        Ok(out)
    }
}
