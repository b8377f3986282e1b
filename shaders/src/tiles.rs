//! Tile sizes. Each is declared to the shaders that use it as a WGSL `const` of the same name
//! by the prelude ([`crate::Shader::prelude`]), and read from here by the Rust dispatch math
//! (workgroup counts, blocked weight layouts), so the two sides hold one number. A kernel whose
//! layout fixes a size (its invocations times what each one covers) states that with a
//! `const_assert`, so a size changed here without the kernel fails naga's validation.

/// The register tile of `tile.wgsl` (GEMM rows or conv output channels x columns or pixels
/// one invocation of the CPU family's GEMM, conv2d and attention accumulates).
pub mod tile {
    /// Rows of the tile.
    pub const TM: u32 = 8;
    /// Columns of the tile.
    pub const TN: u32 = 8;
}

/// The GPU family's GEMM (`gemm_tiled.wgsl`): output tiles per workgroup and the K step.
pub mod gemm_tiled {
    /// Output rows x columns of a `gemm_tiled` workgroup.
    pub const GT_BM: u32 = 64;
    pub const GT_BN: u32 = 64;
    /// K per step through the workgroup tiles.
    pub const GT_BK: u32 = 16;
    /// Output rows x columns of a `gemm_tiled128` workgroup.
    pub const GL_BM: u32 = 128;
    pub const GL_BN: u32 = 128;
    pub const GL_BK: u32 = 8;
}

/// The GPU family's convolution (`conv2d_tiled.wgsl`).
pub mod conv2d_tiled {
    /// Output channels x pixels of a workgroup.
    pub const CT_BM: u32 = 64;
    pub const CT_BN: u32 = 64;
    /// K (input channel taps) per step.
    pub const CT_BK: u32 = 16;
}

/// Attention, both families (`attention_io.wgsl`).
pub mod attention {
    /// Output columns per workgroup (`workgroup_id.z` walks wider dv in chunks of this).
    pub const DVC: u32 = 128;
    /// Query rows of a CPU-family workgroup (`attention.wgsl`): two register tiles.
    pub const BQ: u32 = 16;
    /// Keys per step of the CPU family: 8 invocations of a tile's columns.
    pub const BKV: u32 = 64;
}

/// The GPU family's attention (`attention_tiled.wgsl`).
pub mod attention_tiled {
    /// Query rows of a workgroup.
    pub const BQ: u32 = 32;
    /// Keys per step.
    pub const BK: u32 = 32;
    /// Depth (along d) per step of the score GEMM.
    pub const BD: u32 = 16;
    /// Keys per step of P v.
    pub const VK: u32 = 8;
}
