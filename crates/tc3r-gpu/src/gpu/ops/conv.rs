//! `shaders/conv2d.wgsl`: 2D convolution (implicit GEMM, any kernel / stride / zero padding).

use super::{check_u32, dtype_code, shape_err, want_f32, Uniform};
use crate::gpu::pipeline::{Bind, CONV2D};
use crate::gpu::{GpuBackend, GpuTensor};
use crate::{DType, Error, Result};

const BINDS: &[Bind] = &[Bind::Ro, Bind::Ro, Bind::Ro, Bind::Rw, Bind::Uniform];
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
        let ho = (hp - kh) / stride + 1;
        let wo = (wp - kw) / stride + 1;
        let out = be.alloc(OP, &[bn, o, ho, wo], DType::F32)?;
        // 8 x 8 invocations of 8 channels x 8 pixels; fewer rows of invocations for few channels.
        let wg_x = 8usize;
        let wg_y = o.div_ceil(TM).next_power_of_two().min(8);
        // 3x3 stride 1: tiles of 8 consecutive pixels of one output row (shared input loads).
        let row3 = kh == 3 && kw == 3 && stride == 1;
        let consts = [
            ("WG_X", wg_x as f64),
            ("WG_Y", wg_y as f64),
            ("W_DTYPE", dtype_code(w.dtype)),
            ("HAS_BIAS", b.is_some() as u32 as f64),
            ("ROW3", row3 as u32 as f64),
        ];
        let kernel = be.kernel(CONV2D, "conv2d", BINDS, &consts)?;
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
        be.dispatch(OP, &kernel, &[Some(x), Some(w), b, Some(&out)], u.bytes(), groups)?;
        Ok(out)
    }
}
