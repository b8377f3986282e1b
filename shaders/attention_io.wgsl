
// ---- attention_io.wgsl: what both attention kernels (attention.wgsl, the CPU family's, and
// attention_tiled.wgsl, the GPU family's) bind, take and read, appended to each: the
// bindings, the Params uniform, the overrides, and how q, k, v are read and the output
// stored. ----
// q [B, Nq, H, d], k [B, Nk, H, d], v [B, Nk, H, dv] -> out [B, Nq, H, dv]; workgroup_id.z
// walks the output columns in chunks of DVC (declared by the prelude, tc3r-shaders
// `tiles::attention`).
// Each of q, k, v is f32 (one element per word) or an activation stored as f16 (Q_F16, K_F16,
// V_F16: packed pairs, element 2i in the low half of word i), widened exactly to f32 here, so
// every later step computes in f32 whatever the storage. The output is f32, or f16 (OUT_F16,
// dv even: stored in pairs, rounded by half.wgsl's pack_f16x2).

override D4: bool = false; // d % 4 == 0
override V4: bool = false; // dv % 4 == 0
// Split keys (keys or values beyond one binding window): SPLIT_NONE all keys at once;
// SPLIT_FIRST the first key piece, which also stores each row's maximum and sum in `stats`;
// SPLIT_LATER a later piece, merged with the earlier ones (out holds their normalized result,
// stats their maxima and sums) through the log-sum-exp rescaling. `stats` holds two slots per
// (row, head), (m, l, m', l'): a piece reads one and writes the other (p.slot), so no
// workgroup reads what another rewrites.
override SPLIT: u32 = SPLIT_NONE;
// Activation storage of q, k, v and the output (see above).
override Q_F16: bool = false;
override K_F16: bool = false;
override V_F16: bool = false;
override OUT_F16: bool = false;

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

@group(0) @binding(0) var<storage, read> q: array<vec4<u32>>; // f32 or packed f16
@group(0) @binding(1) var<storage, read> k: array<vec4<u32>>; // f32 or packed f16
@group(0) @binding(2) var<storage, read> v: array<vec4<u32>>; // f32 or packed f16
@group(0) @binding(3) var<storage, read_write> out: array<u32>; // f32 bits or packed f16
@group(0) @binding(4) var<uniform> p: Params;
@group(0) @binding(5) var<storage, read_write> stats: array<vec4<f32>>;

// Elements 4j .. 4j + 3 from the packed f16 word vector that holds them (index j / 2).
fn unpack_h4(w: vec4<u32>, j: u32) -> vec4<f32> {
    let h = select(w.xy, w.zw, (j & 1u) == 1u);
    return vec4<f32>(unpack2x16float(h.x), unpack2x16float(h.y));
}

// Element i of a packed f16 tensor bound as vec4 words.
fn unpack_h1(w: vec4<u32>, i: u32) -> f32 {
    return unpack2x16float(w[(i >> 1u) & 3u])[i & 1u];
}

fn q4(j: u32) -> vec4<f32> {
    if (Q_F16) {
        return unpack_h4(q[j >> 1u], j);
    }
    return bitcast<vec4<f32>>(q[j]);
}

fn k4(j: u32) -> vec4<f32> {
    if (K_F16) {
        return unpack_h4(k[j >> 1u], j);
    }
    return bitcast<vec4<f32>>(k[j]);
}

fn v4(j: u32) -> vec4<f32> {
    if (V_F16) {
        return unpack_h4(v[j >> 1u], j);
    }
    return bitcast<vec4<f32>>(v[j]);
}

fn q1(i: u32) -> f32 {
    if (Q_F16) {
        return unpack_h1(q[i >> 3u], i);
    }
    return bitcast<f32>(q[i >> 2u][i & 3u]);
}

fn k1(i: u32) -> f32 {
    if (K_F16) {
        return unpack_h1(k[i >> 3u], i);
    }
    return bitcast<f32>(k[i >> 2u][i & 3u]);
}

fn v1(i: u32) -> f32 {
    if (V_F16) {
        return unpack_h1(v[i >> 3u], i);
    }
    return bitcast<f32>(v[i >> 2u][i & 3u]);
}

// SPLIT: the merge of this piece with the earlier ones for row `row` (of the bound window) of
// head hi, given the piece's maximum m and sum t: (x) the factor of this piece's output and
// (y) of the earlier pieces' result (1 / t and 0 for SPLIT_FIRST, and without SPLIT), by
// log-sum-exp rescaling against the other slot of `stats`; `write` stores the merged maximum
// and sum in slot p.slot.
fn merge_row(row: u32, hi: u32, m: f32, t: f32, write: bool) -> vec2<f32> {
    var fo = 1.0 / t;
    var fp = 0.0;
    var mm = m;
    var ll = t;
    let ws = p.slot;
    if (SPLIT == SPLIT_LATER) {
        let s = stats[min(row, p.nq - 1u) * p.h + hi];
        let pm = select(s.z, s.x, ws == 1u);
        let pl = select(s.w, s.y, ws == 1u);
        mm = max(pm, m);
        let a = exp(pm - mm) * pl;
        let b = exp(m - mm);
        ll = a + b * t;
        fo = b / ll;
        fp = a / ll;
    }
    if (SPLIT != SPLIT_NONE && write && row < p.nq) {
        let i = row * p.h + hi;
        var s = stats[i];
        if (ws == 0u) {
            s.x = mm;
            s.y = ll;
        } else {
            s.z = mm;
            s.w = ll;
        }
        stats[i] = s;
    }
    return vec2<f32>(fo, fp);
}

// Output columns c .. c + 3 (c a multiple of 4) of the row at element `rowbase`, those below
// dv: o * inv, plus (SPLIT_LATER) the earlier key pieces' result times fp, as
// `o * inv + out * fp` in f32 whatever the storage.
fn store_out4(rowbase: u32, c: u32, dv: u32, o: vec4<f32>, inv: f32, fp: f32) {
    if (OUT_F16) {
        for (var t = 0u; t < 4u; t += 2u) {
            if (c + t < dv) {
                let w = (rowbase + c + t) >> 1u;
                var lo = o[t] * inv;
                var hi = o[t + 1u] * inv;
                if (SPLIT == SPLIT_LATER) {
                    let prev = unpack2x16float(out[w]);
                    lo = o[t] * inv + prev.x * fp;
                    hi = o[t + 1u] * inv + prev.y * fp;
                }
                out[w] = pack_f16x2(lo, hi);
            }
        }
        return;
    }
    for (var t = 0u; t < 4u; t++) {
        if (c + t < dv) {
            let i = rowbase + c + t;
            if (SPLIT == SPLIT_LATER) {
                out[i] = bitcast<u32>(o[t] * inv + bitcast<f32>(out[i]) * fp);
            } else {
                out[i] = bitcast<u32>(o[t] * inv);
            }
        }
    }
}
