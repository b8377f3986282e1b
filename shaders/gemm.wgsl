// GEMM with a fused epilogue:
//   out[M, N] = act(alpha * A[M, K] * op(B) + bias[N] + C[M, N])
// op(B) = B^T with B stored [N, K] (a linear weight) when B_TRANS, else B stored [K, N].
// A is f32 or f16 (A_F16: an activation stored as f16); B and C are f32, f16 or bf16
// (W_DTYPE / C_DTYPE). Every 16-bit operand is read as packed u32 words (element 2i in the low
// half of word i) and unpacked in-shader, so no f16 feature is needed. The output is f32, or
// f16 (OUT_F16, N even) rounded to nearest even from the f32 epilogue and stored in pairs.
//
// Tuned for CPU Vulkan (llvmpipe): there every invocation is one SIMD lane and every
// storage or workgroup-memory load is a per-lane scalar loop, so the cost is the number of
// loads per FMA, and barriers (coroutine switches) are expensive. Each invocation therefore
// reads A and B straight from storage (no workgroup memory, no barriers; the CPU caches do
// the tiling) into an 8 x 8 register tile of named vec4 fields (`Tile` in tile.wgsl; private
// arrays indexed by loop variables would become per-lane memory): 16 loads per 64 FMAs in the
// scalar path, 16 vec4 loads per 256 FMAs in the vector path. Rows and columns past the edge
// are clamped into range for loading and masked at the store, so the loop has no branches.
// VEC4 (B_TRANS, K % 4 == 0 for f32 weights, K % 8 == 0 for f16/bf16): A and B rows are read
// as vec4 (4 f32 or 8 packed halves per load); otherwise a scalar loop handles any shape.
//
// This file has no entry point: tile.wgsl and one of two small files are appended to it (see
// pipeline.rs).
// gemm_entry.wgsl runs anywhere; gemm_subgroup.wgsl, for devices with subgroups of one fixed
// size S >= 8, makes each subgroup one row of S invocations sharing the same 8 rows of A, so
// lanes 0..7 load one row each and broadcast it (1 A load instead of 8 per step). Both define
// `a_rows`, the 8 A vec4s at one K position, and call `gemm_main`.
// TALL (the subgroup entry's vector path): each invocation's tile is 16 rows x 4 columns
// instead of 8 x 8, the same 64 accumulators in the same `Tile` (row j in cja, row j + 8 in
// cjb). Its 16 rows are two broadcasts of 8, shared by the subgroup, and its 4 columns are
// the lane's own loads: 4 B vec4 loads per step where the 8 x 8 tile made 8. Per-lane loads
// are what llvmpipe pays for (a scalar loop over the lanes per load), so B's loads per FMA
// halve. Every output is the same FMA chain in K order, so the bits are the 8 x 8 tile's.

override WG_X: u32 = 8u;
override WG_Y: u32 = 8u;
override W_DTYPE: u32 = DTYPE_F32; // DTYPE_F32, DTYPE_F16 or DTYPE_BF16
override C_DTYPE: u32 = DTYPE_F32;
override B_TRANS: bool = true;
override HAS_BIAS: bool = false;
override HAS_C: bool = false;
override ACT: u32 = ACT_NONE; // ACT_NONE, ACT_GELU (tanh) or ACT_SILU
override VEC4: bool = false;
override A_F16: bool = false;
override OUT_F16: bool = false;
override TALL: bool = false;

// TM x TN (8 x 8): the register tile of tile.wgsl, declared by the prelude.

struct Params {
    m: u32,
    n: u32,
    k: u32,
    _p0: u32,
    alpha: f32,
    _p1: u32,
    _p2: u32,
    _p3: u32,
}

@group(0) @binding(0) var<storage, read> a: array<vec4<u32>>;
@group(0) @binding(1) var<storage, read> b: array<vec4<u32>>;
@group(0) @binding(2) var<storage, read> bias: array<f32>;
@group(0) @binding(3) var<storage, read> c: array<u32>;
@group(0) @binding(4) var<storage, read_write> out: array<u32>;
@group(0) @binding(5) var<uniform> p: Params;

fn load_a(i: u32) -> f32 {
    if (A_F16) {
        return unpack2x16float(a[i >> 3u][(i >> 1u) & 3u])[i & 1u];
    }
    return bitcast<f32>(a[i >> 2u][i & 3u]);
}

// Elements 4j .. 4j + 3 of A (the vector path's loads; K % 4 == 0).
fn a4(j: u32) -> vec4<f32> {
    if (A_F16) {
        let w = a[j >> 1u];
        let h = select(w.xy, w.zw, (j & 1u) == 1u);
        return vec4<f32>(unpack2x16float(h.x), unpack2x16float(h.y));
    }
    return bitcast<vec4<f32>>(a[j]);
}

fn unpack_elem(word: u32, odd: bool, dt: u32) -> f32 {
    let h = select(word & 0xffffu, word >> 16u, odd);
    if (dt == DTYPE_F16) {
        return unpack2x16float(h).x;
    }
    return bitcast<f32>(h << 16u);
}

fn load_b(i: u32) -> f32 {
    if (W_DTYPE == DTYPE_F32) {
        return bitcast<f32>(b[i >> 2u][i & 3u]);
    }
    return unpack_elem(b[i >> 3u][(i >> 1u) & 3u], (i & 1u) == 1u, W_DTYPE);
}

fn load_c(i: u32) -> f32 {
    if (C_DTYPE == DTYPE_F32) {
        return bitcast<f32>(c[i]);
    }
    return unpack_elem(c[i >> 1u], (i & 1u) == 1u, C_DTYPE);
}

// The 8 rows of a transposed f32 B at offsets `rb` (in vec4), at vec4 position kq along K.
fn b_rows(rb: Offs8, kq: u32) -> Rows8 {
    return Rows8(
        bitcast<vec4<f32>>(b[rb.lo.x + kq]),
        bitcast<vec4<f32>>(b[rb.lo.y + kq]),
        bitcast<vec4<f32>>(b[rb.lo.z + kq]),
        bitcast<vec4<f32>>(b[rb.lo.w + kq]),
        bitcast<vec4<f32>>(b[rb.hi.x + kq]),
        bitcast<vec4<f32>>(b[rb.hi.y + kq]),
        bitcast<vec4<f32>>(b[rb.hi.z + kq]),
        bitcast<vec4<f32>>(b[rb.hi.w + kq]),
    );
}

// The 8 rows of a transposed f16 / bf16 B at offsets `rb` (in word quads), 8 k from position
// ko: k 0..3 of each row in lo, 4..7 in hi.
struct BHalves {
    lo: Rows8,
    hi: Rows8,
}

fn b_halves(rb: Offs8, ko: u32) -> BHalves {
    let b0 = unpack8(b[rb.lo.x + ko]);
    let b1 = unpack8(b[rb.lo.y + ko]);
    let b2 = unpack8(b[rb.lo.z + ko]);
    let b3 = unpack8(b[rb.lo.w + ko]);
    let b4 = unpack8(b[rb.hi.x + ko]);
    let b5 = unpack8(b[rb.hi.y + ko]);
    let b6 = unpack8(b[rb.hi.z + ko]);
    let b7 = unpack8(b[rb.hi.w + ko]);
    return BHalves(
        Rows8(b0.lo, b1.lo, b2.lo, b3.lo, b4.lo, b5.lo, b6.lo, b7.lo),
        Rows8(b0.hi, b1.hi, b2.hi, b3.hi, b4.hi, b5.hi, b6.hi, b7.hi),
    );
}

// Eight consecutive weights from four packed words: elements 0..3 in lo, 4..7 in hi.
struct Half8 {
    lo: vec4<f32>,
    hi: vec4<f32>,
}

fn unpack8(w: vec4<u32>) -> Half8 {
    if (W_DTYPE == DTYPE_F16) {
        let e0 = unpack2x16float(w.x);
        let e1 = unpack2x16float(w.y);
        let e2 = unpack2x16float(w.z);
        let e3 = unpack2x16float(w.w);
        return Half8(vec4<f32>(e0, e1), vec4<f32>(e2, e3));
    }
    let lo = bitcast<vec4<f32>>(w << vec4<u32>(16u));
    let hi = bitcast<vec4<f32>>(w & vec4<u32>(0xffff0000u));
    return Half8(vec4<f32>(lo.x, hi.x, lo.y, hi.y), vec4<f32>(lo.z, hi.z, lo.w, hi.w));
}

// TALL's step: rows 0..7 (`lo`, in cja) and 8..15 (`hi`, in cjb) times the 4 columns b0..b3
// at one vec4 position along K.
fn tile_dot4_tall(t: Tile, lo: Rows8, hi: Rows8, b0: vec4<f32>, b1: vec4<f32>, b2: vec4<f32>, b3: vec4<f32>) -> Tile {
    return Tile(
        dot4(t.c0a, lo.r0, b0, b1, b2, b3),
        dot4(t.c0b, hi.r0, b0, b1, b2, b3),
        dot4(t.c1a, lo.r1, b0, b1, b2, b3),
        dot4(t.c1b, hi.r1, b0, b1, b2, b3),
        dot4(t.c2a, lo.r2, b0, b1, b2, b3),
        dot4(t.c2b, hi.r2, b0, b1, b2, b3),
        dot4(t.c3a, lo.r3, b0, b1, b2, b3),
        dot4(t.c3b, hi.r3, b0, b1, b2, b3),
        dot4(t.c4a, lo.r4, b0, b1, b2, b3),
        dot4(t.c4b, hi.r4, b0, b1, b2, b3),
        dot4(t.c5a, lo.r5, b0, b1, b2, b3),
        dot4(t.c5b, hi.r5, b0, b1, b2, b3),
        dot4(t.c6a, lo.r6, b0, b1, b2, b3),
        dot4(t.c6b, hi.r6, b0, b1, b2, b3),
        dot4(t.c7a, lo.r7, b0, b1, b2, b3),
        dot4(t.c7b, hi.r7, b0, b1, b2, b3),
    );
}

fn tanh_safe(x: f32) -> f32 {
    return tanh(clamp(x, -15.0, 15.0));
}

fn activate(x: f32) -> f32 {
    if (ACT == ACT_GELU) {
        return 0.5 * x * (1.0 + tanh_safe(0.7978845608028654 * (x + 0.044715 * x * x * x)));
    }
    if (ACT == ACT_SILU) {
        return x / (1.0 + exp(-x));
    }
    return x;
}

fn epilogue(gm: u32, gn: u32, v: f32) -> f32 {
    var x = p.alpha * v;
    if (HAS_BIAS) {
        x += bias[gn];
    }
    if (HAS_C) {
        x += load_c(gm * p.n + gn);
    }
    return activate(x);
}

fn store(gm: u32, n0: u32, v: vec4<f32>) {
    if (gm >= p.m) {
        return;
    }
    if (OUT_F16) {
        // Pairs of columns (n0 and N are even, so a pair is all in or all out).
        for (var j = 0u; j < 4u; j += 2u) {
            let gn = n0 + j;
            if (gn < p.n) {
                out[(gm * p.n + gn) >> 1u] = pack_f16x2(epilogue(gm, gn, v[j]), epilogue(gm, gn + 1u, v[j + 1u]));
            }
        }
        return;
    }
    for (var j = 0u; j < 4u; j++) {
        let gn = n0 + j;
        if (gn < p.n) {
            out[gm * p.n + gn] = bitcast<u32>(epilogue(gm, gn, v[j]));
        }
    }
}

// The tile of invocation (lx, ly) of workgroup wid; `lane` is passed on to a_rows.
fn gemm_main(lx: u32, ly: u32, wid: vec3<u32>, lane: u32) {
    let M = p.m;
    let N = p.n;
    let K = p.k;
    // This invocation's rows m0 .. m0 + 7 and columns n0 .. n0 + 7 (TALL: rows m0 .. m0 + 15,
    // columns n0 .. n0 + 3), clamped for loading.
    let m0 = (wid.y * WG_Y + ly) * select(TM, 2u * TM, TALL);
    let n0 = (wid.x * WG_X + lx) * select(TN, TN / 2u, TALL);
    let rows = clamp8(m0, M);
    let cols = clamp8(n0, N);
    var acc = Tile();
    if (TALL && W_DTYPE == DTYPE_F32) {
        // 4 k per step: 2 + 4 vec4 loads, 256 FMAs.
        let K4 = K / 4u;
        let rb = cols.lo * K4;
        for (var kq = 0u; kq < K4; kq++) {
            let b0 = bitcast<vec4<f32>>(b[rb.x + kq]);
            let b1 = bitcast<vec4<f32>>(b[rb.y + kq]);
            let b2 = bitcast<vec4<f32>>(b[rb.z + kq]);
            let b3 = bitcast<vec4<f32>>(b[rb.w + kq]);
            acc = tile_dot4_tall(acc, a_rows(m0, kq, lane), a_rows(m0 + TM, kq, lane), b0, b1, b2, b3);
        }
    } else if (TALL) {
        // 8 k per step: 4 vec4 loads of A and 4 of packed B, 512 FMAs.
        let K8 = K / 8u;
        let rb = cols.lo * K8;
        for (var ko = 0u; ko < K8; ko++) {
            let h0 = unpack8(b[rb.x + ko]);
            let h1 = unpack8(b[rb.y + ko]);
            let h2 = unpack8(b[rb.z + ko]);
            let h3 = unpack8(b[rb.w + ko]);
            acc = tile_dot4_tall(acc, a_rows(m0, 2u * ko, lane), a_rows(m0 + TM, 2u * ko, lane), h0.lo, h1.lo, h2.lo, h3.lo);
            acc = tile_dot4_tall(acc, a_rows(m0, 2u * ko + 1u, lane), a_rows(m0 + TM, 2u * ko + 1u, lane), h0.hi, h1.hi, h2.hi, h3.hi);
        }
    } else if (VEC4 && W_DTYPE == DTYPE_F32) {
        // 4 k per step: 8 + 8 vec4 loads, 256 FMAs.
        let K4 = K / 4u;
        let rb = offs_mul(cols, K4);
        for (var kq = 0u; kq < K4; kq++) {
            acc = tile_dot4(acc, a_rows(m0, kq, lane), b_rows(rb, kq));
        }
    } else if (VEC4) {
        // 8 k per step: 16 vec4 loads of A and 8 of packed B, 512 FMAs.
        let K8 = K / 8u;
        let rb = offs_mul(cols, K8);
        for (var ko = 0u; ko < K8; ko++) {
            let bh = b_halves(rb, ko);
            acc = tile_dot4(acc, a_rows(m0, 2u * ko, lane), bh.lo);
            acc = tile_dot4(acc, a_rows(m0, 2u * ko + 1u, lane), bh.hi);
        }
    } else {
        // Any shape and layout: one k per step, 16 scalar loads, 64 FMAs.
        let ra = offs_mul(rows, K);
        // B at k: a transposed B's rows (offsets cols * K) at k, or a plain B's row k at cols.
        var bo = cols;
        var bs = N;
        if (B_TRANS) {
            bo = offs_mul(cols, K);
            bs = 1u;
        }
        for (var kk = 0u; kk < K; kk++) {
            let ar = splat8(
                vec4<f32>(load_a(ra.lo.x + kk), load_a(ra.lo.y + kk), load_a(ra.lo.z + kk), load_a(ra.lo.w + kk)),
                vec4<f32>(load_a(ra.hi.x + kk), load_a(ra.hi.y + kk), load_a(ra.hi.z + kk), load_a(ra.hi.w + kk)),
            );
            let bk = kk * bs;
            let bl = vec4<f32>(load_b(bo.lo.x + bk), load_b(bo.lo.y + bk), load_b(bo.lo.z + bk), load_b(bo.lo.w + bk));
            let bh = vec4<f32>(load_b(bo.hi.x + bk), load_b(bo.hi.y + bk), load_b(bo.hi.z + bk), load_b(bo.hi.w + bk));
            acc = tile_fma(acc, ar, bl, bh);
        }
    }

    // The rows below M, in a loop (tile_row): one copy of the epilogue, not eight.
    if (TALL) {
        let rows_in = select(0u, min(2u * TM, M - m0), m0 < M);
        for (var j = 0u; j < rows_in; j++) {
            let r = tile_row(acc, j & 7u);
            store(m0 + j, n0, select(r.lo, r.hi, j >= TM));
        }
        return;
    }
    let rows_in = select(0u, min(TM, M - m0), m0 < M);
    for (var j = 0u; j < rows_in; j++) {
        let r = tile_row(acc, j);
        store(m0 + j, n0, r.lo);
        store(m0 + j, n0 + 4u, r.hi);
    }
}
