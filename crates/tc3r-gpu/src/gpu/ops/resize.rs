//! `resize.wgsl`: bilinear resize with aligned corners (f32, NCHW), split over whole
//! channel planes when an operand exceeds a binding window.

use super::{grid1d, shape_err, u, uniform, want_f32, WG1D};
use crate::gpu::pipeline::Bind;
use crate::gpu::split::{self, Win};
use crate::gpu::{GpuBackend, GpuTensor};
use crate::{DType, Result};
use tc3r_shaders::RESIZE;

const BINDS: &[Bind] = &[Bind::Ro, Bind::Rw, Bind::Uniform];

uniform!(
    /// `Params` of `shaders/resize.wgsl`: `n` outputs of whole planes, input and output plane
    /// sizes, the source steps per output row and column.
    ResizeParams {
        n: u32,
        hi: u32,
        wi: u32,
        ho: u32,
        wo: u32,
        sy: f32,
        sx: f32,
        _p0: u32,
    }
);

/// The source step of an aligned-corners resize from `n_in` to `n_out` samples, in f32 as
/// PyTorch's `area_pixel_compute_scale` (0 for one output).
fn step(n_in: usize, n_out: usize) -> f32 {
    if n_out > 1 {
        (n_in - 1) as f32 / (n_out - 1) as f32
    } else {
        0.0
    }
}

pub(crate) fn resize_bilinear(be: &GpuBackend, x: &GpuTensor, h: usize, w: usize) -> Result<GpuTensor> {
    const OP: &str = "resize_bilinear";
    want_f32(OP, "x", x)?;
    let [b, c, hi, wi] = x.shape[..] else {
        return shape_err(OP, format!("x {:?} must be [B, C, H, W]", x.shape));
    };
    if h == 0 || w == 0 || hi == 0 || wi == 0 {
        return shape_err(OP, format!("x {:?} to {h} x {w}: sizes must be positive", x.shape));
    }
    let out = be.alloc(OP, &[b, c, h, w], DType::F32)?;
    super::check_u32(OP, &out)?;
    let planes = b * c;
    if planes == 0 {
        return Ok(out);
    }
    let k = be.kernel(RESIZE, "resize_bilinear", BINDS, &[("WG", WG1D as f64)])?;
    let params = |n: usize| ResizeParams {
        n: u(n),
        hi: u(hi),
        wi: u(wi),
        ho: u(h),
        wo: u(w),
        sy: step(hi, h),
        sx: step(wi, w),
        ..bytemuck::Zeroable::zeroed()
    };
    let (xb, ob) = ((hi * wi * 4) as u64, (h * w * 4) as u64);
    match split::row_chunks(be, OP, &x.shape, planes, &[xb, ob])? {
        None => be.dispatch(
            OP,
            &k,
            &[Some(x), Some(&out)],
            &params(planes * h * w),
            grid1d(planes * h * w, WG1D),
        )?,
        Some(pieces) => {
            for (s, e) in pieces {
                let bufs = [Some(Win::rows(x, s, e, xb)), Some(Win::rows(&out, s, e, ob))];
                let n = (e - s) * h * w;
                be.dispatch_win(OP, &k, &bufs, &params(n), grid1d(n, WG1D))?;
            }
        }
    }
    Ok(out)
}
