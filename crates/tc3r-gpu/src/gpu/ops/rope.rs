//! `shaders/rope.wgsl`: rotary position embeddings. 3D (`rope3d`, the DiT's) on f32 or on an
//! activation stored as f16 (the output has the input's dtype); 2D rotate-half (`rope2d`, DA3's)
//! on f32.

use super::{grid1d, is_f16, shape_err, u, uniform, want_act, want_f32, WG1D};
use crate::gpu::pipeline::Bind;
use crate::gpu::split::{self, Win};
use crate::gpu::{GpuBackend, GpuTensor};
use crate::Result;
use tc3r_shaders::ROPE;

const BINDS: &[Bind] = &[Bind::Ro, Bind::Ro, Bind::Rw, Bind::Uniform];

uniform!(
    /// `Params` of `shaders/rope.wgsl`.
    RopeParams {
        n: u32,
        h: u32,
        d: u32,
        _p0: u32,
        log2_theta: f32,
        _p1: u32,
        _p2: u32,
        _p3: u32,
    }
);

/// Check `theta`, then dispatch `entry` of the rope shader over `x` [N, H, d] and `pos`
/// [N, p] (one thread per rotated pair, `d / 2` per head), over row pieces when an operand
/// exceeds a binding window.
fn dispatch(
    be: &GpuBackend,
    op: &'static str,
    entry: &'static str,
    x: &GpuTensor,
    pos: &GpuTensor,
    theta: f32,
) -> Result<GpuTensor> {
    let (n, h, d) = (x.shape[0], x.shape[1], x.shape[2]);
    if theta.is_nan() || theta <= 0.0 {
        return Err(crate::Error::Invalid {
            op,
            detail: format!("theta {theta} must be positive"),
        });
    }
    let out = be.alloc(op, &x.shape, x.dtype)?;
    let k = be.kernel(ROPE, entry, BINDS, &[("WG", WG1D as f64), ("F16", is_f16(x.dtype))])?;
    let params = |n: usize| RopeParams {
        n: u(n),
        h: u(h),
        d: u(d),
        log2_theta: theta.log2(),
        ..bytemuck::Zeroable::zeroed()
    };
    let (xb, pb) = ((h * d * x.dtype.size()) as u64, (pos.shape[1] * 4) as u64);
    match split::row_chunks(be, op, &x.shape, n, &[xb, pb])? {
        None => be.dispatch(
            op,
            &k,
            &[Some(x), Some(pos), Some(&out)],
            &params(n),
            grid1d(n * h * d / 2, WG1D),
        )?,
        Some(pieces) => {
            for (s, e) in pieces {
                let bufs = [
                    Some(Win::rows(x, s, e, xb)),
                    Some(Win::rows(pos, s, e, pb)),
                    Some(Win::rows(&out, s, e, xb)),
                ];
                be.dispatch_win(op, &k, &bufs, &params(e - s), grid1d((e - s) * h * d / 2, WG1D))?;
            }
        }
    }
    Ok(out)
}

pub(crate) fn rope3d(be: &GpuBackend, x: &GpuTensor, pos: &GpuTensor, theta: f32) -> Result<GpuTensor> {
    const OP: &str = "rope3d";
    want_act(OP, "x", x)?;
    want_f32(OP, "pos", pos)?;
    let [n, _, d] = x.shape[..] else {
        return shape_err(OP, format!("x {:?} must be [N, H, d]", x.shape));
    };
    if pos.shape != [n, 3] {
        return shape_err(OP, format!("pos {:?} must be [{n}, 3] for x {:?}", pos.shape, x.shape));
    }
    let m1 = d / 3;
    let m0 = d - 2 * m1;
    if m0 % 2 != 0 || m1 % 2 != 0 {
        return shape_err(
            OP,
            format!(
                "head dim {d} of x {:?} splits into parts {m0}, {m1}, {m1}: each must be even",
                x.shape
            ),
        );
    }
    dispatch(be, OP, "rope3d", x, pos, theta)
}

pub(crate) fn rope2d(be: &GpuBackend, x: &GpuTensor, pos: &GpuTensor, theta: f32) -> Result<GpuTensor> {
    const OP: &str = "rope2d";
    want_f32(OP, "x", x)?;
    want_f32(OP, "pos", pos)?;
    let [n, _, d] = x.shape[..] else {
        return shape_err(OP, format!("x {:?} must be [N, H, d]", x.shape));
    };
    if pos.shape != [n, 2] {
        return shape_err(OP, format!("pos {:?} must be [{n}, 2] for x {:?}", pos.shape, x.shape));
    }
    if !d.is_multiple_of(4) {
        return shape_err(
            OP,
            format!(
                "head dim {d} of x {:?} must be a multiple of 4 (two halves of pairs)",
                x.shape
            ),
        );
    }
    dispatch(be, OP, "rope2d", x, pos, theta)
}
