//! One op struct per shader: uniform layout, shape checks and dispatch math.

pub(crate) mod attention;
pub(crate) mod channel;
pub(crate) mod conv;
pub(crate) mod copy;
pub(crate) mod elementwise;
pub(crate) mod gemm;
pub(crate) mod norm;
pub(crate) mod rope;

use super::{GpuBackend, GpuTensor};
use crate::{DType, Error, Result, TensorLike};

/// Workgroup size of the 1-D elementwise kernels.
pub(crate) const WG1D: u32 = 256;

/// Uniform block builder: 32-bit words, padded to 16 bytes on use.
#[derive(Default)]
pub(crate) struct Uniform(Vec<u32>);

impl Uniform {
    pub(crate) fn new() -> Self {
        Self(Vec::with_capacity(16))
    }
    pub(crate) fn u(mut self, v: usize) -> Self {
        self.0.push(v as u32);
        self
    }
    pub(crate) fn f(mut self, v: f32) -> Self {
        self.0.push(v.to_bits());
        self
    }
    /// Pad to the next 16-byte boundary (WGSL vec4 alignment).
    pub(crate) fn align4(mut self) -> Self {
        while !self.0.len().is_multiple_of(4) {
            self.0.push(0);
        }
        self
    }
    /// A `vec4<u32>` array of `n4` vectors from `vals` (zero-filled).
    pub(crate) fn vecs(mut self, vals: &[usize], n4: usize) -> Self {
        self = self.align4();
        for i in 0..n4 * 4 {
            self.0.push(vals.get(i).copied().unwrap_or(0) as u32);
        }
        self
    }
    pub(crate) fn bytes(&self) -> &[u8] {
        bytemuck::cast_slice(&self.0)
    }
}

/// Workgroup shape of the register-tiled kernels (GEMM, conv2d): `(WG_X, WG_Y, subgroup)`, a
/// grid of tiles of 8 rows each. Normally 8 x 8 tiles, fewer tile rows when there are few
/// `rows` (so that clamped, discarded rows stay few). With subgroups of one fixed size S >= 8
/// (that fits a workgroup), a row of tiles is one subgroup (WG_X = S) for the `*_subgroup.wgsl`
/// entry point, whose lanes share that row's operands.
pub(crate) fn tile_workgroup(be: &GpuBackend, rows: usize) -> (usize, usize, bool) {
    let max_inv = be.limits().max_compute_invocations_per_workgroup as usize;
    let subgroup = be
        .features()
        .subgroup_size
        .map(|s| s as usize)
        .filter(|&s| s >= 8 && s <= max_inv);
    let wg_x = subgroup.unwrap_or(8);
    let wg_y = rows.div_ceil(8).next_power_of_two().min(8).min(max_inv / wg_x);
    (wg_x, wg_y, subgroup.is_some())
}

/// Workgroup grid covering `n` threads in workgroups of `wg`, spilling into y past 65535.
/// Kernels compute `index = gid.x + gid.y * num_workgroups.x * wg`.
pub(crate) fn grid1d(n: usize, wg: u32) -> [u32; 3] {
    let groups = n.div_ceil(wg as usize).max(1);
    let x = groups.min(65535);
    [x as u32, groups.div_ceil(x) as u32, 1]
}

/// Grid of `n` workgroups (one per row), spilling into y.
pub(crate) fn grid_rows(n: usize) -> [u32; 3] {
    let x = n.clamp(1, 65535);
    [x as u32, n.div_ceil(x) as u32, 1]
}

/// Index values must fit the kernels' u32 arithmetic.
pub(crate) fn check_u32(op: &'static str, t: &GpuTensor) -> Result<()> {
    if t.numel() > u32::MAX as usize {
        return Err(Error::TooLarge {
            op,
            shape: t.shape.clone(),
            bytes: (t.numel() * t.dtype.size()) as u64,
            limit: u32::MAX as u64,
            what: "32-bit element indexing",
        });
    }
    Ok(())
}

pub(crate) fn want_f32(op: &'static str, name: &str, t: &GpuTensor) -> Result<()> {
    if t.dtype != DType::F32 {
        return Err(Error::DType {
            op,
            dtype: t.dtype,
            detail: format!("{name} {:?} must be f32", t.shape),
        });
    }
    check_u32(op, t)
}

pub(crate) fn dtype_code(d: DType) -> f64 {
    // Uploads refuse every other dtype (`check_storable`), so a tensor here is f32, f16 or bf16.
    match d {
        DType::F16 => 1.0,
        DType::BF16 => 2.0,
        _ => 0.0,
    }
}

pub(crate) fn shape_err<T>(op: &'static str, detail: String) -> Result<T> {
    Err(Error::Shape { op, detail })
}

/// Split `x` [.., D] into (rows, D), requiring at least one axis.
pub(crate) fn rows_of(op: &'static str, x: &GpuTensor) -> Result<(usize, usize)> {
    match x.shape.last() {
        Some(&d) => Ok((x.numel() / d.max(1), d)),
        None => shape_err(op, format!("x {:?} needs at least one axis", x.shape)),
    }
}

/// `v` must be [D].
pub(crate) fn want_vec(op: &'static str, name: &str, v: &GpuTensor, d: usize, x: &GpuTensor) -> Result<()> {
    want_f32(op, name, v)?;
    if v.shape != [d] {
        return shape_err(
            op,
            format!("{name} {:?} must be [{d}] to broadcast over x {:?}", v.shape, x.shape),
        );
    }
    Ok(())
}
