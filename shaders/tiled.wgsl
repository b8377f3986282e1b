
// ---- tiled.wgsl: the workgroup tiles the GPU family's GEMM (gemm_tiled.wgsl) and
// convolution (conv2d_tiled.wgsl) share, appended before either. ----
// Two tiles of 256 vec4 (8 KiB in f32): [16 k][16] vec4 for the 64 x 64 tiles (at k, rows or
// columns 4i .. 4i + 3), [8 k][32] for gemm_tiled128. Their element type is `stage_vec` /
// `stage_elem`, which the prelude declares (tc3r-shaders `Shader::prelude`): f32, or f16 in the
// f16 variant (`Shader::f16`, the f16 precision: operands rounded to f16 as they are staged,
// products accumulated in f32).

var<workgroup> tl_a: array<stage_vec, 256>;
var<workgroup> tl_b: array<stage_vec, 256>;

// Four output rows (4 ly .. 4 ly + 3) at four columns (4 lx .. 4 lx + 3).
struct Acc4 {
    r0: vec4<f32>,
    r1: vec4<f32>,
    r2: vec4<f32>,
    r3: vec4<f32>,
}

// One step of 16 along K on [16][16] tiles: each output one FMA chain in K order.
// Indices: kk < 16, ly, lx < 16, so kk * 16 + l < 256.
fn tl_fma16(acc: Acc4, ly: u32, lx: u32) -> Acc4 {
    var r = acc;
    for (var kk = 0u; kk < 16u; kk++) {
        let av = vec4<f32>(tl_a[kk * 16u + ly]);
        let bv = vec4<f32>(tl_b[kk * 16u + lx]);
        r.r0 = fma(vec4<f32>(av.x), bv, r.r0);
        r.r1 = fma(vec4<f32>(av.y), bv, r.r1);
        r.r2 = fma(vec4<f32>(av.z), bv, r.r2);
        r.r3 = fma(vec4<f32>(av.w), bv, r.r3);
    }
    return r;
}
