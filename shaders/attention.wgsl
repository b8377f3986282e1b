// Flash attention: out = softmax(q k^T * scale) v per (batch, head), never forming Nq x Nk.
// q [B, Nq, H, d], k [B, Nk, H, d], v [B, Nk, H, dv] -> out [B, Nq, H, dv].
// A workgroup owns BQ query rows of one (b, h) and one chunk of DVC output columns
// (workgroup_id.z; dv > DVC runs several chunks). It streams BKV keys at a time through
// workgroup memory: scores are accumulated over d in chunks of DC (any d), then an online
// softmax (running max m and sum l per row) rescales the register accumulators.
// Thread t handles row t / TPR and columns lane + TPR * i, i < OV (DVC = TPR * OV).

override BQ: u32 = 16u;
override BKV: u32 = 16u;
override DC: u32 = 32u;
override WG: u32 = 128u; // BQ * TPR
const TPR: u32 = 8u;      // threads per query row
const OV: u32 = 16u;      // output columns per thread
const DVC: u32 = 128u;    // TPR * OV

struct Params {
    nq: u32,
    nk: u32,
    h: u32,
    d: u32,
    dv: u32,
    scale: f32,
    _p0: u32,
    _p1: u32,
}

@group(0) @binding(0) var<storage, read> q: array<f32>;
@group(0) @binding(1) var<storage, read> k: array<f32>;
@group(0) @binding(2) var<storage, read> v: array<f32>;
@group(0) @binding(3) var<storage, read_write> out: array<f32>;
@group(0) @binding(4) var<uniform> p: Params;

var<workgroup> Qs: array<f32, BQ * DC>;
var<workgroup> Ks: array<f32, BKV * DC>;
var<workgroup> Vs: array<f32, BKV * DVC>;
var<workgroup> S: array<f32, BQ * BKV>;
var<workgroup> m_s: array<f32, BQ>;
var<workgroup> l_s: array<f32, BQ>;
var<workgroup> alpha_s: array<f32, BQ>;

@compute @workgroup_size(WG)
fn attention(@builtin(local_invocation_index) tid: u32, @builtin(workgroup_id) wid: vec3<u32>) {
    let H = p.h;
    let d = p.d;
    let dv = p.dv;
    let q0 = wid.x * BQ;
    let bh = wid.y;
    let bi = bh / H;
    let hi = bh % H;
    let c0 = wid.z * DVC;
    let row = tid / TPR;
    let lane = tid % TPR;

    var o: array<f32, 16>; // OV
    for (var i = 0u; i < OV; i++) {
        o[i] = 0.0;
    }
    if (tid < BQ) {
        m_s[tid] = -1.0e30;
        l_s[tid] = 0.0;
    }
    workgroupBarrier();

    for (var j0 = 0u; j0 < p.nk; j0 += BKV) {
        // scores of this tile, BQ * BKV entries spread over the workgroup
        var sacc: array<f32, 4>; // (BQ * BKV) / WG entries, at most 4
        for (var t = 0u; t < 4u; t++) {
            sacc[t] = 0.0;
        }
        for (var dc0 = 0u; dc0 < d; dc0 += DC) {
            for (var e = tid; e < BQ * DC; e += WG) {
                let r = e / DC;
                let cc = dc0 + e % DC;
                let gq = q0 + r;
                var val = 0.0;
                if (gq < p.nq && cc < d) {
                    val = q[((bi * p.nq + gq) * H + hi) * d + cc];
                }
                Qs[e] = val;
            }
            for (var e = tid; e < BKV * DC; e += WG) {
                let r = e / DC;
                let cc = dc0 + e % DC;
                let gk = j0 + r;
                var val = 0.0;
                if (gk < p.nk && cc < d) {
                    val = k[((bi * p.nk + gk) * H + hi) * d + cc];
                }
                Ks[e] = val;
            }
            workgroupBarrier();
            for (var t = 0u; t < 4u; t++) {
                let e = tid + t * WG;
                if (e < BQ * BKV) {
                    let r = e / BKV;
                    let jj = e % BKV;
                    var s = sacc[t];
                    for (var cc = 0u; cc < DC; cc++) {
                        s = fma(Qs[r * DC + cc], Ks[jj * DC + cc], s);
                    }
                    sacc[t] = s;
                }
            }
            workgroupBarrier();
        }
        for (var t = 0u; t < 4u; t++) {
            let e = tid + t * WG;
            if (e < BQ * BKV) {
                S[e] = sacc[t] * p.scale;
            }
        }
        workgroupBarrier();
        // online softmax, one thread per query row
        if (tid < BQ) {
            let nvalid = min(BKV, p.nk - j0);
            let m_old = m_s[tid];
            var mx = m_old;
            for (var jj = 0u; jj < nvalid; jj++) {
                mx = max(mx, S[tid * BKV + jj]);
            }
            var sum = 0.0;
            for (var jj = 0u; jj < BKV; jj++) {
                var pj = 0.0;
                if (jj < nvalid) {
                    pj = exp(S[tid * BKV + jj] - mx);
                }
                S[tid * BKV + jj] = pj;
                sum += pj;
            }
            let a = exp(m_old - mx);
            alpha_s[tid] = a;
            l_s[tid] = l_s[tid] * a + sum;
            m_s[tid] = mx;
        }
        // value tile
        for (var e = tid; e < BKV * DVC; e += WG) {
            let jj = e / DVC;
            let cc = c0 + e % DVC;
            let gk = j0 + jj;
            var val = 0.0;
            if (gk < p.nk && cc < dv) {
                val = v[((bi * p.nk + gk) * H + hi) * dv + cc];
            }
            Vs[e] = val;
        }
        workgroupBarrier();
        let a = alpha_s[row];
        for (var i = 0u; i < OV; i++) {
            o[i] *= a;
        }
        for (var jj = 0u; jj < BKV; jj++) {
            let pj = S[row * BKV + jj];
            for (var i = 0u; i < OV; i++) {
                o[i] = fma(pj, Vs[jj * DVC + lane + TPR * i], o[i]);
            }
        }
        workgroupBarrier();
    }

    let gq = q0 + row;
    if (gq < p.nq) {
        let inv = 1.0 / l_s[row];
        for (var i = 0u; i < OV; i++) {
            let cc = c0 + lane + TPR * i;
            if (cc < dv) {
                out[((bi * p.nq + gq) * H + hi) * dv + cc] = o[i] * inv;
            }
        }
    }
}
