// Tiled GEMM with a fused epilogue:
//   out[M, N] = act(alpha * A[M, K] * op(B) + bias[N] + C[M, N])
// op(B) = B^T with B stored [N, K] (a linear weight) when B_TRANS, else B stored [K, N].
// A is f32; B and C are f32, f16 or bf16 (W_DTYPE / C_DTYPE), read as packed u32 words
// (element 2i in the low half of word i) and unpacked in-shader, so no f16 feature is needed.
// A workgroup of WG_X x WG_Y threads computes a (WG_Y*TM) x (WG_X*TN) tile, staging BK-deep
// slices of A and B through workgroup memory; every edge is bounds-checked, so M, N, K need not
// divide the tile sizes. With VEC4 (K % 4 == 0) A is loaded as vec4.

override WG_X: u32 = 16u;
override WG_Y: u32 = 16u;
override BK: u32 = 16u;
override W_DTYPE: u32 = 0u; // 0 f32, 1 f16, 2 bf16
override C_DTYPE: u32 = 0u;
override B_TRANS: bool = true;
override HAS_BIAS: bool = false;
override HAS_C: bool = false;
override ACT: u32 = 0u; // 0 none, 1 GELU (tanh), 2 SiLU
override VEC4: bool = false;

const TM: u32 = 4u;
const TN: u32 = 4u;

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

@group(0) @binding(0) var<storage, read> a: array<vec4<f32>>;
@group(0) @binding(1) var<storage, read> b: array<u32>;
@group(0) @binding(2) var<storage, read> bias: array<f32>;
@group(0) @binding(3) var<storage, read> c: array<u32>;
@group(0) @binding(4) var<storage, read_write> out: array<f32>;
@group(0) @binding(5) var<uniform> p: Params;

var<workgroup> As: array<f32, BK * WG_Y * TM>; // [k][m]
var<workgroup> Bs: array<f32, BK * WG_X * TN>; // [k][n]

fn load_a(i: u32) -> f32 {
    return a[i >> 2u][i & 3u];
}

fn unpack_elem(word: u32, odd: bool, dt: u32) -> f32 {
    let h = select(word & 0xffffu, word >> 16u, odd);
    if (dt == 1u) {
        return unpack2x16float(h).x;
    }
    return bitcast<f32>(h << 16u);
}

fn load_b(i: u32) -> f32 {
    if (W_DTYPE == 0u) {
        return bitcast<f32>(b[i]);
    }
    return unpack_elem(b[i >> 1u], (i & 1u) == 1u, W_DTYPE);
}

fn load_c(i: u32) -> f32 {
    if (C_DTYPE == 0u) {
        return bitcast<f32>(c[i]);
    }
    return unpack_elem(c[i >> 1u], (i & 1u) == 1u, C_DTYPE);
}

fn tanh_safe(x: f32) -> f32 {
    return tanh(clamp(x, -15.0, 15.0));
}

fn activate(x: f32) -> f32 {
    if (ACT == 1u) {
        return 0.5 * x * (1.0 + tanh_safe(0.7978845608028654 * (x + 0.044715 * x * x * x)));
    }
    if (ACT == 2u) {
        return x / (1.0 + exp(-x));
    }
    return x;
}

@compute @workgroup_size(WG_X, WG_Y)
fn gemm(@builtin(local_invocation_id) lid: vec3<u32>, @builtin(workgroup_id) wid: vec3<u32>) {
    let BM = WG_Y * TM;
    let BN = WG_X * TN;
    let M = p.m;
    let N = p.n;
    let K = p.k;
    let m0 = wid.y * BM;
    let n0 = wid.x * BN;
    let tid = lid.y * WG_X + lid.x;
    let nt = WG_X * WG_Y;

    var acc: array<f32, 16>; // TM * TN
    for (var i = 0u; i < TM * TN; i++) {
        acc[i] = 0.0;
    }

    for (var k0 = 0u; k0 < K; k0 += BK) {
        // A tile: BM rows x BK columns, stored transposed [k][m].
        if (VEC4) {
            for (var e = tid; e < BM * BK / 4u; e += nt) {
                let mm = e / (BK / 4u);
                let kk = (e % (BK / 4u)) * 4u;
                let gm = m0 + mm;
                let gk = k0 + kk;
                var v = vec4<f32>(0.0);
                if (gm < M && gk < K) {
                    v = a[(gm * K + gk) >> 2u];
                }
                As[kk * BM + mm] = v.x;
                As[(kk + 1u) * BM + mm] = v.y;
                As[(kk + 2u) * BM + mm] = v.z;
                As[(kk + 3u) * BM + mm] = v.w;
            }
        } else {
            for (var e = tid; e < BM * BK; e += nt) {
                let mm = e / BK;
                let kk = e % BK;
                let gm = m0 + mm;
                let gk = k0 + kk;
                var v = 0.0;
                if (gm < M && gk < K) {
                    v = load_a(gm * K + gk);
                }
                As[kk * BM + mm] = v;
            }
        }
        // B tile: BK x BN, stored [k][n].
        for (var e = tid; e < BN * BK; e += nt) {
            var nn: u32;
            var kk: u32;
            if (B_TRANS) {
                nn = e / BK;
                kk = e % BK;
            } else {
                kk = e / BN;
                nn = e % BN;
            }
            let gn = n0 + nn;
            let gk = k0 + kk;
            var v = 0.0;
            if (gn < N && gk < K) {
                if (B_TRANS) {
                    v = load_b(gn * K + gk);
                } else {
                    v = load_b(gk * N + gn);
                }
            }
            Bs[kk * BN + nn] = v;
        }
        workgroupBarrier();
        for (var kk = 0u; kk < BK; kk++) {
            var ar: array<f32, 4>;
            var br: array<f32, 4>;
            for (var i = 0u; i < TM; i++) {
                ar[i] = As[kk * BM + lid.y + i * WG_Y];
            }
            for (var j = 0u; j < TN; j++) {
                br[j] = Bs[kk * BN + lid.x + j * WG_X];
            }
            for (var i = 0u; i < TM; i++) {
                for (var j = 0u; j < TN; j++) {
                    acc[i * TN + j] = fma(ar[i], br[j], acc[i * TN + j]);
                }
            }
        }
        workgroupBarrier();
    }

    for (var i = 0u; i < TM; i++) {
        let gm = m0 + lid.y + i * WG_Y;
        for (var j = 0u; j < TN; j++) {
            let gn = n0 + lid.x + j * WG_X;
            if (gm < M && gn < N) {
                var v = p.alpha * acc[i * TN + j];
                if (HAS_BIAS) {
                    v += bias[gn];
                }
                if (HAS_C) {
                    v += load_c(gm * N + gn);
                }
                out[gm * N + gn] = activate(v);
            }
        }
    }
}
