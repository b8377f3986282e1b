// Flash attention: out = softmax(q k^T * scale) v per (batch, head), never forming Nq x Nk.
// q [B, Nq, H, d], k [B, Nk, H, d], v [B, Nk, H, dv] -> out [B, Nq, H, dv].
// A workgroup of 64 owns BQ = 32 query rows of one (b, h) and one chunk of DVC = 128 output
// columns (workgroup_id.z; wider dv runs several chunks). It walks the keys in tiles of
// BKV = 64:
//  1. scores: each invocation computes an 8 row x 4 key block of S = q k^T * scale, reading q
//     and k straight from storage (vec4 along d when d % 4 == 0) into named registers, and
//     stores it transposed (key-major, rows contiguous) in workgroup memory;
//  2. online softmax in registers: the 16 invocations sharing rows exchange partial row maxima
//     through workgroup memory, so all of them hold the same running max m; each turns its
//     scores into P = exp(S - m), keeps its own partial row sum l (rescaled like the output),
//     rescales its output block by alpha = exp(m_old - m) and stores P for step 3; the partial
//     sums are added up once at the end;
//  3. P v: each invocation owns an 8 row x 8 column block of the output in registers, reading
//     P (vec4 over rows) from workgroup memory and v (vec4 along dv when dv % 4 == 0) from
//     storage.
// Tuned for CPU Vulkan (llvmpipe), where loads are per-lane scalar loops and barriers are
// coroutine switches: few, wide loads per FMA and two barriers per 64 keys (the score and
// maximum buffers are rewritten only after the next barrier, so no third one is needed). Rows and keys
// past the edges are clamped for loading; their scores are masked to P = 0 and their outputs
// are not stored.

override D4: bool = false; // d % 4 == 0
override V4: bool = false; // dv % 4 == 0

const BQ: u32 = 32u;
const BKV: u32 = 64u;
const DVC: u32 = 128u;
const WG: u32 = 64u;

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

@group(0) @binding(0) var<storage, read> q: array<vec4<f32>>;
@group(0) @binding(1) var<storage, read> k: array<vec4<f32>>;
@group(0) @binding(2) var<storage, read> v: array<vec4<f32>>;
@group(0) @binding(3) var<storage, read_write> out: array<f32>;
@group(0) @binding(4) var<uniform> p: Params;

// Scores, then probabilities, of one key tile: St[(key * BQ + row) / 4][row % 4].
var<workgroup> St: array<vec4<f32>, 512>; // BKV * BQ / 4
// Per-invocation partial row maxima of the tile (then, at the end, partial row sums):
// Pm[(g * BQ + row) / 4][row % 4] for the 16 key groups g.
var<workgroup> Pm: array<vec4<f32>, 128>; // 16 * BQ / 4

fn qs(i: u32) -> f32 {
    return q[i >> 2u][i & 3u];
}

fn ks(i: u32) -> f32 {
    return k[i >> 2u][i & 3u];
}

fn vs(i: u32) -> f32 {
    return v[i >> 2u][i & 3u];
}

// acc[j] += dot(av, bj) for four columns, as FMA chains over the four components.
fn dot4(acc: vec4<f32>, av: vec4<f32>, b0: vec4<f32>, b1: vec4<f32>, b2: vec4<f32>, b3: vec4<f32>) -> vec4<f32> {
    var r = fma(vec4<f32>(av.x), vec4<f32>(b0.x, b1.x, b2.x, b3.x), acc);
    r = fma(vec4<f32>(av.y), vec4<f32>(b0.y, b1.y, b2.y, b3.y), r);
    r = fma(vec4<f32>(av.z), vec4<f32>(b0.z, b1.z, b2.z, b3.z), r);
    return fma(vec4<f32>(av.w), vec4<f32>(b0.w, b1.w, b2.w, b3.w), r);
}

// Eight output columns c .. c + 7 of key row `kr` (element offset of v), clamped into range.
struct V8 {
    lo: vec4<f32>,
    hi: vec4<f32>,
}

fn load_v8(kr: u32, c: u32) -> V8 {
    let dv = p.dv;
    if (V4) {
        return V8(v[(kr + min(c, dv - 4u)) >> 2u], v[(kr + min(c + 4u, dv - 4u)) >> 2u]);
    }
    return V8(
        vec4<f32>(vs(kr + min(c, dv - 1u)), vs(kr + min(c + 1u, dv - 1u)), vs(kr + min(c + 2u, dv - 1u)), vs(kr + min(c + 3u, dv - 1u))),
        vec4<f32>(vs(kr + min(c + 4u, dv - 1u)), vs(kr + min(c + 5u, dv - 1u)), vs(kr + min(c + 6u, dv - 1u)), vs(kr + min(c + 7u, dv - 1u))),
    );
}

fn store(gq: u32, rowbase: u32, c: u32, o: vec4<f32>, inv: f32) {
    if (gq >= p.nq) {
        return;
    }
    for (var j = 0u; j < 4u; j++) {
        if (c + j < p.dv) {
            out[rowbase + c + j] = o[j] * inv;
        }
    }
}

@compute @workgroup_size(64)
fn attention(@builtin(local_invocation_index) tid: u32, @builtin(workgroup_id) wid: vec3<u32>) {
    let H = p.h;
    let d = p.d;
    let dv = p.dv;
    let nq = p.nq;
    let nk = p.nk;
    let q0 = wid.x * BQ;
    let bh = wid.y;
    let bi = bh / H;
    let hi = bh % H;
    let c0 = wid.z * DVC;
    // scores block: rows r0 .. r0 + 7, keys kq0 .. kq0 + 3 of the tile
    let r0 = (tid / 16u) * 8u;
    let kq0 = (tid % 16u) * 4u;
    // output block: rows r0 .. r0 + 7, columns cc .. cc + 7
    let cc = c0 + (tid % 16u) * 8u;
    let qr0 = ((bi * nq + min(q0 + r0 + 0u, nq - 1u)) * H + hi) * d;
    let qr1 = ((bi * nq + min(q0 + r0 + 1u, nq - 1u)) * H + hi) * d;
    let qr2 = ((bi * nq + min(q0 + r0 + 2u, nq - 1u)) * H + hi) * d;
    let qr3 = ((bi * nq + min(q0 + r0 + 3u, nq - 1u)) * H + hi) * d;
    let qr4 = ((bi * nq + min(q0 + r0 + 4u, nq - 1u)) * H + hi) * d;
    let qr5 = ((bi * nq + min(q0 + r0 + 5u, nq - 1u)) * H + hi) * d;
    let qr6 = ((bi * nq + min(q0 + r0 + 6u, nq - 1u)) * H + hi) * d;
    let qr7 = ((bi * nq + min(q0 + r0 + 7u, nq - 1u)) * H + hi) * d;
    var o0a = vec4<f32>(0.0);
    var o0b = vec4<f32>(0.0);
    var o1a = vec4<f32>(0.0);
    var o1b = vec4<f32>(0.0);
    var o2a = vec4<f32>(0.0);
    var o2b = vec4<f32>(0.0);
    var o3a = vec4<f32>(0.0);
    var o3b = vec4<f32>(0.0);
    var o4a = vec4<f32>(0.0);
    var o4b = vec4<f32>(0.0);
    var o5a = vec4<f32>(0.0);
    var o5b = vec4<f32>(0.0);
    var o6a = vec4<f32>(0.0);
    var o6b = vec4<f32>(0.0);
    var o7a = vec4<f32>(0.0);
    var o7b = vec4<f32>(0.0);
    let pm0 = ((tid % 16u) * BQ + r0) >> 2u;
    var m_lo = vec4<f32>(-1.0e30);
    var m_hi = vec4<f32>(-1.0e30);
    var l_lo = vec4<f32>(0.0);
    var l_hi = vec4<f32>(0.0);
    for (var j0 = 0u; j0 < nk; j0 += BKV) {
        let kr0 = ((bi * nk + min(j0 + kq0 + 0u, nk - 1u)) * H + hi) * d;
        let kr1 = ((bi * nk + min(j0 + kq0 + 1u, nk - 1u)) * H + hi) * d;
        let kr2 = ((bi * nk + min(j0 + kq0 + 2u, nk - 1u)) * H + hi) * d;
        let kr3 = ((bi * nk + min(j0 + kq0 + 3u, nk - 1u)) * H + hi) * d;
        var s0 = vec4<f32>(0.0);
        var s1 = vec4<f32>(0.0);
        var s2 = vec4<f32>(0.0);
        var s3 = vec4<f32>(0.0);
        var s4 = vec4<f32>(0.0);
        var s5 = vec4<f32>(0.0);
        var s6 = vec4<f32>(0.0);
        var s7 = vec4<f32>(0.0);
        if (D4) {
            for (var dd = 0u; dd < d; dd += 4u) {
                let kb0 = k[(kr0 + dd) >> 2u];
                let kb1 = k[(kr1 + dd) >> 2u];
                let kb2 = k[(kr2 + dd) >> 2u];
                let kb3 = k[(kr3 + dd) >> 2u];
                s0 = dot4(s0, q[(qr0 + dd) >> 2u], kb0, kb1, kb2, kb3);
                s1 = dot4(s1, q[(qr1 + dd) >> 2u], kb0, kb1, kb2, kb3);
                s2 = dot4(s2, q[(qr2 + dd) >> 2u], kb0, kb1, kb2, kb3);
                s3 = dot4(s3, q[(qr3 + dd) >> 2u], kb0, kb1, kb2, kb3);
                s4 = dot4(s4, q[(qr4 + dd) >> 2u], kb0, kb1, kb2, kb3);
                s5 = dot4(s5, q[(qr5 + dd) >> 2u], kb0, kb1, kb2, kb3);
                s6 = dot4(s6, q[(qr6 + dd) >> 2u], kb0, kb1, kb2, kb3);
                s7 = dot4(s7, q[(qr7 + dd) >> 2u], kb0, kb1, kb2, kb3);
            }
        } else {
            for (var dd = 0u; dd < d; dd++) {
                let kb = vec4<f32>(ks(kr0 + dd), ks(kr1 + dd), ks(kr2 + dd), ks(kr3 + dd));
                s0 = fma(vec4<f32>(qs(qr0 + dd)), kb, s0);
                s1 = fma(vec4<f32>(qs(qr1 + dd)), kb, s1);
                s2 = fma(vec4<f32>(qs(qr2 + dd)), kb, s2);
                s3 = fma(vec4<f32>(qs(qr3 + dd)), kb, s3);
                s4 = fma(vec4<f32>(qs(qr4 + dd)), kb, s4);
                s5 = fma(vec4<f32>(qs(qr5 + dd)), kb, s5);
                s6 = fma(vec4<f32>(qs(qr6 + dd)), kb, s6);
                s7 = fma(vec4<f32>(qs(qr7 + dd)), kb, s7);
            }
        }
        let nvalid = min(BKV, nk - j0);
        let kvalid = vec4<u32>(kq0) + vec4<u32>(0u, 1u, 2u, 3u) < vec4<u32>(nvalid);
        s0 = select(vec4<f32>(-1.0e30), s0 * p.scale, kvalid);
        s1 = select(vec4<f32>(-1.0e30), s1 * p.scale, kvalid);
        s2 = select(vec4<f32>(-1.0e30), s2 * p.scale, kvalid);
        s3 = select(vec4<f32>(-1.0e30), s3 * p.scale, kvalid);
        s4 = select(vec4<f32>(-1.0e30), s4 * p.scale, kvalid);
        s5 = select(vec4<f32>(-1.0e30), s5 * p.scale, kvalid);
        s6 = select(vec4<f32>(-1.0e30), s6 * p.scale, kvalid);
        s7 = select(vec4<f32>(-1.0e30), s7 * p.scale, kvalid);
        Pm[pm0] = vec4<f32>(max(max(s0.x, s0.y), max(s0.z, s0.w)), max(max(s1.x, s1.y), max(s1.z, s1.w)), max(max(s2.x, s2.y), max(s2.z, s2.w)), max(max(s3.x, s3.y), max(s3.z, s3.w)));
        Pm[pm0 + 1u] = vec4<f32>(max(max(s4.x, s4.y), max(s4.z, s4.w)), max(max(s5.x, s5.y), max(s5.z, s5.w)), max(max(s6.x, s6.y), max(s6.z, s6.w)), max(max(s7.x, s7.y), max(s7.z, s7.w)));
        workgroupBarrier();
        var n_lo = m_lo;
        var n_hi = m_hi;
        for (var g = 0u; g < 16u; g++) {
            n_lo = max(n_lo, Pm[(g * BQ + r0) >> 2u]);
            n_hi = max(n_hi, Pm[((g * BQ + r0) >> 2u) + 1u]);
        }
        let al = exp(m_lo - n_lo);
        let ah = exp(m_hi - n_hi);
        m_lo = n_lo;
        m_hi = n_hi;
        s0 = exp(s0 - vec4<f32>(n_lo.x));
        s1 = exp(s1 - vec4<f32>(n_lo.y));
        s2 = exp(s2 - vec4<f32>(n_lo.z));
        s3 = exp(s3 - vec4<f32>(n_lo.w));
        s4 = exp(s4 - vec4<f32>(n_hi.x));
        s5 = exp(s5 - vec4<f32>(n_hi.y));
        s6 = exp(s6 - vec4<f32>(n_hi.z));
        s7 = exp(s7 - vec4<f32>(n_hi.w));
        l_lo = fma(l_lo, al, vec4<f32>(dot(s0, vec4<f32>(1.0)), dot(s1, vec4<f32>(1.0)), dot(s2, vec4<f32>(1.0)), dot(s3, vec4<f32>(1.0))));
        l_hi = fma(l_hi, ah, vec4<f32>(dot(s4, vec4<f32>(1.0)), dot(s5, vec4<f32>(1.0)), dot(s6, vec4<f32>(1.0)), dot(s7, vec4<f32>(1.0))));
        St[((kq0 + 0u) * BQ + r0) >> 2u] = vec4<f32>(s0.x, s1.x, s2.x, s3.x);
        St[((kq0 + 0u) * BQ + r0 + 4u) >> 2u] = vec4<f32>(s4.x, s5.x, s6.x, s7.x);
        St[((kq0 + 1u) * BQ + r0) >> 2u] = vec4<f32>(s0.y, s1.y, s2.y, s3.y);
        St[((kq0 + 1u) * BQ + r0 + 4u) >> 2u] = vec4<f32>(s4.y, s5.y, s6.y, s7.y);
        St[((kq0 + 2u) * BQ + r0) >> 2u] = vec4<f32>(s0.z, s1.z, s2.z, s3.z);
        St[((kq0 + 2u) * BQ + r0 + 4u) >> 2u] = vec4<f32>(s4.z, s5.z, s6.z, s7.z);
        St[((kq0 + 3u) * BQ + r0) >> 2u] = vec4<f32>(s0.w, s1.w, s2.w, s3.w);
        St[((kq0 + 3u) * BQ + r0 + 4u) >> 2u] = vec4<f32>(s4.w, s5.w, s6.w, s7.w);
        o0a *= al.x;
        o0b *= al.x;
        o1a *= al.y;
        o1b *= al.y;
        o2a *= al.z;
        o2b *= al.z;
        o3a *= al.w;
        o3b *= al.w;
        o4a *= ah.x;
        o4b *= ah.x;
        o5a *= ah.y;
        o5b *= ah.y;
        o6a *= ah.z;
        o6b *= ah.z;
        o7a *= ah.w;
        o7b *= ah.w;
        workgroupBarrier();
        for (var jj = 0u; jj < nvalid; jj++) {
            let pl = St[(jj * BQ + r0) >> 2u];
            let ph = St[((jj * BQ + r0) >> 2u) + 1u];
            let vv = load_v8(((bi * nk + j0 + jj) * H + hi) * dv, cc);
            o0a = fma(vec4<f32>(pl.x), vv.lo, o0a);
            o0b = fma(vec4<f32>(pl.x), vv.hi, o0b);
            o1a = fma(vec4<f32>(pl.y), vv.lo, o1a);
            o1b = fma(vec4<f32>(pl.y), vv.hi, o1b);
            o2a = fma(vec4<f32>(pl.z), vv.lo, o2a);
            o2b = fma(vec4<f32>(pl.z), vv.hi, o2b);
            o3a = fma(vec4<f32>(pl.w), vv.lo, o3a);
            o3b = fma(vec4<f32>(pl.w), vv.hi, o3b);
            o4a = fma(vec4<f32>(ph.x), vv.lo, o4a);
            o4b = fma(vec4<f32>(ph.x), vv.hi, o4b);
            o5a = fma(vec4<f32>(ph.y), vv.lo, o5a);
            o5b = fma(vec4<f32>(ph.y), vv.hi, o5b);
            o6a = fma(vec4<f32>(ph.z), vv.lo, o6a);
            o6b = fma(vec4<f32>(ph.z), vv.hi, o6b);
            o7a = fma(vec4<f32>(ph.w), vv.lo, o7a);
            o7b = fma(vec4<f32>(ph.w), vv.hi, o7b);
        }
    }
    // row sums: add up the 16 partial sums of each row
    workgroupBarrier();
    Pm[pm0] = l_lo;
    Pm[pm0 + 1u] = l_hi;
    workgroupBarrier();
    var t_lo = vec4<f32>(0.0);
    var t_hi = vec4<f32>(0.0);
    for (var g = 0u; g < 16u; g++) {
        t_lo += Pm[(g * BQ + r0) >> 2u];
        t_hi += Pm[((g * BQ + r0) >> 2u) + 1u];
    }
    let inv_lo = 1.0 / t_lo;
    let inv_hi = 1.0 / t_hi;
    {
        let gq = q0 + r0 + 0u;
        let inv = inv_lo.x;
        let rowbase = ((bi * nq + min(gq, nq - 1u)) * H + hi) * dv;
        store(gq, rowbase, cc, o0a, inv);
        store(gq, rowbase, cc + 4u, o0b, inv);
    }
    {
        let gq = q0 + r0 + 1u;
        let inv = inv_lo.y;
        let rowbase = ((bi * nq + min(gq, nq - 1u)) * H + hi) * dv;
        store(gq, rowbase, cc, o1a, inv);
        store(gq, rowbase, cc + 4u, o1b, inv);
    }
    {
        let gq = q0 + r0 + 2u;
        let inv = inv_lo.z;
        let rowbase = ((bi * nq + min(gq, nq - 1u)) * H + hi) * dv;
        store(gq, rowbase, cc, o2a, inv);
        store(gq, rowbase, cc + 4u, o2b, inv);
    }
    {
        let gq = q0 + r0 + 3u;
        let inv = inv_lo.w;
        let rowbase = ((bi * nq + min(gq, nq - 1u)) * H + hi) * dv;
        store(gq, rowbase, cc, o3a, inv);
        store(gq, rowbase, cc + 4u, o3b, inv);
    }
    {
        let gq = q0 + r0 + 4u;
        let inv = inv_hi.x;
        let rowbase = ((bi * nq + min(gq, nq - 1u)) * H + hi) * dv;
        store(gq, rowbase, cc, o4a, inv);
        store(gq, rowbase, cc + 4u, o4b, inv);
    }
    {
        let gq = q0 + r0 + 5u;
        let inv = inv_hi.y;
        let rowbase = ((bi * nq + min(gq, nq - 1u)) * H + hi) * dv;
        store(gq, rowbase, cc, o5a, inv);
        store(gq, rowbase, cc + 4u, o5b, inv);
    }
    {
        let gq = q0 + r0 + 6u;
        let inv = inv_hi.z;
        let rowbase = ((bi * nq + min(gq, nq - 1u)) * H + hi) * dv;
        store(gq, rowbase, cc, o6a, inv);
        store(gq, rowbase, cc + 4u, o6b, inv);
    }
    {
        let gq = q0 + r0 + 7u;
        let inv = inv_hi.w;
        let rowbase = ((bi * nq + min(gq, nq - 1u)) * H + hi) * dv;
        store(gq, rowbase, cc, o7a, inv);
        store(gq, rowbase, cc + 4u, o7b, inv);
    }
}
