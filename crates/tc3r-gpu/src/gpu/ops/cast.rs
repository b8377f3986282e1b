//! `cast.wgsl`: conversions between f32 and packed halves on the device, for the LoRA merge
//! ([`super::gemm::LoraMerge`]): its `B` widened to f32 and its `A` transposed (f16/bf16 kept as they are), and its
//! f32 result stored in the base weight's dtype. No `Backend` op of its own.

use super::{dtype_code, grid1d, shape_err, u, uniform, WG1D};
use crate::gpu::pipeline::Bind;
use crate::gpu::{GpuBackend, GpuTensor};
use crate::{DType, Error, Result};
use tc3r_shaders::CAST;

const BINDS: &[Bind] = &[Bind::Ro, Bind::Rw, Bind::Uniform];

uniform!(
    /// `Params` of `cast.wgsl`: the element count; for `unpack_f32` the input's shape.
    CastParams {
        n: u32,
        rows: u32,
        cols: u32,
        _p0: u32,
    }
);

/// `unpack_f32`: a 2-D f32/f16/bf16 tensor `x` [rows, cols] widened to f32, transposed to
/// [cols, rows] when `transpose`.
pub(crate) fn unpack_f32(be: &GpuBackend, op: &'static str, x: &GpuTensor, transpose: bool) -> Result<GpuTensor> {
    let &[rows, cols] = &x.shape[..] else {
        return shape_err(op, format!("{:?} must be 2-D to unpack", x.shape));
    };
    let shape = if transpose { [cols, rows] } else { [rows, cols] };
    let out = be.alloc(op, &shape, DType::F32)?;
    let kernel = be.kernel(
        CAST,
        "unpack_f32",
        BINDS,
        &[
            ("WG", WG1D as f64),
            ("DTYPE", dtype_code(x.dtype)),
            ("TRANSPOSE", transpose as u32 as f64),
        ],
    )?;
    let params = CastParams {
        n: u(rows * cols),
        rows: u(rows),
        cols: u(cols),
        _p0: 0,
    };
    be.dispatch(op, &kernel, &[Some(x), Some(&out)], &params, grid1d(rows * cols, WG1D))?;
    Ok(out)
}

/// `transpose_half`: a 2-D f16/bf16 tensor `x` [rows, cols] transposed to [cols, rows] in its
/// own dtype (the bits unchanged).
pub(crate) fn transpose_half(be: &GpuBackend, op: &'static str, x: &GpuTensor) -> Result<GpuTensor> {
    let &[rows, cols] = &x.shape[..] else {
        return shape_err(op, format!("{:?} must be 2-D to transpose", x.shape));
    };
    if !matches!(x.dtype, DType::F16 | DType::BF16) {
        return Err(Error::DType {
            op,
            dtype: x.dtype,
            detail: format!("{:?} to transpose as packed halves must be f16 or bf16", x.shape),
        });
    }
    let n = rows * cols;
    let out = be.alloc(op, &[cols, rows], x.dtype)?;
    let kernel = be.kernel(CAST, "transpose_half", BINDS, &[("WG", WG1D as f64)])?;
    let params = CastParams {
        n: u(n),
        rows: u(rows),
        cols: u(cols),
        _p0: 0,
    };
    be.dispatch(
        op,
        &kernel,
        &[Some(x), Some(&out)],
        &params,
        grid1d(n.div_ceil(2), WG1D),
    )?;
    Ok(out)
}

/// `cast_half`: the f32 tensor `x` stored as `dtype` (f16 or bf16, rounded to nearest even).
pub(crate) fn to_half(be: &GpuBackend, op: &'static str, x: &GpuTensor, dtype: DType) -> Result<GpuTensor> {
    let n: usize = x.shape.iter().product();
    let out = be.alloc(op, &x.shape, dtype)?;
    let kernel = be.kernel(
        CAST,
        "cast_half",
        BINDS,
        &[("WG", WG1D as f64), ("DTYPE", dtype_code(dtype))],
    )?;
    let params = CastParams {
        n: u(n),
        ..bytemuck::Zeroable::zeroed()
    };
    be.dispatch(
        op,
        &kernel,
        &[Some(x), Some(&out)],
        &params,
        grid1d(n.div_ceil(2), WG1D),
    )?;
    Ok(out)
}
