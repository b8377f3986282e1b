
// ---- tile.wgsl: the 8 x 8 register tile of gemm.wgsl and conv2d.wgsl (appended to each). ----
// Every invocation of the register-tiled kernels accumulates 8 rows (GEMM rows, conv output
// channels) x 8 columns (GEMM columns, conv pixels): row j's columns 0..3 in cja, 4..7 in cjb.
// Named fields, not an array (a private array indexed by loop variables would become per-lane
// memory on llvmpipe); the helpers take and return the tile by value and are inlined.

struct Tile {
    c0a: vec4<f32>,
    c0b: vec4<f32>,
    c1a: vec4<f32>,
    c1b: vec4<f32>,
    c2a: vec4<f32>,
    c2b: vec4<f32>,
    c3a: vec4<f32>,
    c3b: vec4<f32>,
    c4a: vec4<f32>,
    c4b: vec4<f32>,
    c5a: vec4<f32>,
    c5b: vec4<f32>,
    c6a: vec4<f32>,
    c6b: vec4<f32>,
    c7a: vec4<f32>,
    c7b: vec4<f32>,
}

// One vec4 per tile row: eight rows of A at one vec4 position along K (a_rows in the GEMM entry
// files), or one value per row splatted (splat8).
struct Rows8 {
    r0: vec4<f32>,
    r1: vec4<f32>,
    r2: vec4<f32>,
    r3: vec4<f32>,
    r4: vec4<f32>,
    r5: vec4<f32>,
    r6: vec4<f32>,
    r7: vec4<f32>,
}

// The values of rows 0..3 (lo) and 4..7 (hi), each splatted to a vec4.
fn splat8(lo: vec4<f32>, hi: vec4<f32>) -> Rows8 {
    return Rows8(
        vec4<f32>(lo.x),
        vec4<f32>(lo.y),
        vec4<f32>(lo.z),
        vec4<f32>(lo.w),
        vec4<f32>(hi.x),
        vec4<f32>(hi.y),
        vec4<f32>(hi.z),
        vec4<f32>(hi.w),
    );
}

// Row j of the tile += a.rj * (bl, bh): one FMA per row and half.
fn tile_fma(t: Tile, a: Rows8, bl: vec4<f32>, bh: vec4<f32>) -> Tile {
    return Tile(
        fma(a.r0, bl, t.c0a),
        fma(a.r0, bh, t.c0b),
        fma(a.r1, bl, t.c1a),
        fma(a.r1, bh, t.c1b),
        fma(a.r2, bl, t.c2a),
        fma(a.r2, bh, t.c2b),
        fma(a.r3, bl, t.c3a),
        fma(a.r3, bh, t.c3b),
        fma(a.r4, bl, t.c4a),
        fma(a.r4, bh, t.c4b),
        fma(a.r5, bl, t.c5a),
        fma(a.r5, bh, t.c5b),
        fma(a.r6, bl, t.c6a),
        fma(a.r6, bh, t.c6b),
        fma(a.r7, bl, t.c7a),
        fma(a.r7, bh, t.c7b),
    );
}
