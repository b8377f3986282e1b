// Flash attention of the GPU kernel family: out = softmax(q k^T * scale) v per (batch, head),
// never forming Nq x Nk. q [B, Nq, H, d], k [B, Nk, H, d], v [B, Nk, H, dv] -> [B, Nq, H, dv].
//
// For discrete and integrated GPUs (attention.wgsl, the CPU family's kernel, runs in
// workgroups of 8: a quarter of an NVIDIA warp). A workgroup of 64 invocations, laid out as
// 8 row groups (tr) x 8 column groups (tc), owns BQ = 32 query rows of one (b, h) and one
// chunk of DVC = 128 output columns (workgroup_id.z; wider dv runs several chunks). It walks
// the keys in tiles of BK = 32:
//  1. scores S = q k^T * scale, a [32 x 32] GEMM over d in steps of BD = 16: the 64
//     invocations load the q tile [32 rows, 16] and the k tile [32 keys, 16] into workgroup
//     memory together (consecutive invocations read consecutive addresses of a row, as vec4
//     when d % 4 == 0), then each multiplies its 4 rows x 4 keys out of the shared tiles
//     (2 vec4 workgroup loads per 16 FMAs);
//  2. online softmax: the scores go to workgroup memory (key-major, 4 rows per vec4);
//     invocation r < 32 owns query row r's running maximum m and sum l, turns its row into
//     P = exp(S - m) in place and publishes alpha = exp(m_old - m);
//  3. P v: each invocation holds 4 rows x 16 output columns (columns tc*4 + 32 j, so that the
//     8 invocations of a row group store 128 contiguous bytes), rescales them by alpha and
//     accumulates P v over the tile in steps of VK = 8 keys whose v rows [8, 128] the 64
//     invocations load into workgroup memory together.
// Reductions go through workgroup memory only (no subgroup operations), so the kernel runs at
// any subgroup size. Workgroup memory: 12.3 KiB (f16 variant: 7.3 KiB), inside WebGPU's
// default 16 KiB.
//
// Bounds: every global index is in range. Rows past nq and keys past nk load as 0 through the
// guards of at_q / at_k / at_v (their indices are formed only inside the guards); keys past nk
// get P = 0 explicitly; outputs past nq or dv are not stored. An f16 operand or output
// (attention_load.wgsl) is read or written at word i / 2 (vector j / 2) of an element index
// in range, so within its packed buffer. Workgroup indices are below the
// array lengths by construction (tr, tc < 8, row < 32, key < 32, column / 4 < 32).
//
// Split keys (SPLIT, attention_io.wgsl): the piece's row maxima and sums are merged with the
// earlier pieces' through `stats` (two slots per (row, head), one read and the other written,
// p.slot), by attention_io.wgsl's merge_row, as attention.wgsl.

// The bindings, Params, overrides (D4, V4, SPLIT, the f16 flags) and loaders are
// attention_io.wgsl's, shared with attention.wgsl. BQ, BK, BD, VK (tc3r-shaders
// `tiles::attention_tiled`) and DVC are declared by the prelude; the layout fixes them:
// 8 row groups of 4 rows, 8 column groups of 4 keys and 4 x 4 columns, 16-deep q/k tiles.
const_assert BQ == 8u * 4u && BK == 8u * 4u && DVC == 8u * 4u * 4u && BD == 16u && VK == 8u;
// Below any score: the running maximum's start (finite, so exp(m_old - m) is 0, never NaN).
const LOW: f32 = -3.0e38;

// The q, k and v tiles hold `stage_vec`, declared by the prelude (tc3r-shaders
// `Shader::prelude`): f32, or f16 in the f16 variant (`Shader::f16`: operands rounded to f16 as
// they are staged; scores, softmax, P and the accumulation stay f32).

// [BD][BQ / 4]: at depth c, query rows 4i .. 4i + 3 of the q tile.
var<workgroup> at_qs: array<stage_vec, BD * BQ / 4u>;
// [BD][BK / 4]: at depth c, keys 4j .. 4j + 3 of the k tile.
var<workgroup> at_ks: array<stage_vec, BD * BK / 4u>;
// [BK][BQ / 4]: the scores, then the probabilities, of key kk for rows 4i .. 4i + 3.
var<workgroup> at_ps: array<vec4<f32>, BK * BQ / 4u>;
// [VK][DVC / 4]: columns 4c .. 4c + 3 of v row kk of the step.
var<workgroup> at_vs: array<stage_vec, VK * DVC / 4u>;
// Per query row: alpha during the walk; at the end this piece's output factor (fo), and the
// earlier pieces' (fp) when the keys are split.
var<workgroup> at_fo: array<f32, BQ>;
var<workgroup> at_fp: array<f32, BQ>;

// q (or k) elements c .. c + 3 of the row starting at element `base`, zero past d; when D4,
// c is a multiple of 4 and the row a whole number of vec4s.
fn at_row4(is_q: bool, base: u32, c: u32) -> vec4<f32> {
    let d = p.d;
    if (D4) {
        if (c >= d) {
            return vec4<f32>(0.0);
        }
        if (is_q) {
            return q4((base + c) >> 2u);
        }
        return k4((base + c) >> 2u);
    }
    var r = vec4<f32>(0.0);
    for (var j = 0u; j < 4u; j++) {
        if (c + j < d) {
            if (is_q) {
                r[j] = q1(base + c + j);
            } else {
                r[j] = k1(base + c + j);
            }
        }
    }
    return r;
}

@compute @workgroup_size(64)
fn attention_tiled(@builtin(local_invocation_index) tid: u32, @builtin(workgroup_id) wid: vec3<u32>) {
    let H = p.h;
    let d = p.d;
    let dv = p.dv;
    let nq = p.nq;
    let nk = p.nk;
    let bh = wid.y;
    let bi = bh / H;
    let hi = bh % H;
    let q0 = wid.x * BQ;
    let cc = wid.z * DVC;
    let tr = tid / 8u;
    let tc = tid % 8u;

    // Invocation r < 32: query row r's running maximum and sum.
    var m_run = LOW;
    var l_run = 0.0;
    // Output block: rows tr*4 + i, columns cc + tc*4 + 32 j, at o[i * 4 + j].
    var o: array<vec4<f32>, 16>;
    for (var i = 0u; i < 16u; i++) {
        o[i] = vec4<f32>(0.0);
    }

    for (var k0 = 0u; k0 < nk; k0 += BK) {
        // 1. Scores of rows tr*4 + i and keys tc*4 + j, at s[i][j].
        var s: array<vec4<f32>, 4>;
        for (var i = 0u; i < 4u; i++) {
            s[i] = vec4<f32>(0.0);
        }
        for (var c0 = 0u; c0 < d; c0 += BD) {
            // 32 rows x 4 vec4 positions = 128 loads of q, as many of k: 2 each.
            for (var e = tid; e < 128u; e += 64u) {
                let row = e / 4u;
                let c4 = e % 4u;
                let c = c0 + c4 * 4u;
                var qv = vec4<f32>(0.0);
                if (q0 + row < nq) {
                    qv = at_row4(true, ((bi * nq + q0 + row) * H + hi) * d, c);
                }
                var kv = vec4<f32>(0.0);
                if (k0 + row < nk) {
                    kv = at_row4(false, ((bi * nk + k0 + row) * H + hi) * d, c);
                }
                for (var j = 0u; j < 4u; j++) {
                    at_qs[(c4 * 4u + j) * 8u + row / 4u][row % 4u] = stage_elem(qv[j]);
                    at_ks[(c4 * 4u + j) * 8u + row / 4u][row % 4u] = stage_elem(kv[j]);
                }
            }
            workgroupBarrier();
            for (var c = 0u; c < BD; c++) {
                let a = vec4<f32>(at_qs[c * 8u + tr]);
                let b = vec4<f32>(at_ks[c * 8u + tc]);
                s[0] = fma(vec4<f32>(a.x), b, s[0]);
                s[1] = fma(vec4<f32>(a.y), b, s[1]);
                s[2] = fma(vec4<f32>(a.z), b, s[2]);
                s[3] = fma(vec4<f32>(a.w), b, s[3]);
            }
            workgroupBarrier();
        }
        // Transposed into at_ps: key tc*4 + j, rows tr*4 .. tr*4 + 3.
        for (var j = 0u; j < 4u; j++) {
            at_ps[(tc * 4u + j) * 8u + tr] = vec4<f32>(s[0][j], s[1][j], s[2][j], s[3][j]) * p.scale;
        }
        workgroupBarrier();

        // 2. Online softmax, one row per invocation r < 32.
        if (tid < BQ) {
            let r = tid;
            var mt = m_run;
            for (var kk = 0u; kk < BK; kk++) {
                if (k0 + kk < nk) {
                    mt = max(mt, at_ps[kk * 8u + r / 4u][r % 4u]);
                }
            }
            let alpha = exp(m_run - mt);
            var sum = 0.0;
            for (var kk = 0u; kk < BK; kk++) {
                var pv = 0.0;
                if (k0 + kk < nk) {
                    pv = exp(at_ps[kk * 8u + r / 4u][r % 4u] - mt);
                }
                at_ps[kk * 8u + r / 4u][r % 4u] = pv;
                sum += pv;
            }
            l_run = l_run * alpha + sum;
            m_run = mt;
            at_fo[r] = alpha;
        }
        workgroupBarrier();

        // 3. Rescale, then accumulate P v in steps of VK keys.
        for (var i = 0u; i < 4u; i++) {
            let alpha = at_fo[tr * 4u + i];
            for (var j = 0u; j < 4u; j++) {
                o[i * 4u + j] *= alpha;
            }
        }
        for (var v0 = 0u; v0 < BK; v0 += VK) {
            // 8 keys x 32 vec4 columns = 256 loads: 4 each.
            for (var e = tid; e < 256u; e += 64u) {
                let kk = e / 32u;
                let c = cc + (e % 32u) * 4u;
                let key = k0 + v0 + kk;
                var vv = vec4<f32>(0.0);
                if (key < nk && c < dv) {
                    let base = ((bi * nk + key) * H + hi) * dv;
                    if (V4) {
                        vv = v4((base + c) >> 2u);
                    } else {
                        for (var j = 0u; j < 4u; j++) {
                            if (c + j < dv) {
                                vv[j] = v1(base + c + j);
                            }
                        }
                    }
                }
                at_vs[e] = stage_vec(vv);
            }
            workgroupBarrier();
            for (var kk = 0u; kk < VK; kk++) {
                let pr = at_ps[(v0 + kk) * 8u + tr];
                for (var j = 0u; j < 4u; j++) {
                    let b = vec4<f32>(at_vs[kk * 32u + tc + 8u * j]);
                    o[j] = fma(vec4<f32>(pr.x), b, o[j]);
                    o[4u + j] = fma(vec4<f32>(pr.y), b, o[4u + j]);
                    o[8u + j] = fma(vec4<f32>(pr.z), b, o[8u + j]);
                    o[12u + j] = fma(vec4<f32>(pr.w), b, o[12u + j]);
                }
            }
            workgroupBarrier();
        }
    }

    // Normalize (and merge with earlier key pieces), then store.
    if (tid < BQ) {
        let f = merge_row(q0 + tid, hi, m_run, l_run, wid.z == 0u);
        at_fo[tid] = f.x;
        at_fp[tid] = f.y;
    }
    workgroupBarrier();
    for (var i = 0u; i < 4u; i++) {
        let r = tr * 4u + i;
        let gq = q0 + r;
        if (gq < nq) {
            let fo = at_fo[r];
            let fp = at_fp[r];
            let rowbase = ((bi * nq + gq) * H + hi) * dv;
            for (var j = 0u; j < 4u; j++) {
                store_out4(rowbase, cc + tc * 4u + 32u * j, dv, o[i * 4u + j], fo, fp);
            }
        }
    }
}
