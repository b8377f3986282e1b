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
    // This invocation's rows m0 .. m0 + 7 and columns n0 .. n0 + 7 (clamped for loading).
    let m0 = (wid.y * WG_Y + ly) * TM;
    let n0 = (wid.x * WG_X + lx) * TN;
    let r0 = min(m0 + 0u, M - 1u);
    let r1 = min(m0 + 1u, M - 1u);
    let r2 = min(m0 + 2u, M - 1u);
    let r3 = min(m0 + 3u, M - 1u);
    let r4 = min(m0 + 4u, M - 1u);
    let r5 = min(m0 + 5u, M - 1u);
    let r6 = min(m0 + 6u, M - 1u);
    let r7 = min(m0 + 7u, M - 1u);
    let s0 = min(n0 + 0u, N - 1u);
    let s1 = min(n0 + 1u, N - 1u);
    let s2 = min(n0 + 2u, N - 1u);
    let s3 = min(n0 + 3u, N - 1u);
    let s4 = min(n0 + 4u, N - 1u);
    let s5 = min(n0 + 5u, N - 1u);
    let s6 = min(n0 + 6u, N - 1u);
    let s7 = min(n0 + 7u, N - 1u);
    var acc = Tile();
    if (VEC4 && W_DTYPE == DTYPE_F32) {
        // 4 k per step: 8 + 8 vec4 loads, 256 FMAs.
        let K4 = K / 4u;
        let rb0 = s0 * K4;
        let rb1 = s1 * K4;
        let rb2 = s2 * K4;
        let rb3 = s3 * K4;
        let rb4 = s4 * K4;
        let rb5 = s5 * K4;
        let rb6 = s6 * K4;
        let rb7 = s7 * K4;
        for (var kq = 0u; kq < K4; kq++) {
            let ar = a_rows(m0, kq, lane);
            let b0 = bitcast<vec4<f32>>(b[rb0 + kq]);
            let b1 = bitcast<vec4<f32>>(b[rb1 + kq]);
            let b2 = bitcast<vec4<f32>>(b[rb2 + kq]);
            let b3 = bitcast<vec4<f32>>(b[rb3 + kq]);
            let b4 = bitcast<vec4<f32>>(b[rb4 + kq]);
            let b5 = bitcast<vec4<f32>>(b[rb5 + kq]);
            let b6 = bitcast<vec4<f32>>(b[rb6 + kq]);
            let b7 = bitcast<vec4<f32>>(b[rb7 + kq]);
            acc = tile_dot4(acc, ar, b0, b1, b2, b3, b4, b5, b6, b7);
        }
    } else if (VEC4) {
        // 8 k per step: 16 vec4 loads of A and 8 of packed B, 512 FMAs.
        let K4 = K / 4u;
        let K8 = K / 8u;
        let rb0 = s0 * K8;
        let rb1 = s1 * K8;
        let rb2 = s2 * K8;
        let rb3 = s3 * K8;
        let rb4 = s4 * K8;
        let rb5 = s5 * K8;
        let rb6 = s6 * K8;
        let rb7 = s7 * K8;
        for (var ko = 0u; ko < K8; ko++) {
            let b0 = unpack8(b[rb0 + ko]);
            let b1 = unpack8(b[rb1 + ko]);
            let b2 = unpack8(b[rb2 + ko]);
            let b3 = unpack8(b[rb3 + ko]);
            let b4 = unpack8(b[rb4 + ko]);
            let b5 = unpack8(b[rb5 + ko]);
            let b6 = unpack8(b[rb6 + ko]);
            let b7 = unpack8(b[rb7 + ko]);
            acc = tile_dot4(acc, a_rows(m0, 2u * ko, lane), b0.lo, b1.lo, b2.lo, b3.lo, b4.lo, b5.lo, b6.lo, b7.lo);
            acc = tile_dot4(acc, a_rows(m0, 2u * ko + 1u, lane), b0.hi, b1.hi, b2.hi, b3.hi, b4.hi, b5.hi, b6.hi, b7.hi);
        }
    } else {
        // Any shape and layout: one k per step, 16 scalar loads, 64 FMAs.
        for (var kk = 0u; kk < K; kk++) {
            let ar = Rows8(
                vec4<f32>(load_a(r0 * K + kk)),
                vec4<f32>(load_a(r1 * K + kk)),
                vec4<f32>(load_a(r2 * K + kk)),
                vec4<f32>(load_a(r3 * K + kk)),
                vec4<f32>(load_a(r4 * K + kk)),
                vec4<f32>(load_a(r5 * K + kk)),
                vec4<f32>(load_a(r6 * K + kk)),
                vec4<f32>(load_a(r7 * K + kk)),
            );
            var bl: vec4<f32>;
            var bh: vec4<f32>;
            if (B_TRANS) {
                bl = vec4<f32>(load_b(s0 * K + kk), load_b(s1 * K + kk), load_b(s2 * K + kk), load_b(s3 * K + kk));
                bh = vec4<f32>(load_b(s4 * K + kk), load_b(s5 * K + kk), load_b(s6 * K + kk), load_b(s7 * K + kk));
            } else {
                let row = kk * N;
                bl = vec4<f32>(load_b(row + s0), load_b(row + s1), load_b(row + s2), load_b(row + s3));
                bh = vec4<f32>(load_b(row + s4), load_b(row + s5), load_b(row + s6), load_b(row + s7));
            }
            acc = tile_fma(acc, ar, bl, bh);
        }
    }

    store(m0 + 0u, n0, acc.c0a);
    store(m0 + 0u, n0 + 4u, acc.c0b);
    store(m0 + 1u, n0, acc.c1a);
    store(m0 + 1u, n0 + 4u, acc.c1b);
    store(m0 + 2u, n0, acc.c2a);
    store(m0 + 2u, n0 + 4u, acc.c2b);
    store(m0 + 3u, n0, acc.c3a);
    store(m0 + 3u, n0 + 4u, acc.c3b);
    store(m0 + 4u, n0, acc.c4a);
    store(m0 + 4u, n0 + 4u, acc.c4b);
    store(m0 + 5u, n0, acc.c5a);
    store(m0 + 5u, n0 + 4u, acc.c5b);
    store(m0 + 6u, n0, acc.c6a);
    store(m0 + 6u, n0 + 4u, acc.c6b);
    store(m0 + 7u, n0, acc.c7a);
    store(m0 + 7u, n0 + 4u, acc.c7b);
}
