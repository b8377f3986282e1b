//! `shaders/channel.wgsl`: channel RMS norm (+ SiLU) and channel mean.

use super::{grid1d, shape_err, want_f32, Uniform, WG1D};
use crate::gpu::pipeline::{Bind, CHANNEL};
use crate::gpu::{GpuBackend, GpuTensor};
use crate::{DType, Result};

const BINDS: &[Bind] = &[Bind::Ro, Bind::Ro, Bind::Rw, Bind::Uniform];

/// Op struct of the channel shader. Uniform: `b, c, p, _`.
pub(crate) struct Channel;

impl Channel {
    pub(crate) fn rms_norm(be: &GpuBackend, x: &GpuTensor, gamma: &GpuTensor, silu: bool) -> Result<GpuTensor> {
        const OP: &str = "channel_rms_norm";
        want_f32(OP, "x", x)?;
        want_f32(OP, "gamma", gamma)?;
        let [b, c, h, w] = x.shape[..] else {
            return shape_err(OP, format!("x {:?} must be [B, C, H, W]", x.shape));
        };
        if gamma.shape != [c] {
            return shape_err(OP, format!("gamma {:?} must be [{c}] for x {:?}", gamma.shape, x.shape));
        }
        let out = be.alloc(OP, &x.shape, DType::F32)?;
        // Four pixels per thread as one vec4 when rows of pixels are whole vec4s.
        let v4 = (h * w).is_multiple_of(4);
        let k = be.kernel(
            CHANNEL,
            "channel_rms_norm",
            BINDS,
            &[
                ("WG", WG1D as f64),
                ("SILU", silu as u32 as f64),
                ("V4", v4 as u32 as f64),
            ],
        )?;
        let u = Uniform::new().u(b).u(c).u(h * w).u(0);
        let threads = if v4 { b * h * w / 4 } else { b * h * w };
        be.dispatch(
            OP,
            &k,
            &[Some(x), Some(gamma), Some(&out)],
            u.bytes(),
            grid1d(threads, WG1D),
        )?;
        Ok(out)
    }

    pub(crate) fn mean(be: &GpuBackend, x: &GpuTensor) -> Result<GpuTensor> {
        const OP: &str = "channel_mean";
        want_f32(OP, "x", x)?;
        let [b, c, p] = x.shape[..] else {
            return shape_err(OP, format!("x {:?} must be [B, C, P]", x.shape));
        };
        if c == 0 {
            return shape_err(OP, format!("x {:?} has no channels", x.shape));
        }
        let out = be.alloc(OP, &[b, p], DType::F32)?;
        let k = be.kernel(CHANNEL, "channel_mean", BINDS, &[("WG", WG1D as f64)])?;
        let u = Uniform::new().u(b).u(c).u(p).u(0);
        be.dispatch(OP, &k, &[Some(x), None, Some(&out)], u.bytes(), grid1d(b * p, WG1D))?;
        Ok(out)
    }
}
