// 2D convolution as an implicit GEMM:
//   out[b, o, oy, ox] = bias[o] + sum_{c, ky, kx} w[o, c, ky, kx] * x[b, c, oy*S + ky - pt, ox*S + kx - pl]
// GEMM rows are output channels (M = O), columns are output pixels of all images
// (N = B * Ho * Wo), depth is K = C * kh * kw (the weight's own row layout). The input tile
// is gathered on the fly with zero padding; the weight is f32, f16 or bf16 (W_DTYPE, packed
// u32 words, unpacked in-shader). Tiles as in gemm.wgsl; all edges bounds-checked.

override WG_X: u32 = 16u;
override WG_Y: u32 = 16u;
override BK: u32 = 16u;
override W_DTYPE: u32 = 0u;
override HAS_BIAS: bool = false;

const TM: u32 = 4u;
const TN: u32 = 4u;

struct Params {
    batch: u32,
    c: u32,
    h: u32,
    w: u32,
    o: u32,
    ho: u32,
    wo: u32,
    kh: u32,
    kw: u32,
    stride: u32,
    pad_top: u32,
    pad_left: u32,
}

@group(0) @binding(0) var<storage, read> x: array<f32>;
@group(0) @binding(1) var<storage, read> wt: array<u32>;
@group(0) @binding(2) var<storage, read> bias: array<f32>;
@group(0) @binding(3) var<storage, read_write> out: array<f32>;
@group(0) @binding(4) var<uniform> p: Params;

var<workgroup> As: array<f32, BK * WG_Y * TM>; // weights [k][o]
var<workgroup> Bs: array<f32, BK * WG_X * TN>; // gathered input [k][pixel]

fn load_w(i: u32) -> f32 {
    if (W_DTYPE == 0u) {
        return bitcast<f32>(wt[i]);
    }
    let word = wt[i >> 1u];
    let h = select(word & 0xffffu, word >> 16u, (i & 1u) == 1u);
    if (W_DTYPE == 1u) {
        return unpack2x16float(h).x;
    }
    return bitcast<f32>(h << 16u);
}

@compute @workgroup_size(WG_X, WG_Y)
fn conv2d(@builtin(local_invocation_id) lid: vec3<u32>, @builtin(workgroup_id) wid: vec3<u32>) {
    let BM = WG_Y * TM;
    let BN = WG_X * TN;
    let M = p.o;
    let HWo = p.ho * p.wo;
    let N = p.batch * HWo;
    let KK = p.kh * p.kw;
    let K = p.c * KK;
    let m0 = wid.y * BM;
    let n0 = wid.x * BN;
    let tid = lid.y * WG_X + lid.x;
    let nt = WG_X * WG_Y;

    var acc: array<f32, 16>;
    for (var i = 0u; i < TM * TN; i++) {
        acc[i] = 0.0;
    }

    for (var k0 = 0u; k0 < K; k0 += BK) {
        for (var e = tid; e < BM * BK; e += nt) {
            let mm = e / BK;
            let kk = e % BK;
            let gm = m0 + mm;
            let gk = k0 + kk;
            var v = 0.0;
            if (gm < M && gk < K) {
                v = load_w(gm * K + gk);
            }
            As[kk * BM + mm] = v;
        }
        for (var e = tid; e < BN * BK; e += nt) {
            let kk = e / BN;
            let nn = e % BN;
            let gn = n0 + nn;
            let gk = k0 + kk;
            var v = 0.0;
            if (gn < N && gk < K) {
                let bi = gn / HWo;
                let pix = gn % HWo;
                let oy = pix / p.wo;
                let ox = pix % p.wo;
                let ci = gk / KK;
                let r = gk % KK;
                let ky = r / p.kw;
                let kx = r % p.kw;
                let iy = i32(oy * p.stride + ky) - i32(p.pad_top);
                let ix = i32(ox * p.stride + kx) - i32(p.pad_left);
                if (iy >= 0 && iy < i32(p.h) && ix >= 0 && ix < i32(p.w)) {
                    v = x[((bi * p.c + ci) * p.h + u32(iy)) * p.w + u32(ix)];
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

    for (var j = 0u; j < TN; j++) {
        let gn = n0 + lid.x + j * WG_X;
        if (gn >= N) {
            continue;
        }
        let bi = gn / HWo;
        let pix = gn % HWo;
        for (var i = 0u; i < TM; i++) {
            let gm = m0 + lid.y + i * WG_Y;
            if (gm < M) {
                var v = acc[i * TN + j];
                if (HAS_BIAS) {
                    v += bias[gm];
                }
                out[(bi * M + gm) * HWo + pix] = v;
            }
        }
    }
}
