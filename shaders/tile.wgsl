
// ---- tile.wgsl: the TM x TN (8 x 8) register tile of gemm.wgsl, conv2d.wgsl and attention.wgsl
// (appended to each; TM and TN are declared by the prelude, tc3r-shaders `tiles::tile`). ----
// Every invocation of the register-tiled kernels accumulates 8 rows (GEMM rows, conv output
// channels, query rows) x 8 columns (GEMM columns, conv pixels, keys or output columns): row
// j's columns 0..3 in cja, 4..7 in cjb.
// Named fields, not an array (a private array indexed by loop variables would become per-lane
// memory on llvmpipe); the helpers take and return the tile by value and are inlined.

const_assert TM == 8u && TN == 8u;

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

// One value per tile row: rows 0..3 in lo, 4..7 in hi (row maxima, sums, scale factors).
struct Vec8 {
    lo: vec4<f32>,
    hi: vec4<f32>,
}

// Element offsets of the tile's 8 rows in a tensor: rows 0..3 in lo, 4..7 in hi.
struct Offs8 {
    lo: vec4<u32>,
    hi: vec4<u32>,
}

// Indices first .. first + 7, each clamped to count - 1 (a tile's rows or columns; those past
// the edge load the last one's values and are masked at the store).
fn clamp8(first: u32, count: u32) -> Offs8 {
    let last = vec4<u32>(count - 1u);
    let f = vec4<u32>(first);
    return Offs8(min(f + vec4<u32>(0u, 1u, 2u, 3u), last), min(f + vec4<u32>(4u, 5u, 6u, 7u), last));
}

// The offsets times `s` (indices to the element offsets of rows of length s).
fn offs_mul(o: Offs8, s: u32) -> Offs8 {
    return Offs8(o.lo * s, o.hi * s);
}

// Row j of the tile times s's value j.
fn tile_scale(t: Tile, s: Vec8) -> Tile {
    return Tile(
        t.c0a * s.lo.x,
        t.c0b * s.lo.x,
        t.c1a * s.lo.y,
        t.c1b * s.lo.y,
        t.c2a * s.lo.z,
        t.c2b * s.lo.z,
        t.c3a * s.lo.w,
        t.c3b * s.lo.w,
        t.c4a * s.hi.x,
        t.c4b * s.hi.x,
        t.c5a * s.hi.y,
        t.c5b * s.hi.y,
        t.c6a * s.hi.z,
        t.c6b * s.hi.z,
        t.c7a * s.hi.w,
        t.c7b * s.hi.w,
    );
}

// acc[j] += dot(av, bj) for four columns, as FMA chains over the four k (components).
fn dot4(acc: vec4<f32>, av: vec4<f32>, b0: vec4<f32>, b1: vec4<f32>, b2: vec4<f32>, b3: vec4<f32>) -> vec4<f32> {
    var r = fma(vec4<f32>(av.x), vec4<f32>(b0.x, b1.x, b2.x, b3.x), acc);
    r = fma(vec4<f32>(av.y), vec4<f32>(b0.y, b1.y, b2.y, b3.y), r);
    r = fma(vec4<f32>(av.z), vec4<f32>(b0.z, b1.z, b2.z, b3.z), r);
    return fma(vec4<f32>(av.w), vec4<f32>(b0.w, b1.w, b2.w, b3.w), r);
}

// The tile += the 8 rows `ar` of A times the 8 columns `br` of B^T at one vec4 position along
// K (GEMM: rows of A and of a transposed B; attention: query rows and keys along d).
fn tile_dot4(t: Tile, ar: Rows8, br: Rows8) -> Tile {
    return Tile(
        dot4(t.c0a, ar.r0, br.r0, br.r1, br.r2, br.r3),
        dot4(t.c0b, ar.r0, br.r4, br.r5, br.r6, br.r7),
        dot4(t.c1a, ar.r1, br.r0, br.r1, br.r2, br.r3),
        dot4(t.c1b, ar.r1, br.r4, br.r5, br.r6, br.r7),
        dot4(t.c2a, ar.r2, br.r0, br.r1, br.r2, br.r3),
        dot4(t.c2b, ar.r2, br.r4, br.r5, br.r6, br.r7),
        dot4(t.c3a, ar.r3, br.r0, br.r1, br.r2, br.r3),
        dot4(t.c3b, ar.r3, br.r4, br.r5, br.r6, br.r7),
        dot4(t.c4a, ar.r4, br.r0, br.r1, br.r2, br.r3),
        dot4(t.c4b, ar.r4, br.r4, br.r5, br.r6, br.r7),
        dot4(t.c5a, ar.r5, br.r0, br.r1, br.r2, br.r3),
        dot4(t.c5b, ar.r5, br.r4, br.r5, br.r6, br.r7),
        dot4(t.c6a, ar.r6, br.r0, br.r1, br.r2, br.r3),
        dot4(t.c6b, ar.r6, br.r4, br.r5, br.r6, br.r7),
        dot4(t.c7a, ar.r7, br.r0, br.r1, br.r2, br.r3),
        dot4(t.c7b, ar.r7, br.r4, br.r5, br.r6, br.r7),
    );
}

// Row j (0..7) of the tile: columns 0..3 in lo, 4..7 in hi. For stores in a loop over the rows
// whose trip count is not a constant (the rows below the tensor's edge), so the compiler keeps
// one copy of a store's epilogue instead of unrolling eight: on llvmpipe, the unrolled
// epilogues of GEMM's 64 outputs were most of each variant's LLVM compile time.
fn tile_row(t: Tile, j: u32) -> Vec8 {
    var r = Vec8(t.c0a, t.c0b);
    r = Vec8(select(r.lo, t.c1a, j == 1u), select(r.hi, t.c1b, j == 1u));
    r = Vec8(select(r.lo, t.c2a, j == 2u), select(r.hi, t.c2b, j == 2u));
    r = Vec8(select(r.lo, t.c3a, j == 3u), select(r.hi, t.c3b, j == 3u));
    r = Vec8(select(r.lo, t.c4a, j == 4u), select(r.hi, t.c4b, j == 4u));
    r = Vec8(select(r.lo, t.c5a, j == 5u), select(r.hi, t.c5b, j == 5u));
    r = Vec8(select(r.lo, t.c6a, j == 6u), select(r.hi, t.c6b, j == 6u));
    return Vec8(select(r.lo, t.c7a, j == 7u), select(r.hi, t.c7b, j == 7u));
}

// Value j (0..7) of v (with tile_row, in a loop over a tile's rows).
fn vec8_at(v: Vec8, j: u32) -> f32 {
    return select(v.lo[j & 3u], v.hi[j & 3u], j >= 4u);
}
