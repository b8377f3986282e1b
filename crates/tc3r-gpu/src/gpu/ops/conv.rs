//! `shaders/conv2d.wgsl`: 2D convolution (implicit GEMM, any kernel / stride / zero padding).

use super::{check_u32, dtype_code, shape_err, want_f32, Uniform};
use crate::gpu::pipeline::{Bind, CONV2D};
use crate::gpu::{GpuBackend, GpuTensor};
use crate::{DType, Error, Result};

const BINDS: &[Bind] = &[Bind::Ro, Bind::Ro, Bind::Ro, Bind::Rw, Bind::Uniform];
const TM: usize = 4;
const TN: usize = 4;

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
        let wg_x = 16usize;
        let wg_y = if o <= 16 { 4usize } else { 16 };
        let consts = [
            ("WG_X", wg_x as f64),
            ("WG_Y", wg_y as f64),
            ("BK", 16.0),
            ("W_DTYPE", dtype_code(w.dtype)),
            ("HAS_BIAS", b.is_some() as u32 as f64),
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
        let n = bn * ho * wo;
        let groups = [n.div_ceil(wg_x * TN) as u32, o.div_ceil(wg_y * TM) as u32, 1];
        be.dispatch(OP, &kernel, &[Some(x), Some(w), b, Some(&out)], u.bytes(), groups)?;
        Ok(out)
    }
}
