//! One module per op family, named as its shader (`shaders/<family>.wgsl` of tc3r-shaders) and
//! its CPU reference (`cpu/<family>.rs`): its uniform layout, shape checks and dispatch math.

pub(crate) mod attention;
pub(crate) mod cast;
pub(crate) mod channel;
pub(crate) mod conv2d;
pub(crate) mod copy;
pub(crate) mod elementwise;
pub(crate) mod embedding;
pub(crate) mod gemm;
pub(crate) mod norm;
pub(crate) mod patch;
pub(crate) mod resize;
pub(crate) mod rope;
pub(crate) mod upsample;

use super::codes;
use super::{GpuBackend, GpuTensor};
use crate::{DType, Error, Result, TensorLike};

/// Workgroup size of the 1-D elementwise kernels.
pub(crate) const WG1D: u32 = 256;

/// A kernel's uniform block: a `#[repr(C)]` plain-old-data struct with exactly the fields of
/// the shader's `Params` struct, in order and of the same types (declared with [`uniform!`];
/// the layout test in this module compares it with the struct naga reflects from the WGSL).
pub(crate) trait Params: bytemuck::Pod {
    /// Name, byte offset and WGSL type of each field, in order.
    const FIELDS: &'static [Field];

    /// The scalar fields as `name=value` (padding and vector fields left out): what the
    /// profiler records of a dispatch's shape ([`crate::gpu::KernelTime::detail`]).
    fn describe(&self) -> String {
        let bytes = bytemuck::bytes_of(self);
        let word = |o: usize| {
            bytes
                .get(o..o + 4)
                .map(|b| [b[0], b[1], b[2], b[3]])
                .unwrap_or_default()
        };
        let mut parts = Vec::new();
        for f in Self::FIELDS.iter().filter(|f| !f.name.starts_with('_')) {
            match f.wgsl {
                "u32" => parts.push(format!("{}={}", f.name, u32::from_le_bytes(word(f.offset)))),
                "f32" => parts.push(format!("{}={}", f.name, f32::from_le_bytes(word(f.offset)))),
                _ => {}
            }
        }
        parts.join(" ")
    }
}

/// One field of a [`Params`] struct.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) struct Field {
    pub name: &'static str,
    pub offset: usize,
    pub wgsl: &'static str,
}

/// The WGSL type of a uniform field's Rust type.
pub(crate) trait WgslType {
    const WGSL: &'static str;
}

impl WgslType for u32 {
    const WGSL: &'static str = "u32";
}

impl WgslType for f32 {
    const WGSL: &'static str = "f32";
}

/// `array<vec4<u32>, 2>`: eight u32 in two 16-byte vectors.
pub(crate) type Vec4x2 = [[u32; 4]; 2];

impl WgslType for Vec4x2 {
    const WGSL: &'static str = "array<vec4<u32>, 2>";
}

/// Declare a kernel's uniform struct (see [`Params`]): `uniform!(Name { field: u32, ... })`.
/// Fields the shader pads with (`_p0`, ...) are named as there; fill them with
/// `..bytemuck::Zeroable::zeroed()`.
macro_rules! uniform {
    ($(#[$doc:meta])* $name:ident { $($field:ident: $ty:ty),+ $(,)? }) => {
        $(#[$doc])*
        #[repr(C)]
        #[derive(Clone, Copy, Debug, bytemuck::Pod, bytemuck::Zeroable)]
        pub(crate) struct $name {
            $(pub(crate) $field: $ty),+
        }

        impl $crate::gpu::ops::Params for $name {
            const FIELDS: &'static [$crate::gpu::ops::Field] = &[$($crate::gpu::ops::Field {
                name: stringify!($field),
                offset: ::core::mem::offset_of!($name, $field),
                wgsl: <$ty as $crate::gpu::ops::WgslType>::WGSL,
            }),+];
        }
    };
}
pub(crate) use uniform;

/// A size or index as the kernels' u32 (the ops check their operands fit, see [`check_u32`]).
pub(crate) fn u(v: usize) -> u32 {
    v as u32
}

/// Up to eight values as a [`Vec4x2`] (zero-filled).
pub(crate) fn vec4x2(vals: &[usize]) -> Vec4x2 {
    let mut out = [[0; 4]; 2];
    for (i, &v) in vals.iter().take(8).enumerate() {
        out[i / 4][i % 4] = u(v);
    }
    out
}

/// Workgroup shape of the register-tiled kernels (GEMM, conv2d): `(WG_X, WG_Y, subgroup)`, a
/// grid of tiles of 8 rows each. With subgroups of one fixed size S >= 8 (that fits a
/// workgroup), a row of tiles is one subgroup (WG_X = S) for the `*_subgroup.wgsl` entry point,
/// whose lanes share that row's operands. See [`tile_rows`] for WG_Y.
pub(crate) fn tile_workgroup(be: &GpuBackend, rows: usize) -> (usize, usize, bool) {
    let max_inv = be.limits().max_compute_invocations_per_workgroup as usize;
    let subgroup = be
        .features()
        .subgroup_size
        .map(|s| s as usize)
        .filter(|&s| s >= 8 && s <= max_inv);
    let wg_x = subgroup.unwrap_or(8);
    (wg_x, tile_rows(rows, max_inv / wg_x), subgroup.is_some())
}

/// Tile rows per workgroup (WG_Y) for `rows` output rows (blocks of 8): at most 8 (and `cap`),
/// at least 4 (or the blocks, where fewer) so that workgroups stay large, and of those the one
/// that computes the fewest blocks past the last (clamped copies that are discarded), the
/// largest on a tie. 96 rows are 12 blocks: 6 per workgroup computes none, where 8 computed 16
/// (a quarter of the work thrown away: the VAE's 96-channel convolutions, 96-token GEMMs).
pub(crate) fn tile_rows(rows: usize, cap: usize) -> usize {
    let blocks = rows.div_ceil(8).max(1);
    let cap = cap.clamp(1, 8);
    (blocks.min(4).min(cap)..=cap)
        .min_by_key(|&wy| (blocks.div_ceil(wy) * wy - blocks, std::cmp::Reverse(wy)))
        .unwrap_or(1)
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

/// An activation operand: f32, or f16 where the op reads activations stored as f16 (the
/// override `F16` flag of the shader is [`is_f16`]).
pub(crate) fn want_act(op: &'static str, name: &str, t: &GpuTensor) -> Result<()> {
    if !matches!(t.dtype, DType::F32 | DType::F16) {
        return Err(Error::DType {
            op,
            dtype: t.dtype,
            detail: format!("{name} {:?} must be f32 or f16 (an activation)", t.shape),
        });
    }
    check_u32(op, t)
}

/// The output dtype of an op that can store its activation as f16 (see
/// [`crate::backend::check_activation_out`]).
pub(crate) fn want_out(op: &'static str, out: DType, shape: &[usize]) -> Result<()> {
    crate::backend::check_activation_out(op, out, shape)
}

/// The value of a shader's boolean `*_F16` override for a tensor or output of dtype `d`.
pub(crate) fn is_f16(d: DType) -> f64 {
    (d == DType::F16) as u32 as f64
}

/// The override value of `d` (`W_DTYPE`, `C_DTYPE`, ... in the shaders).
pub(crate) fn dtype_code(d: DType) -> f64 {
    codes::dtype_code(d).value()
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

#[cfg(test)]
mod layout_tests;

#[cfg(test)]
mod tile_rows_tests {
    use super::tile_rows;

    #[test]
    fn tile_rows_wastes_no_block_where_a_divisor_fits() {
        // (rows, cap) -> WG_Y: 8 where the blocks allow it, a divisor of the blocks otherwise.
        for (rows, cap, want) in [
            (512, 8, 8),
            (96, 8, 6),
            (192, 8, 8),
            (384, 8, 8),
            (32, 8, 4),
            (24, 8, 3),
            (3, 8, 1),
            (1152, 8, 8),
            (104, 8, 7),
            (96, 4, 4),
            (96, 0, 1),
        ] {
            assert_eq!(tile_rows(rows, cap), want, "rows {rows}, cap {cap}");
        }
        // Never more computed blocks than the old power-of-two choice.
        for rows in 1usize..2000 {
            let blocks = rows.div_ceil(8);
            let wy = tile_rows(rows, 8);
            let old = blocks.next_power_of_two().min(8);
            assert!(blocks.div_ceil(wy) * wy <= blocks.div_ceil(old) * old, "rows {rows}");
        }
    }
}
