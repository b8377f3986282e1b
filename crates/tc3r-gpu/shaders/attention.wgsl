// Flash attention: out = softmax(q k^T * scale) v per (batch, head), never forming Nq x Nk.
// q [B, Nq, H, d], k [B, Nk, H, d], v [B, Nk, H, dv] -> out [B, Nq, H, dv].
// A workgroup of 8 owns BQ = 16 query rows of one (b, h) and one chunk of DVC = 128 output
// columns (workgroup_id.z; wider dv runs several chunks). It walks the keys in tiles of
// BKV = 64:
//  1. scores: each invocation computes a 16 row x 8 key block of S = q k^T * scale, reading q
//     and k straight from storage (vec4 along d when d % 4 == 0) into named registers, and
//     stores it transposed (key-major, rows contiguous) in workgroup memory;
//  2. online softmax in registers: the 8 invocations sharing rows exchange partial row maxima
//     through workgroup memory, so all of them hold the same running max m; each turns its
//     scores into P = exp(S - m), keeps its own partial row sum l (rescaled like the output),
//     rescales its output block by alpha = exp(m_old - m) and stores P for step 3; the partial
//     sums are added up once at the end;
//  3. P v: each invocation owns a 16 row x 16 column block of the output (the same rows) in
//     registers, reading P (vec4 over rows) from workgroup memory and v (vec4 along dv when
//     dv % 4 == 0) from storage.
// Tuned for CPU Vulkan (llvmpipe), where loads are per-lane scalar loops and barriers are
// coroutine switches (a workgroup of 8 is one 8-wide SIMD batch): few, wide loads per FMA (24 loads per 512 FMAs for the scores,
// 8 per 256 for P v) and two barriers per 64 keys (the score and maximum buffers are
// rewritten only after the next barrier, so no third one is needed). Rows and keys past the
// edges are clamped for loading; their scores are masked to P = 0 and their outputs are not
// stored.
//
// The attention entry point is in one of two small files appended to this one (see
// pipeline.rs): attention_entry.wgsl runs anywhere; attention_subgroup.wgsl, for devices whose
// subgroups are exactly 8 wide (the workgroup is then one subgroup), has lanes j and j + 8 of
// the 16 query rows loaded by lane j and broadcast (2 q loads per d4 step instead of 16). Both
// define `q16`, the 16 query rows at one vec4 position along d.

override D4: bool = false; // d % 4 == 0
override V4: bool = false; // dv % 4 == 0
// Split keys (keys or values beyond one binding window): SPLIT_NONE all keys at once;
// SPLIT_FIRST the first key piece, which also stores each row's maximum and sum in `stats`;
// SPLIT_LATER a later piece, merged with
// the earlier ones (out holds their normalized result, stats their maxima and sums) through
// the log-sum-exp rescaling. `stats` holds two slots per (row, head), (m, l, m', l'): a piece
// reads one and writes the other (p.slot), so no workgroup reads what another rewrites.
override SPLIT: u32 = SPLIT_NONE;

const BQ: u32 = 16u;
const BKV: u32 = 64u;
const DVC: u32 = 128u;

struct Params {
    nq: u32,
    nk: u32,
    h: u32,
    d: u32,
    dv: u32,
    scale: f32,
    // SPLIT: the stats slot this piece writes (the other one is read).
    slot: u32,
    _p1: u32,
}

@group(0) @binding(0) var<storage, read> q: array<vec4<u32>>; // f32 or packed f16 (attention_load.wgsl)
@group(0) @binding(1) var<storage, read> k: array<vec4<u32>>; // f32 or packed f16 (attention_load.wgsl)
@group(0) @binding(2) var<storage, read> v: array<vec4<u32>>; // f32 or packed f16 (attention_load.wgsl)
@group(0) @binding(3) var<storage, read_write> out: array<u32>; // f32 bits or packed f16 (attention_load.wgsl)
@group(0) @binding(4) var<uniform> p: Params;
@group(0) @binding(5) var<storage, read_write> stats: array<vec4<f32>>;

// Scores, then probabilities, of one key tile: St[(key * BQ + row) / 4][row % 4].
var<workgroup> St: array<vec4<f32>, 256>; // BKV * BQ / 4
// Per-invocation partial row maxima of the tile (then, at the end, partial row sums):
// Pm[(g * BQ + row) / 4][row % 4] for the 8 key groups g.
var<workgroup> Pm: array<vec4<f32>, 32>; // 8 * BQ / 4

// The 16 query rows of a workgroup at one vec4 position along d: q16(rows, qm0, qm1, dd) in the
// entry files reads them at the row offsets `rows`, or (subgroups) has each lane read its rows
// qm0 and qm1 and broadcast them.
struct Q16 {
    r0: vec4<f32>,
    r1: vec4<f32>,
    r2: vec4<f32>,
    r3: vec4<f32>,
    r4: vec4<f32>,
    r5: vec4<f32>,
    r6: vec4<f32>,
    r7: vec4<f32>,
    r8: vec4<f32>,
    r9: vec4<f32>,
    r10: vec4<f32>,
    r11: vec4<f32>,
    r12: vec4<f32>,
    r13: vec4<f32>,
    r14: vec4<f32>,
    r15: vec4<f32>,
}

// Element offsets of the 16 query rows (clamped to the last row).
struct QRows {
    r0: u32,
    r1: u32,
    r2: u32,
    r3: u32,
    r4: u32,
    r5: u32,
    r6: u32,
    r7: u32,
    r8: u32,
    r9: u32,
    r10: u32,
    r11: u32,
    r12: u32,
    r13: u32,
    r14: u32,
    r15: u32,
}

fn qs(i: u32) -> f32 {
    return q1(i);
}

fn ks(i: u32) -> f32 {
    return k1(i);
}

fn vs(i: u32) -> f32 {
    return v1(i);
}

// acc[j] += dot(av, bj) for four columns, as FMA chains over the four components.
fn dot4(acc: vec4<f32>, av: vec4<f32>, b0: vec4<f32>, b1: vec4<f32>, b2: vec4<f32>, b3: vec4<f32>) -> vec4<f32> {
    var r = fma(vec4<f32>(av.x), vec4<f32>(b0.x, b1.x, b2.x, b3.x), acc);
    r = fma(vec4<f32>(av.y), vec4<f32>(b0.y, b1.y, b2.y, b3.y), r);
    r = fma(vec4<f32>(av.z), vec4<f32>(b0.z, b1.z, b2.z, b3.z), r);
    return fma(vec4<f32>(av.w), vec4<f32>(b0.w, b1.w, b2.w, b3.w), r);
}

// Four output columns c .. c + 3 of key row `kr` (element offset of v), clamped into range.
fn load_v4(kr: u32, c: u32) -> vec4<f32> {
    let dv = p.dv;
    if (V4) {
        return v4((kr + min(c, dv - 4u)) >> 2u);
    }
    return vec4<f32>(vs(kr + min(c, dv - 1u)), vs(kr + min(c + 1u, dv - 1u)), vs(kr + min(c + 2u, dv - 1u)), vs(kr + min(c + 3u, dv - 1u)));
}

fn store(gq: u32, rowbase: u32, c: u32, o: vec4<f32>, inv: f32, fp: f32) {
    if (gq >= p.nq) {
        return;
    }
    store_out4(rowbase, c, p.dv, o, inv, fp);
}

// SPLIT: factors of this piece's output (fo) and of the earlier pieces' (fp) for rows
// r .. r + 3 of head hi, given this piece's row maxima m and sums t; `write` stores the merged
// maxima and sums.
struct Merge {
    fo: vec4<f32>,
    fp: vec4<f32>,
}

fn merge_rows(r: u32, hi: u32, m: vec4<f32>, t: vec4<f32>, write: bool) -> Merge {
    var fo = 1.0 / t;
    var fp = vec4<f32>(0.0);
    var mm = m;
    var ll = t;
    let ws = p.slot;
    if (SPLIT == SPLIT_LATER) {
        var pm = vec4<f32>(0.0);
        var pl = vec4<f32>(0.0);
        for (var j = 0u; j < 4u; j++) {
            let s = stats[min(r + j, p.nq - 1u) * p.h + hi];
            pm[j] = select(s.z, s.x, ws == 1u);
            pl[j] = select(s.w, s.y, ws == 1u);
        }
        mm = max(pm, m);
        let a = exp(pm - mm) * pl;
        let b = exp(m - mm);
        ll = a + b * t;
        fo = b / ll;
        fp = a / ll;
    }
    if (write) {
        for (var j = 0u; j < 4u; j++) {
            if (r + j < p.nq) {
                let i = (r + j) * p.h + hi;
                var s = stats[i];
                if (ws == 0u) {
                    s.x = mm[j];
                    s.y = ll[j];
                } else {
                    s.z = mm[j];
                    s.w = ll[j];
                }
                stats[i] = s;
            }
        }
    }
    return Merge(fo, fp);
}

// Invocation tid of workgroup wid; `lane` is passed on to q16.
fn attention_main(tid: u32, wid: vec3<u32>, lane: u32) {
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
    // rows r0 .. r0 + 15; score keys kq0 .. kq0 + 7 of the tile; output columns cc .. cc + 15
    let r0 = (tid / 8u) * 16u;
    let kq0 = (tid % 8u) * 8u;
    let cc = c0 + (tid % 8u) * 16u;
    let qr0 = ((bi * nq + min(q0 + r0 + 0u, nq - 1u)) * H + hi) * d;
    let qr1 = ((bi * nq + min(q0 + r0 + 1u, nq - 1u)) * H + hi) * d;
    let qr2 = ((bi * nq + min(q0 + r0 + 2u, nq - 1u)) * H + hi) * d;
    let qr3 = ((bi * nq + min(q0 + r0 + 3u, nq - 1u)) * H + hi) * d;
    let qr4 = ((bi * nq + min(q0 + r0 + 4u, nq - 1u)) * H + hi) * d;
    let qr5 = ((bi * nq + min(q0 + r0 + 5u, nq - 1u)) * H + hi) * d;
    let qr6 = ((bi * nq + min(q0 + r0 + 6u, nq - 1u)) * H + hi) * d;
    let qr7 = ((bi * nq + min(q0 + r0 + 7u, nq - 1u)) * H + hi) * d;
    let qr8 = ((bi * nq + min(q0 + r0 + 8u, nq - 1u)) * H + hi) * d;
    let qr9 = ((bi * nq + min(q0 + r0 + 9u, nq - 1u)) * H + hi) * d;
    let qr10 = ((bi * nq + min(q0 + r0 + 10u, nq - 1u)) * H + hi) * d;
    let qr11 = ((bi * nq + min(q0 + r0 + 11u, nq - 1u)) * H + hi) * d;
    let qr12 = ((bi * nq + min(q0 + r0 + 12u, nq - 1u)) * H + hi) * d;
    let qr13 = ((bi * nq + min(q0 + r0 + 13u, nq - 1u)) * H + hi) * d;
    let qr14 = ((bi * nq + min(q0 + r0 + 14u, nq - 1u)) * H + hi) * d;
    let qr15 = ((bi * nq + min(q0 + r0 + 15u, nq - 1u)) * H + hi) * d;
    let qrs = QRows(qr0, qr1, qr2, qr3, qr4, qr5, qr6, qr7, qr8, qr9, qr10, qr11, qr12, qr13, qr14, qr15);
    // The rows a subgroup lane loads for the others (attention_subgroup.wgsl).
    let qm0 = ((bi * nq + min(q0 + (lane & 7u), nq - 1u)) * H + hi) * d;
    let qm1 = ((bi * nq + min(q0 + (lane & 7u) + 8u, nq - 1u)) * H + hi) * d;
    var o0a = vec4<f32>(0.0);
    var o0b = vec4<f32>(0.0);
    var o0c = vec4<f32>(0.0);
    var o0d = vec4<f32>(0.0);
    var o1a = vec4<f32>(0.0);
    var o1b = vec4<f32>(0.0);
    var o1c = vec4<f32>(0.0);
    var o1d = vec4<f32>(0.0);
    var o2a = vec4<f32>(0.0);
    var o2b = vec4<f32>(0.0);
    var o2c = vec4<f32>(0.0);
    var o2d = vec4<f32>(0.0);
    var o3a = vec4<f32>(0.0);
    var o3b = vec4<f32>(0.0);
    var o3c = vec4<f32>(0.0);
    var o3d = vec4<f32>(0.0);
    var o4a = vec4<f32>(0.0);
    var o4b = vec4<f32>(0.0);
    var o4c = vec4<f32>(0.0);
    var o4d = vec4<f32>(0.0);
    var o5a = vec4<f32>(0.0);
    var o5b = vec4<f32>(0.0);
    var o5c = vec4<f32>(0.0);
    var o5d = vec4<f32>(0.0);
    var o6a = vec4<f32>(0.0);
    var o6b = vec4<f32>(0.0);
    var o6c = vec4<f32>(0.0);
    var o6d = vec4<f32>(0.0);
    var o7a = vec4<f32>(0.0);
    var o7b = vec4<f32>(0.0);
    var o7c = vec4<f32>(0.0);
    var o7d = vec4<f32>(0.0);
    var o8a = vec4<f32>(0.0);
    var o8b = vec4<f32>(0.0);
    var o8c = vec4<f32>(0.0);
    var o8d = vec4<f32>(0.0);
    var o9a = vec4<f32>(0.0);
    var o9b = vec4<f32>(0.0);
    var o9c = vec4<f32>(0.0);
    var o9d = vec4<f32>(0.0);
    var o10a = vec4<f32>(0.0);
    var o10b = vec4<f32>(0.0);
    var o10c = vec4<f32>(0.0);
    var o10d = vec4<f32>(0.0);
    var o11a = vec4<f32>(0.0);
    var o11b = vec4<f32>(0.0);
    var o11c = vec4<f32>(0.0);
    var o11d = vec4<f32>(0.0);
    var o12a = vec4<f32>(0.0);
    var o12b = vec4<f32>(0.0);
    var o12c = vec4<f32>(0.0);
    var o12d = vec4<f32>(0.0);
    var o13a = vec4<f32>(0.0);
    var o13b = vec4<f32>(0.0);
    var o13c = vec4<f32>(0.0);
    var o13d = vec4<f32>(0.0);
    var o14a = vec4<f32>(0.0);
    var o14b = vec4<f32>(0.0);
    var o14c = vec4<f32>(0.0);
    var o14d = vec4<f32>(0.0);
    var o15a = vec4<f32>(0.0);
    var o15b = vec4<f32>(0.0);
    var o15c = vec4<f32>(0.0);
    var o15d = vec4<f32>(0.0);
    let pm0 = ((tid % 8u) * BQ + r0) >> 2u;
    var m0 = vec4<f32>(-1.0e30);
    var l0 = vec4<f32>(0.0);
    var m1 = vec4<f32>(-1.0e30);
    var l1 = vec4<f32>(0.0);
    var m2 = vec4<f32>(-1.0e30);
    var l2 = vec4<f32>(0.0);
    var m3 = vec4<f32>(-1.0e30);
    var l3 = vec4<f32>(0.0);
    for (var j0 = 0u; j0 < nk; j0 += BKV) {
        let kr0 = ((bi * nk + min(j0 + kq0 + 0u, nk - 1u)) * H + hi) * d;
        let kr1 = ((bi * nk + min(j0 + kq0 + 1u, nk - 1u)) * H + hi) * d;
        let kr2 = ((bi * nk + min(j0 + kq0 + 2u, nk - 1u)) * H + hi) * d;
        let kr3 = ((bi * nk + min(j0 + kq0 + 3u, nk - 1u)) * H + hi) * d;
        let kr4 = ((bi * nk + min(j0 + kq0 + 4u, nk - 1u)) * H + hi) * d;
        let kr5 = ((bi * nk + min(j0 + kq0 + 5u, nk - 1u)) * H + hi) * d;
        let kr6 = ((bi * nk + min(j0 + kq0 + 6u, nk - 1u)) * H + hi) * d;
        let kr7 = ((bi * nk + min(j0 + kq0 + 7u, nk - 1u)) * H + hi) * d;
        var s0a = vec4<f32>(0.0);
        var s0b = vec4<f32>(0.0);
        var s1a = vec4<f32>(0.0);
        var s1b = vec4<f32>(0.0);
        var s2a = vec4<f32>(0.0);
        var s2b = vec4<f32>(0.0);
        var s3a = vec4<f32>(0.0);
        var s3b = vec4<f32>(0.0);
        var s4a = vec4<f32>(0.0);
        var s4b = vec4<f32>(0.0);
        var s5a = vec4<f32>(0.0);
        var s5b = vec4<f32>(0.0);
        var s6a = vec4<f32>(0.0);
        var s6b = vec4<f32>(0.0);
        var s7a = vec4<f32>(0.0);
        var s7b = vec4<f32>(0.0);
        var s8a = vec4<f32>(0.0);
        var s8b = vec4<f32>(0.0);
        var s9a = vec4<f32>(0.0);
        var s9b = vec4<f32>(0.0);
        var s10a = vec4<f32>(0.0);
        var s10b = vec4<f32>(0.0);
        var s11a = vec4<f32>(0.0);
        var s11b = vec4<f32>(0.0);
        var s12a = vec4<f32>(0.0);
        var s12b = vec4<f32>(0.0);
        var s13a = vec4<f32>(0.0);
        var s13b = vec4<f32>(0.0);
        var s14a = vec4<f32>(0.0);
        var s14b = vec4<f32>(0.0);
        var s15a = vec4<f32>(0.0);
        var s15b = vec4<f32>(0.0);
        if (D4) {
            for (var dd = 0u; dd < d; dd += 4u) {
                let kb0 = k4((kr0 + dd) >> 2u);
                let kb1 = k4((kr1 + dd) >> 2u);
                let kb2 = k4((kr2 + dd) >> 2u);
                let kb3 = k4((kr3 + dd) >> 2u);
                let kb4 = k4((kr4 + dd) >> 2u);
                let kb5 = k4((kr5 + dd) >> 2u);
                let kb6 = k4((kr6 + dd) >> 2u);
                let kb7 = k4((kr7 + dd) >> 2u);
                let qq = q16(qrs, qm0, qm1, dd);
                let qa0 = qq.r0;
                s0a = dot4(s0a, qa0, kb0, kb1, kb2, kb3);
                s0b = dot4(s0b, qa0, kb4, kb5, kb6, kb7);
                let qa1 = qq.r1;
                s1a = dot4(s1a, qa1, kb0, kb1, kb2, kb3);
                s1b = dot4(s1b, qa1, kb4, kb5, kb6, kb7);
                let qa2 = qq.r2;
                s2a = dot4(s2a, qa2, kb0, kb1, kb2, kb3);
                s2b = dot4(s2b, qa2, kb4, kb5, kb6, kb7);
                let qa3 = qq.r3;
                s3a = dot4(s3a, qa3, kb0, kb1, kb2, kb3);
                s3b = dot4(s3b, qa3, kb4, kb5, kb6, kb7);
                let qa4 = qq.r4;
                s4a = dot4(s4a, qa4, kb0, kb1, kb2, kb3);
                s4b = dot4(s4b, qa4, kb4, kb5, kb6, kb7);
                let qa5 = qq.r5;
                s5a = dot4(s5a, qa5, kb0, kb1, kb2, kb3);
                s5b = dot4(s5b, qa5, kb4, kb5, kb6, kb7);
                let qa6 = qq.r6;
                s6a = dot4(s6a, qa6, kb0, kb1, kb2, kb3);
                s6b = dot4(s6b, qa6, kb4, kb5, kb6, kb7);
                let qa7 = qq.r7;
                s7a = dot4(s7a, qa7, kb0, kb1, kb2, kb3);
                s7b = dot4(s7b, qa7, kb4, kb5, kb6, kb7);
                let qa8 = qq.r8;
                s8a = dot4(s8a, qa8, kb0, kb1, kb2, kb3);
                s8b = dot4(s8b, qa8, kb4, kb5, kb6, kb7);
                let qa9 = qq.r9;
                s9a = dot4(s9a, qa9, kb0, kb1, kb2, kb3);
                s9b = dot4(s9b, qa9, kb4, kb5, kb6, kb7);
                let qa10 = qq.r10;
                s10a = dot4(s10a, qa10, kb0, kb1, kb2, kb3);
                s10b = dot4(s10b, qa10, kb4, kb5, kb6, kb7);
                let qa11 = qq.r11;
                s11a = dot4(s11a, qa11, kb0, kb1, kb2, kb3);
                s11b = dot4(s11b, qa11, kb4, kb5, kb6, kb7);
                let qa12 = qq.r12;
                s12a = dot4(s12a, qa12, kb0, kb1, kb2, kb3);
                s12b = dot4(s12b, qa12, kb4, kb5, kb6, kb7);
                let qa13 = qq.r13;
                s13a = dot4(s13a, qa13, kb0, kb1, kb2, kb3);
                s13b = dot4(s13b, qa13, kb4, kb5, kb6, kb7);
                let qa14 = qq.r14;
                s14a = dot4(s14a, qa14, kb0, kb1, kb2, kb3);
                s14b = dot4(s14b, qa14, kb4, kb5, kb6, kb7);
                let qa15 = qq.r15;
                s15a = dot4(s15a, qa15, kb0, kb1, kb2, kb3);
                s15b = dot4(s15b, qa15, kb4, kb5, kb6, kb7);
            }
        } else {
            for (var dd = 0u; dd < d; dd++) {
                let kba = vec4<f32>(ks(kr0 + dd), ks(kr1 + dd), ks(kr2 + dd), ks(kr3 + dd));
                let kbb = vec4<f32>(ks(kr4 + dd), ks(kr5 + dd), ks(kr6 + dd), ks(kr7 + dd));
                let qa0 = vec4<f32>(qs(qr0 + dd));
                s0a = fma(qa0, kba, s0a);
                s0b = fma(qa0, kbb, s0b);
                let qa1 = vec4<f32>(qs(qr1 + dd));
                s1a = fma(qa1, kba, s1a);
                s1b = fma(qa1, kbb, s1b);
                let qa2 = vec4<f32>(qs(qr2 + dd));
                s2a = fma(qa2, kba, s2a);
                s2b = fma(qa2, kbb, s2b);
                let qa3 = vec4<f32>(qs(qr3 + dd));
                s3a = fma(qa3, kba, s3a);
                s3b = fma(qa3, kbb, s3b);
                let qa4 = vec4<f32>(qs(qr4 + dd));
                s4a = fma(qa4, kba, s4a);
                s4b = fma(qa4, kbb, s4b);
                let qa5 = vec4<f32>(qs(qr5 + dd));
                s5a = fma(qa5, kba, s5a);
                s5b = fma(qa5, kbb, s5b);
                let qa6 = vec4<f32>(qs(qr6 + dd));
                s6a = fma(qa6, kba, s6a);
                s6b = fma(qa6, kbb, s6b);
                let qa7 = vec4<f32>(qs(qr7 + dd));
                s7a = fma(qa7, kba, s7a);
                s7b = fma(qa7, kbb, s7b);
                let qa8 = vec4<f32>(qs(qr8 + dd));
                s8a = fma(qa8, kba, s8a);
                s8b = fma(qa8, kbb, s8b);
                let qa9 = vec4<f32>(qs(qr9 + dd));
                s9a = fma(qa9, kba, s9a);
                s9b = fma(qa9, kbb, s9b);
                let qa10 = vec4<f32>(qs(qr10 + dd));
                s10a = fma(qa10, kba, s10a);
                s10b = fma(qa10, kbb, s10b);
                let qa11 = vec4<f32>(qs(qr11 + dd));
                s11a = fma(qa11, kba, s11a);
                s11b = fma(qa11, kbb, s11b);
                let qa12 = vec4<f32>(qs(qr12 + dd));
                s12a = fma(qa12, kba, s12a);
                s12b = fma(qa12, kbb, s12b);
                let qa13 = vec4<f32>(qs(qr13 + dd));
                s13a = fma(qa13, kba, s13a);
                s13b = fma(qa13, kbb, s13b);
                let qa14 = vec4<f32>(qs(qr14 + dd));
                s14a = fma(qa14, kba, s14a);
                s14b = fma(qa14, kbb, s14b);
                let qa15 = vec4<f32>(qs(qr15 + dd));
                s15a = fma(qa15, kba, s15a);
                s15b = fma(qa15, kbb, s15b);
            }
        }
        let nvalid = min(BKV, nk - j0);
        let kva = vec4<u32>(kq0) + vec4<u32>(0u, 1u, 2u, 3u) < vec4<u32>(nvalid);
        let kvb = vec4<u32>(kq0) + vec4<u32>(4u, 5u, 6u, 7u) < vec4<u32>(nvalid);
        s0a = select(vec4<f32>(-1.0e30), s0a * p.scale, kva);
        s0b = select(vec4<f32>(-1.0e30), s0b * p.scale, kvb);
        s1a = select(vec4<f32>(-1.0e30), s1a * p.scale, kva);
        s1b = select(vec4<f32>(-1.0e30), s1b * p.scale, kvb);
        s2a = select(vec4<f32>(-1.0e30), s2a * p.scale, kva);
        s2b = select(vec4<f32>(-1.0e30), s2b * p.scale, kvb);
        s3a = select(vec4<f32>(-1.0e30), s3a * p.scale, kva);
        s3b = select(vec4<f32>(-1.0e30), s3b * p.scale, kvb);
        s4a = select(vec4<f32>(-1.0e30), s4a * p.scale, kva);
        s4b = select(vec4<f32>(-1.0e30), s4b * p.scale, kvb);
        s5a = select(vec4<f32>(-1.0e30), s5a * p.scale, kva);
        s5b = select(vec4<f32>(-1.0e30), s5b * p.scale, kvb);
        s6a = select(vec4<f32>(-1.0e30), s6a * p.scale, kva);
        s6b = select(vec4<f32>(-1.0e30), s6b * p.scale, kvb);
        s7a = select(vec4<f32>(-1.0e30), s7a * p.scale, kva);
        s7b = select(vec4<f32>(-1.0e30), s7b * p.scale, kvb);
        s8a = select(vec4<f32>(-1.0e30), s8a * p.scale, kva);
        s8b = select(vec4<f32>(-1.0e30), s8b * p.scale, kvb);
        s9a = select(vec4<f32>(-1.0e30), s9a * p.scale, kva);
        s9b = select(vec4<f32>(-1.0e30), s9b * p.scale, kvb);
        s10a = select(vec4<f32>(-1.0e30), s10a * p.scale, kva);
        s10b = select(vec4<f32>(-1.0e30), s10b * p.scale, kvb);
        s11a = select(vec4<f32>(-1.0e30), s11a * p.scale, kva);
        s11b = select(vec4<f32>(-1.0e30), s11b * p.scale, kvb);
        s12a = select(vec4<f32>(-1.0e30), s12a * p.scale, kva);
        s12b = select(vec4<f32>(-1.0e30), s12b * p.scale, kvb);
        s13a = select(vec4<f32>(-1.0e30), s13a * p.scale, kva);
        s13b = select(vec4<f32>(-1.0e30), s13b * p.scale, kvb);
        s14a = select(vec4<f32>(-1.0e30), s14a * p.scale, kva);
        s14b = select(vec4<f32>(-1.0e30), s14b * p.scale, kvb);
        s15a = select(vec4<f32>(-1.0e30), s15a * p.scale, kva);
        s15b = select(vec4<f32>(-1.0e30), s15b * p.scale, kvb);
        Pm[pm0 + 0u] = vec4<f32>(max(max(max(s0a.x, s0a.y), max(s0a.z, s0a.w)), max(max(s0b.x, s0b.y), max(s0b.z, s0b.w))), max(max(max(s1a.x, s1a.y), max(s1a.z, s1a.w)), max(max(s1b.x, s1b.y), max(s1b.z, s1b.w))), max(max(max(s2a.x, s2a.y), max(s2a.z, s2a.w)), max(max(s2b.x, s2b.y), max(s2b.z, s2b.w))), max(max(max(s3a.x, s3a.y), max(s3a.z, s3a.w)), max(max(s3b.x, s3b.y), max(s3b.z, s3b.w))));
        Pm[pm0 + 1u] = vec4<f32>(max(max(max(s4a.x, s4a.y), max(s4a.z, s4a.w)), max(max(s4b.x, s4b.y), max(s4b.z, s4b.w))), max(max(max(s5a.x, s5a.y), max(s5a.z, s5a.w)), max(max(s5b.x, s5b.y), max(s5b.z, s5b.w))), max(max(max(s6a.x, s6a.y), max(s6a.z, s6a.w)), max(max(s6b.x, s6b.y), max(s6b.z, s6b.w))), max(max(max(s7a.x, s7a.y), max(s7a.z, s7a.w)), max(max(s7b.x, s7b.y), max(s7b.z, s7b.w))));
        Pm[pm0 + 2u] = vec4<f32>(max(max(max(s8a.x, s8a.y), max(s8a.z, s8a.w)), max(max(s8b.x, s8b.y), max(s8b.z, s8b.w))), max(max(max(s9a.x, s9a.y), max(s9a.z, s9a.w)), max(max(s9b.x, s9b.y), max(s9b.z, s9b.w))), max(max(max(s10a.x, s10a.y), max(s10a.z, s10a.w)), max(max(s10b.x, s10b.y), max(s10b.z, s10b.w))), max(max(max(s11a.x, s11a.y), max(s11a.z, s11a.w)), max(max(s11b.x, s11b.y), max(s11b.z, s11b.w))));
        Pm[pm0 + 3u] = vec4<f32>(max(max(max(s12a.x, s12a.y), max(s12a.z, s12a.w)), max(max(s12b.x, s12b.y), max(s12b.z, s12b.w))), max(max(max(s13a.x, s13a.y), max(s13a.z, s13a.w)), max(max(s13b.x, s13b.y), max(s13b.z, s13b.w))), max(max(max(s14a.x, s14a.y), max(s14a.z, s14a.w)), max(max(s14b.x, s14b.y), max(s14b.z, s14b.w))), max(max(max(s15a.x, s15a.y), max(s15a.z, s15a.w)), max(max(s15b.x, s15b.y), max(s15b.z, s15b.w))));
        workgroupBarrier();
        var n0 = m0;
        var n1 = m1;
        var n2 = m2;
        var n3 = m3;
        for (var g = 0u; g < 8u; g++) {
            n0 = max(n0, Pm[((g * BQ + r0) >> 2u) + 0u]);
            n1 = max(n1, Pm[((g * BQ + r0) >> 2u) + 1u]);
            n2 = max(n2, Pm[((g * BQ + r0) >> 2u) + 2u]);
            n3 = max(n3, Pm[((g * BQ + r0) >> 2u) + 3u]);
        }
        let al0 = exp(m0 - n0);
        m0 = n0;
        let al1 = exp(m1 - n1);
        m1 = n1;
        let al2 = exp(m2 - n2);
        m2 = n2;
        let al3 = exp(m3 - n3);
        m3 = n3;
        s0a = exp(s0a - vec4<f32>(n0.x));
        s0b = exp(s0b - vec4<f32>(n0.x));
        s1a = exp(s1a - vec4<f32>(n0.y));
        s1b = exp(s1b - vec4<f32>(n0.y));
        s2a = exp(s2a - vec4<f32>(n0.z));
        s2b = exp(s2b - vec4<f32>(n0.z));
        s3a = exp(s3a - vec4<f32>(n0.w));
        s3b = exp(s3b - vec4<f32>(n0.w));
        s4a = exp(s4a - vec4<f32>(n1.x));
        s4b = exp(s4b - vec4<f32>(n1.x));
        s5a = exp(s5a - vec4<f32>(n1.y));
        s5b = exp(s5b - vec4<f32>(n1.y));
        s6a = exp(s6a - vec4<f32>(n1.z));
        s6b = exp(s6b - vec4<f32>(n1.z));
        s7a = exp(s7a - vec4<f32>(n1.w));
        s7b = exp(s7b - vec4<f32>(n1.w));
        s8a = exp(s8a - vec4<f32>(n2.x));
        s8b = exp(s8b - vec4<f32>(n2.x));
        s9a = exp(s9a - vec4<f32>(n2.y));
        s9b = exp(s9b - vec4<f32>(n2.y));
        s10a = exp(s10a - vec4<f32>(n2.z));
        s10b = exp(s10b - vec4<f32>(n2.z));
        s11a = exp(s11a - vec4<f32>(n2.w));
        s11b = exp(s11b - vec4<f32>(n2.w));
        s12a = exp(s12a - vec4<f32>(n3.x));
        s12b = exp(s12b - vec4<f32>(n3.x));
        s13a = exp(s13a - vec4<f32>(n3.y));
        s13b = exp(s13b - vec4<f32>(n3.y));
        s14a = exp(s14a - vec4<f32>(n3.z));
        s14b = exp(s14b - vec4<f32>(n3.z));
        s15a = exp(s15a - vec4<f32>(n3.w));
        s15b = exp(s15b - vec4<f32>(n3.w));
        l0 = fma(l0, al0, vec4<f32>(dot(s0a + s0b, vec4<f32>(1.0)), dot(s1a + s1b, vec4<f32>(1.0)), dot(s2a + s2b, vec4<f32>(1.0)), dot(s3a + s3b, vec4<f32>(1.0))));
        l1 = fma(l1, al1, vec4<f32>(dot(s4a + s4b, vec4<f32>(1.0)), dot(s5a + s5b, vec4<f32>(1.0)), dot(s6a + s6b, vec4<f32>(1.0)), dot(s7a + s7b, vec4<f32>(1.0))));
        l2 = fma(l2, al2, vec4<f32>(dot(s8a + s8b, vec4<f32>(1.0)), dot(s9a + s9b, vec4<f32>(1.0)), dot(s10a + s10b, vec4<f32>(1.0)), dot(s11a + s11b, vec4<f32>(1.0))));
        l3 = fma(l3, al3, vec4<f32>(dot(s12a + s12b, vec4<f32>(1.0)), dot(s13a + s13b, vec4<f32>(1.0)), dot(s14a + s14b, vec4<f32>(1.0)), dot(s15a + s15b, vec4<f32>(1.0))));
        St[((kq0 + 0u) * BQ + r0 + 0u) >> 2u] = vec4<f32>(s0a.x, s1a.x, s2a.x, s3a.x);
        St[((kq0 + 0u) * BQ + r0 + 4u) >> 2u] = vec4<f32>(s4a.x, s5a.x, s6a.x, s7a.x);
        St[((kq0 + 0u) * BQ + r0 + 8u) >> 2u] = vec4<f32>(s8a.x, s9a.x, s10a.x, s11a.x);
        St[((kq0 + 0u) * BQ + r0 + 12u) >> 2u] = vec4<f32>(s12a.x, s13a.x, s14a.x, s15a.x);
        St[((kq0 + 1u) * BQ + r0 + 0u) >> 2u] = vec4<f32>(s0a.y, s1a.y, s2a.y, s3a.y);
        St[((kq0 + 1u) * BQ + r0 + 4u) >> 2u] = vec4<f32>(s4a.y, s5a.y, s6a.y, s7a.y);
        St[((kq0 + 1u) * BQ + r0 + 8u) >> 2u] = vec4<f32>(s8a.y, s9a.y, s10a.y, s11a.y);
        St[((kq0 + 1u) * BQ + r0 + 12u) >> 2u] = vec4<f32>(s12a.y, s13a.y, s14a.y, s15a.y);
        St[((kq0 + 2u) * BQ + r0 + 0u) >> 2u] = vec4<f32>(s0a.z, s1a.z, s2a.z, s3a.z);
        St[((kq0 + 2u) * BQ + r0 + 4u) >> 2u] = vec4<f32>(s4a.z, s5a.z, s6a.z, s7a.z);
        St[((kq0 + 2u) * BQ + r0 + 8u) >> 2u] = vec4<f32>(s8a.z, s9a.z, s10a.z, s11a.z);
        St[((kq0 + 2u) * BQ + r0 + 12u) >> 2u] = vec4<f32>(s12a.z, s13a.z, s14a.z, s15a.z);
        St[((kq0 + 3u) * BQ + r0 + 0u) >> 2u] = vec4<f32>(s0a.w, s1a.w, s2a.w, s3a.w);
        St[((kq0 + 3u) * BQ + r0 + 4u) >> 2u] = vec4<f32>(s4a.w, s5a.w, s6a.w, s7a.w);
        St[((kq0 + 3u) * BQ + r0 + 8u) >> 2u] = vec4<f32>(s8a.w, s9a.w, s10a.w, s11a.w);
        St[((kq0 + 3u) * BQ + r0 + 12u) >> 2u] = vec4<f32>(s12a.w, s13a.w, s14a.w, s15a.w);
        St[((kq0 + 4u) * BQ + r0 + 0u) >> 2u] = vec4<f32>(s0b.x, s1b.x, s2b.x, s3b.x);
        St[((kq0 + 4u) * BQ + r0 + 4u) >> 2u] = vec4<f32>(s4b.x, s5b.x, s6b.x, s7b.x);
        St[((kq0 + 4u) * BQ + r0 + 8u) >> 2u] = vec4<f32>(s8b.x, s9b.x, s10b.x, s11b.x);
        St[((kq0 + 4u) * BQ + r0 + 12u) >> 2u] = vec4<f32>(s12b.x, s13b.x, s14b.x, s15b.x);
        St[((kq0 + 5u) * BQ + r0 + 0u) >> 2u] = vec4<f32>(s0b.y, s1b.y, s2b.y, s3b.y);
        St[((kq0 + 5u) * BQ + r0 + 4u) >> 2u] = vec4<f32>(s4b.y, s5b.y, s6b.y, s7b.y);
        St[((kq0 + 5u) * BQ + r0 + 8u) >> 2u] = vec4<f32>(s8b.y, s9b.y, s10b.y, s11b.y);
        St[((kq0 + 5u) * BQ + r0 + 12u) >> 2u] = vec4<f32>(s12b.y, s13b.y, s14b.y, s15b.y);
        St[((kq0 + 6u) * BQ + r0 + 0u) >> 2u] = vec4<f32>(s0b.z, s1b.z, s2b.z, s3b.z);
        St[((kq0 + 6u) * BQ + r0 + 4u) >> 2u] = vec4<f32>(s4b.z, s5b.z, s6b.z, s7b.z);
        St[((kq0 + 6u) * BQ + r0 + 8u) >> 2u] = vec4<f32>(s8b.z, s9b.z, s10b.z, s11b.z);
        St[((kq0 + 6u) * BQ + r0 + 12u) >> 2u] = vec4<f32>(s12b.z, s13b.z, s14b.z, s15b.z);
        St[((kq0 + 7u) * BQ + r0 + 0u) >> 2u] = vec4<f32>(s0b.w, s1b.w, s2b.w, s3b.w);
        St[((kq0 + 7u) * BQ + r0 + 4u) >> 2u] = vec4<f32>(s4b.w, s5b.w, s6b.w, s7b.w);
        St[((kq0 + 7u) * BQ + r0 + 8u) >> 2u] = vec4<f32>(s8b.w, s9b.w, s10b.w, s11b.w);
        St[((kq0 + 7u) * BQ + r0 + 12u) >> 2u] = vec4<f32>(s12b.w, s13b.w, s14b.w, s15b.w);
        o0a *= al0.x;
        o0b *= al0.x;
        o0c *= al0.x;
        o0d *= al0.x;
        o1a *= al0.y;
        o1b *= al0.y;
        o1c *= al0.y;
        o1d *= al0.y;
        o2a *= al0.z;
        o2b *= al0.z;
        o2c *= al0.z;
        o2d *= al0.z;
        o3a *= al0.w;
        o3b *= al0.w;
        o3c *= al0.w;
        o3d *= al0.w;
        o4a *= al1.x;
        o4b *= al1.x;
        o4c *= al1.x;
        o4d *= al1.x;
        o5a *= al1.y;
        o5b *= al1.y;
        o5c *= al1.y;
        o5d *= al1.y;
        o6a *= al1.z;
        o6b *= al1.z;
        o6c *= al1.z;
        o6d *= al1.z;
        o7a *= al1.w;
        o7b *= al1.w;
        o7c *= al1.w;
        o7d *= al1.w;
        o8a *= al2.x;
        o8b *= al2.x;
        o8c *= al2.x;
        o8d *= al2.x;
        o9a *= al2.y;
        o9b *= al2.y;
        o9c *= al2.y;
        o9d *= al2.y;
        o10a *= al2.z;
        o10b *= al2.z;
        o10c *= al2.z;
        o10d *= al2.z;
        o11a *= al2.w;
        o11b *= al2.w;
        o11c *= al2.w;
        o11d *= al2.w;
        o12a *= al3.x;
        o12b *= al3.x;
        o12c *= al3.x;
        o12d *= al3.x;
        o13a *= al3.y;
        o13b *= al3.y;
        o13c *= al3.y;
        o13d *= al3.y;
        o14a *= al3.z;
        o14b *= al3.z;
        o14c *= al3.z;
        o14d *= al3.z;
        o15a *= al3.w;
        o15b *= al3.w;
        o15c *= al3.w;
        o15d *= al3.w;
        workgroupBarrier();
        for (var jj = 0u; jj < nvalid; jj++) {
            let pp0 = St[((jj * BQ + r0) >> 2u) + 0u];
            let pp1 = St[((jj * BQ + r0) >> 2u) + 1u];
            let pp2 = St[((jj * BQ + r0) >> 2u) + 2u];
            let pp3 = St[((jj * BQ + r0) >> 2u) + 3u];
            let vr = ((bi * nk + j0 + jj) * H + hi) * dv;
            let va = load_v4(vr, cc + 0u);
            let vb = load_v4(vr, cc + 4u);
            let vc = load_v4(vr, cc + 8u);
            let vd = load_v4(vr, cc + 12u);
            let p0 = vec4<f32>(pp0.x);
            o0a = fma(p0, va, o0a);
            o0b = fma(p0, vb, o0b);
            o0c = fma(p0, vc, o0c);
            o0d = fma(p0, vd, o0d);
            let p1 = vec4<f32>(pp0.y);
            o1a = fma(p1, va, o1a);
            o1b = fma(p1, vb, o1b);
            o1c = fma(p1, vc, o1c);
            o1d = fma(p1, vd, o1d);
            let p2 = vec4<f32>(pp0.z);
            o2a = fma(p2, va, o2a);
            o2b = fma(p2, vb, o2b);
            o2c = fma(p2, vc, o2c);
            o2d = fma(p2, vd, o2d);
            let p3 = vec4<f32>(pp0.w);
            o3a = fma(p3, va, o3a);
            o3b = fma(p3, vb, o3b);
            o3c = fma(p3, vc, o3c);
            o3d = fma(p3, vd, o3d);
            let p4 = vec4<f32>(pp1.x);
            o4a = fma(p4, va, o4a);
            o4b = fma(p4, vb, o4b);
            o4c = fma(p4, vc, o4c);
            o4d = fma(p4, vd, o4d);
            let p5 = vec4<f32>(pp1.y);
            o5a = fma(p5, va, o5a);
            o5b = fma(p5, vb, o5b);
            o5c = fma(p5, vc, o5c);
            o5d = fma(p5, vd, o5d);
            let p6 = vec4<f32>(pp1.z);
            o6a = fma(p6, va, o6a);
            o6b = fma(p6, vb, o6b);
            o6c = fma(p6, vc, o6c);
            o6d = fma(p6, vd, o6d);
            let p7 = vec4<f32>(pp1.w);
            o7a = fma(p7, va, o7a);
            o7b = fma(p7, vb, o7b);
            o7c = fma(p7, vc, o7c);
            o7d = fma(p7, vd, o7d);
            let p8 = vec4<f32>(pp2.x);
            o8a = fma(p8, va, o8a);
            o8b = fma(p8, vb, o8b);
            o8c = fma(p8, vc, o8c);
            o8d = fma(p8, vd, o8d);
            let p9 = vec4<f32>(pp2.y);
            o9a = fma(p9, va, o9a);
            o9b = fma(p9, vb, o9b);
            o9c = fma(p9, vc, o9c);
            o9d = fma(p9, vd, o9d);
            let p10 = vec4<f32>(pp2.z);
            o10a = fma(p10, va, o10a);
            o10b = fma(p10, vb, o10b);
            o10c = fma(p10, vc, o10c);
            o10d = fma(p10, vd, o10d);
            let p11 = vec4<f32>(pp2.w);
            o11a = fma(p11, va, o11a);
            o11b = fma(p11, vb, o11b);
            o11c = fma(p11, vc, o11c);
            o11d = fma(p11, vd, o11d);
            let p12 = vec4<f32>(pp3.x);
            o12a = fma(p12, va, o12a);
            o12b = fma(p12, vb, o12b);
            o12c = fma(p12, vc, o12c);
            o12d = fma(p12, vd, o12d);
            let p13 = vec4<f32>(pp3.y);
            o13a = fma(p13, va, o13a);
            o13b = fma(p13, vb, o13b);
            o13c = fma(p13, vc, o13c);
            o13d = fma(p13, vd, o13d);
            let p14 = vec4<f32>(pp3.z);
            o14a = fma(p14, va, o14a);
            o14b = fma(p14, vb, o14b);
            o14c = fma(p14, vc, o14c);
            o14d = fma(p14, vd, o14d);
            let p15 = vec4<f32>(pp3.w);
            o15a = fma(p15, va, o15a);
            o15b = fma(p15, vb, o15b);
            o15c = fma(p15, vc, o15c);
            o15d = fma(p15, vd, o15d);
        }
    }
    // row sums: add up the 8 partial sums of each row
    workgroupBarrier();
    Pm[pm0 + 0u] = l0;
    Pm[pm0 + 1u] = l1;
    Pm[pm0 + 2u] = l2;
    Pm[pm0 + 3u] = l3;
    workgroupBarrier();
    var t0 = vec4<f32>(0.0);
    var t1 = vec4<f32>(0.0);
    var t2 = vec4<f32>(0.0);
    var t3 = vec4<f32>(0.0);
    for (var g = 0u; g < 8u; g++) {
        t0 += Pm[((g * BQ + r0) >> 2u) + 0u];
        t1 += Pm[((g * BQ + r0) >> 2u) + 1u];
        t2 += Pm[((g * BQ + r0) >> 2u) + 2u];
        t3 += Pm[((g * BQ + r0) >> 2u) + 3u];
    }
    var inv0 = 1.0 / t0;
    var inv1 = 1.0 / t1;
    var inv2 = 1.0 / t2;
    var inv3 = 1.0 / t3;
    var fp0 = vec4<f32>(0.0);
    var fp1 = vec4<f32>(0.0);
    var fp2 = vec4<f32>(0.0);
    var fp3 = vec4<f32>(0.0);
    if (SPLIT != SPLIT_NONE) {
        let wr = tid == 0u && wid.z == 0u;
        let g0 = merge_rows(q0 + r0 + 0u, hi, m0, t0, wr);
        let g1 = merge_rows(q0 + r0 + 4u, hi, m1, t1, wr);
        let g2 = merge_rows(q0 + r0 + 8u, hi, m2, t2, wr);
        let g3 = merge_rows(q0 + r0 + 12u, hi, m3, t3, wr);
        inv0 = g0.fo;
        inv1 = g1.fo;
        inv2 = g2.fo;
        inv3 = g3.fo;
        fp0 = g0.fp;
        fp1 = g1.fp;
        fp2 = g2.fp;
        fp3 = g3.fp;
    }
    {
        let gq = q0 + r0 + 0u;
        let inv = inv0.x;
        let fp = fp0.x;
        let rowbase = ((bi * nq + min(gq, nq - 1u)) * H + hi) * dv;
        store(gq, rowbase, cc + 0u, o0a, inv, fp);
        store(gq, rowbase, cc + 4u, o0b, inv, fp);
        store(gq, rowbase, cc + 8u, o0c, inv, fp);
        store(gq, rowbase, cc + 12u, o0d, inv, fp);
    }
    {
        let gq = q0 + r0 + 1u;
        let inv = inv0.y;
        let fp = fp0.y;
        let rowbase = ((bi * nq + min(gq, nq - 1u)) * H + hi) * dv;
        store(gq, rowbase, cc + 0u, o1a, inv, fp);
        store(gq, rowbase, cc + 4u, o1b, inv, fp);
        store(gq, rowbase, cc + 8u, o1c, inv, fp);
        store(gq, rowbase, cc + 12u, o1d, inv, fp);
    }
    {
        let gq = q0 + r0 + 2u;
        let inv = inv0.z;
        let fp = fp0.z;
        let rowbase = ((bi * nq + min(gq, nq - 1u)) * H + hi) * dv;
        store(gq, rowbase, cc + 0u, o2a, inv, fp);
        store(gq, rowbase, cc + 4u, o2b, inv, fp);
        store(gq, rowbase, cc + 8u, o2c, inv, fp);
        store(gq, rowbase, cc + 12u, o2d, inv, fp);
    }
    {
        let gq = q0 + r0 + 3u;
        let inv = inv0.w;
        let fp = fp0.w;
        let rowbase = ((bi * nq + min(gq, nq - 1u)) * H + hi) * dv;
        store(gq, rowbase, cc + 0u, o3a, inv, fp);
        store(gq, rowbase, cc + 4u, o3b, inv, fp);
        store(gq, rowbase, cc + 8u, o3c, inv, fp);
        store(gq, rowbase, cc + 12u, o3d, inv, fp);
    }
    {
        let gq = q0 + r0 + 4u;
        let inv = inv1.x;
        let fp = fp1.x;
        let rowbase = ((bi * nq + min(gq, nq - 1u)) * H + hi) * dv;
        store(gq, rowbase, cc + 0u, o4a, inv, fp);
        store(gq, rowbase, cc + 4u, o4b, inv, fp);
        store(gq, rowbase, cc + 8u, o4c, inv, fp);
        store(gq, rowbase, cc + 12u, o4d, inv, fp);
    }
    {
        let gq = q0 + r0 + 5u;
        let inv = inv1.y;
        let fp = fp1.y;
        let rowbase = ((bi * nq + min(gq, nq - 1u)) * H + hi) * dv;
        store(gq, rowbase, cc + 0u, o5a, inv, fp);
        store(gq, rowbase, cc + 4u, o5b, inv, fp);
        store(gq, rowbase, cc + 8u, o5c, inv, fp);
        store(gq, rowbase, cc + 12u, o5d, inv, fp);
    }
    {
        let gq = q0 + r0 + 6u;
        let inv = inv1.z;
        let fp = fp1.z;
        let rowbase = ((bi * nq + min(gq, nq - 1u)) * H + hi) * dv;
        store(gq, rowbase, cc + 0u, o6a, inv, fp);
        store(gq, rowbase, cc + 4u, o6b, inv, fp);
        store(gq, rowbase, cc + 8u, o6c, inv, fp);
        store(gq, rowbase, cc + 12u, o6d, inv, fp);
    }
    {
        let gq = q0 + r0 + 7u;
        let inv = inv1.w;
        let fp = fp1.w;
        let rowbase = ((bi * nq + min(gq, nq - 1u)) * H + hi) * dv;
        store(gq, rowbase, cc + 0u, o7a, inv, fp);
        store(gq, rowbase, cc + 4u, o7b, inv, fp);
        store(gq, rowbase, cc + 8u, o7c, inv, fp);
        store(gq, rowbase, cc + 12u, o7d, inv, fp);
    }
    {
        let gq = q0 + r0 + 8u;
        let inv = inv2.x;
        let fp = fp2.x;
        let rowbase = ((bi * nq + min(gq, nq - 1u)) * H + hi) * dv;
        store(gq, rowbase, cc + 0u, o8a, inv, fp);
        store(gq, rowbase, cc + 4u, o8b, inv, fp);
        store(gq, rowbase, cc + 8u, o8c, inv, fp);
        store(gq, rowbase, cc + 12u, o8d, inv, fp);
    }
    {
        let gq = q0 + r0 + 9u;
        let inv = inv2.y;
        let fp = fp2.y;
        let rowbase = ((bi * nq + min(gq, nq - 1u)) * H + hi) * dv;
        store(gq, rowbase, cc + 0u, o9a, inv, fp);
        store(gq, rowbase, cc + 4u, o9b, inv, fp);
        store(gq, rowbase, cc + 8u, o9c, inv, fp);
        store(gq, rowbase, cc + 12u, o9d, inv, fp);
    }
    {
        let gq = q0 + r0 + 10u;
        let inv = inv2.z;
        let fp = fp2.z;
        let rowbase = ((bi * nq + min(gq, nq - 1u)) * H + hi) * dv;
        store(gq, rowbase, cc + 0u, o10a, inv, fp);
        store(gq, rowbase, cc + 4u, o10b, inv, fp);
        store(gq, rowbase, cc + 8u, o10c, inv, fp);
        store(gq, rowbase, cc + 12u, o10d, inv, fp);
    }
    {
        let gq = q0 + r0 + 11u;
        let inv = inv2.w;
        let fp = fp2.w;
        let rowbase = ((bi * nq + min(gq, nq - 1u)) * H + hi) * dv;
        store(gq, rowbase, cc + 0u, o11a, inv, fp);
        store(gq, rowbase, cc + 4u, o11b, inv, fp);
        store(gq, rowbase, cc + 8u, o11c, inv, fp);
        store(gq, rowbase, cc + 12u, o11d, inv, fp);
    }
    {
        let gq = q0 + r0 + 12u;
        let inv = inv3.x;
        let fp = fp3.x;
        let rowbase = ((bi * nq + min(gq, nq - 1u)) * H + hi) * dv;
        store(gq, rowbase, cc + 0u, o12a, inv, fp);
        store(gq, rowbase, cc + 4u, o12b, inv, fp);
        store(gq, rowbase, cc + 8u, o12c, inv, fp);
        store(gq, rowbase, cc + 12u, o12d, inv, fp);
    }
    {
        let gq = q0 + r0 + 13u;
        let inv = inv3.y;
        let fp = fp3.y;
        let rowbase = ((bi * nq + min(gq, nq - 1u)) * H + hi) * dv;
        store(gq, rowbase, cc + 0u, o13a, inv, fp);
        store(gq, rowbase, cc + 4u, o13b, inv, fp);
        store(gq, rowbase, cc + 8u, o13c, inv, fp);
        store(gq, rowbase, cc + 12u, o13d, inv, fp);
    }
    {
        let gq = q0 + r0 + 14u;
        let inv = inv3.z;
        let fp = fp3.z;
        let rowbase = ((bi * nq + min(gq, nq - 1u)) * H + hi) * dv;
        store(gq, rowbase, cc + 0u, o14a, inv, fp);
        store(gq, rowbase, cc + 4u, o14b, inv, fp);
        store(gq, rowbase, cc + 8u, o14c, inv, fp);
        store(gq, rowbase, cc + 12u, o14d, inv, fp);
    }
    {
        let gq = q0 + r0 + 15u;
        let inv = inv3.w;
        let fp = fp3.w;
        let rowbase = ((bi * nq + min(gq, nq - 1u)) * H + hi) * dv;
        store(gq, rowbase, cc + 0u, o15a, inv, fp);
        store(gq, rowbase, cc + 4u, o15b, inv, fp);
        store(gq, rowbase, cc + 8u, o15c, inv, fp);
        store(gq, rowbase, cc + 12u, o15d, inv, fp);
    }
}
