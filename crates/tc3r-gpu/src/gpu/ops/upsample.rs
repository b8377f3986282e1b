//! `upsample.wgsl`: nearest-neighbour x2 upsampling of an image batch.

use super::{grid1d, shape_err, u, uniform, want_f32, WG1D};
use crate::gpu::pipeline::Bind;
use crate::gpu::split::{self, Win};
use crate::gpu::{GpuBackend, GpuTensor};
use crate::{DType, Result};
use tc3r_shaders::UPSAMPLE;

const BINDS: &[Bind] = &[Bind::Ro, Bind::Rw, Bind::Uniform];

uniform!(
    /// `Params` of `upsample.wgsl`: `n` input values in rows of `w`.
    UpsampleParams {
        n: u32,
        w: u32,
        _p0: u32,
        _p1: u32,
    }
);

pub(crate) fn upsample_nearest2(be: &GpuBackend, x: &GpuTensor) -> Result<GpuTensor> {
    const OP: &str = "upsample_nearest2";
    want_f32(OP, "x", x)?;
    let [b, c, h, w] = x.shape[..] else {
        return shape_err(OP, format!("x {:?} must be [B, C, H, W]", x.shape));
    };
    let out = be.alloc(OP, &[b, c, 2 * h, 2 * w], DType::F32)?;
    let numel = b * c * h * w;
    if numel == 0 {
        return Ok(out);
    }
    let k = be.kernel(UPSAMPLE, "upsample2", BINDS, &[("WG", WG1D as f64)])?;
    let params = |n: usize| UpsampleParams {
        n: u(n),
        w: u(w),
        ..bytemuck::Zeroable::zeroed()
    };
    // Rows of x [B C H, W] and the pairs of rows of out [B C 2H, 2W] they fill.
    let (xb, ob) = ((w * 4) as u64, (w * 16) as u64);
    match split::row_chunks(be, OP, &x.shape, b * c * h, &[xb, ob])? {
        None => be.dispatch(OP, &k, &[Some(x), Some(&out)], &params(numel), grid1d(numel, WG1D))?,
        Some(pieces) => {
            for (s, e) in pieces {
                let bufs = [Some(Win::rows(x, s, e, xb)), Some(Win::rows(&out, s, e, ob))];
                let n = (e - s) * w;
                be.dispatch_win(OP, &k, &bufs, &params(n), grid1d(n, WG1D))?;
            }
        }
    }
    Ok(out)
}
