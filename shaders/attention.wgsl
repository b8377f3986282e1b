// Flash attention of the CPU kernel family: out = softmax(q k^T * scale) v per (batch, head),
// never forming Nq x Nk. Shapes, bindings, Params, the overrides and the loaders are
// attention_io.wgsl's (shared with attention_tiled.wgsl, the GPU family's kernel).
// A workgroup of 8 owns BQ = 16 query rows of one (b, h) and one chunk of DVC = 128 output
// columns (workgroup_id.z; wider dv runs several chunks). It walks the keys in tiles of
// BKV = 64:
//  1. scores: each invocation computes a 16 row x 8 key block of S = q k^T * scale, two
//     register tiles (tile.wgsl: rows 0..7 and 8..15), reading q and k straight from storage
//     (vec4 along d when d % 4 == 0), and stores it transposed (key-major, rows contiguous) in
//     workgroup memory;
//  2. online softmax in registers: the 8 invocations sharing rows exchange partial row maxima
//     through workgroup memory, so all of them hold the same running max m; each turns its
//     scores into P = exp(S - m), keeps its own partial row sum l (rescaled like the output),
//     rescales its output block by alpha = exp(m_old - m) and stores P for step 3; the partial
//     sums are added up once at the end;
//  3. P v: each invocation owns a 16 row x 16 column block of the output (the same rows) in
//     four register tiles (rows 0..7 and 8..15, columns 0..7 and 8..15), reading P (vec4 over
//     rows) from workgroup memory and v (vec4 along dv when dv % 4 == 0) from storage.
// Tuned for CPU Vulkan (llvmpipe), where loads are per-lane scalar loops and barriers are
// coroutine switches (a workgroup of 8 is one 8-wide SIMD batch): few, wide loads per FMA (24
// loads per 512 FMAs for the scores, 8 per 256 for P v) and two barriers per 64 keys (the score
// and maximum buffers are rewritten only after the next barrier, so no third one is needed).
// Rows and keys past the edges are clamped for loading; their scores are masked to P = 0 and
// their outputs are not stored.
//
// The tiles are named vec4 fields (tile.wgsl), not arrays: a private array indexed by loop
// variables would become per-lane memory on llvmpipe. The attention entry point is in one of
// two small files appended to this one (tc3r-shaders' table): attention_entry.wgsl runs
// anywhere; attention_subgroup.wgsl, for devices whose subgroups are exactly 8 wide (the
// workgroup is then one subgroup), has the 8 rows of a tile loaded by one lane each and
// broadcast (2 q loads per d4 step instead of 16). Both define `q_rows`, 8 query rows at one
// vec4 position along d.

// BQ, BKV, DVC (tc3r-shaders `tiles::attention`) and TM x TN are declared by the prelude; the
// layout fixes them: 8 invocations, each two tiles of rows, a tile of keys and two of columns.
const_assert BQ == 2u * TM && BKV == 8u * TN && DVC == 8u * 2u * TN;
// NARROW (dv <= DVC / 2, e.g. DA3's heads of 64): a workgroup's chunk is DVC / 2 = 64 output
// columns, each invocation's block 16 rows x 8 columns (two register tiles), so no half of the
// P v products is computed for columns past dv. The same sums in the same order: the same bits.
override NARROW: bool = false;

// A masked score: below any real one, and exp(-1e30 - m) is 0.
const MASKED: f32 = -1.0e30;

// Scores, then probabilities, of one key tile: St[(key * BQ + row) / 4][row % 4].
var<workgroup> St: array<vec4<f32>, BKV * BQ / 4u>;
// Per-invocation partial row maxima of the tile (then, at the end, partial row sums):
// Pm[(g * BQ + row) / 4][row % 4] for the 8 key groups g.
var<workgroup> Pm: array<vec4<f32>, 8u * BQ / 4u>;

// Element offsets of rows r .. r + 7 of a [B, n, H, dim] tensor at batch bi and head hi, each
// row clamped to the last: ((bi * n + min(r + j, n - 1)) * H + hi) * dim.
fn offs8(bi: u32, n: u32, r: u32, hi: u32, dim: u32) -> Offs8 {
    let rows = clamp8(r, n);
    let base = vec4<u32>(bi * n);
    return Offs8(((base + rows.lo) * p.h + hi) * dim, ((base + rows.hi) * p.h + hi) * dim);
}

// The 8 rows of q (is_q) or k at offsets `o`, at one vec4 position dd along d (D4).
fn rows8(is_q: bool, o: Offs8, dd: u32) -> Rows8 {
    let i = (o.lo + vec4<u32>(dd)) >> vec4<u32>(2u);
    let j = (o.hi + vec4<u32>(dd)) >> vec4<u32>(2u);
    if (is_q) {
        return Rows8(q4(i.x), q4(i.y), q4(i.z), q4(i.w), q4(j.x), q4(j.y), q4(j.z), q4(j.w));
    }
    return Rows8(k4(i.x), k4(i.y), k4(i.z), k4(i.w), k4(j.x), k4(j.y), k4(j.z), k4(j.w));
}

// The 8 query rows at offsets `o` at depth dd, each splatted (the scalar path).
fn q_splat(o: Offs8, dd: u32) -> Rows8 {
    return splat8(
        vec4<f32>(q1(o.lo.x + dd), q1(o.lo.y + dd), q1(o.lo.z + dd), q1(o.lo.w + dd)),
        vec4<f32>(q1(o.hi.x + dd), q1(o.hi.y + dd), q1(o.hi.z + dd), q1(o.hi.w + dd)),
    );
}

// Scores times the scale where the key is valid (columns 0..3: ka, 4..7: kb), else MASKED.
fn tile_mask(t: Tile, ka: vec4<bool>, kb: vec4<bool>) -> Tile {
    let m = vec4<f32>(MASKED);
    let s = p.scale;
    return Tile(
        select(m, t.c0a * s, ka),
        select(m, t.c0b * s, kb),
        select(m, t.c1a * s, ka),
        select(m, t.c1b * s, kb),
        select(m, t.c2a * s, ka),
        select(m, t.c2b * s, kb),
        select(m, t.c3a * s, ka),
        select(m, t.c3b * s, kb),
        select(m, t.c4a * s, ka),
        select(m, t.c4b * s, kb),
        select(m, t.c5a * s, ka),
        select(m, t.c5b * s, kb),
        select(m, t.c6a * s, ka),
        select(m, t.c6b * s, kb),
        select(m, t.c7a * s, ka),
        select(m, t.c7b * s, kb),
    );
}

// The maximum of one tile row (its columns a and b).
fn row_max(a: vec4<f32>, b: vec4<f32>) -> f32 {
    return max(max(max(a.x, a.y), max(a.z, a.w)), max(max(b.x, b.y), max(b.z, b.w)));
}

fn tile_row_max(t: Tile) -> Vec8 {
    return Vec8(
        vec4<f32>(row_max(t.c0a, t.c0b), row_max(t.c1a, t.c1b), row_max(t.c2a, t.c2b), row_max(t.c3a, t.c3b)),
        vec4<f32>(row_max(t.c4a, t.c4b), row_max(t.c5a, t.c5b), row_max(t.c6a, t.c6b), row_max(t.c7a, t.c7b)),
    );
}

// The sum of one tile row.
fn row_sum(a: vec4<f32>, b: vec4<f32>) -> f32 {
    return dot(a + b, vec4<f32>(1.0));
}

fn tile_row_sum(t: Tile) -> Vec8 {
    return Vec8(
        vec4<f32>(row_sum(t.c0a, t.c0b), row_sum(t.c1a, t.c1b), row_sum(t.c2a, t.c2b), row_sum(t.c3a, t.c3b)),
        vec4<f32>(row_sum(t.c4a, t.c4b), row_sum(t.c5a, t.c5b), row_sum(t.c6a, t.c6b), row_sum(t.c7a, t.c7b)),
    );
}

// P = exp(S - m) with row j's maximum m[j].
fn tile_exp_sub(t: Tile, m: Vec8) -> Tile {
    return Tile(
        exp(t.c0a - vec4<f32>(m.lo.x)),
        exp(t.c0b - vec4<f32>(m.lo.x)),
        exp(t.c1a - vec4<f32>(m.lo.y)),
        exp(t.c1b - vec4<f32>(m.lo.y)),
        exp(t.c2a - vec4<f32>(m.lo.z)),
        exp(t.c2b - vec4<f32>(m.lo.z)),
        exp(t.c3a - vec4<f32>(m.lo.w)),
        exp(t.c3b - vec4<f32>(m.lo.w)),
        exp(t.c4a - vec4<f32>(m.hi.x)),
        exp(t.c4b - vec4<f32>(m.hi.x)),
        exp(t.c5a - vec4<f32>(m.hi.y)),
        exp(t.c5b - vec4<f32>(m.hi.y)),
        exp(t.c6a - vec4<f32>(m.hi.z)),
        exp(t.c6b - vec4<f32>(m.hi.z)),
        exp(t.c7a - vec4<f32>(m.hi.w)),
        exp(t.c7b - vec4<f32>(m.hi.w)),
    );
}

// The tile's 8 keys (kq0 ..) for its 8 rows (row0 ..) into St, key-major.
fn store_scores(t: Tile, kq0: u32, row0: u32) {
    let b = kq0 * BQ + row0;
    St[(b + 0u * BQ) >> 2u] = vec4<f32>(t.c0a.x, t.c1a.x, t.c2a.x, t.c3a.x);
    St[(b + 0u * BQ + 4u) >> 2u] = vec4<f32>(t.c4a.x, t.c5a.x, t.c6a.x, t.c7a.x);
    St[(b + 1u * BQ) >> 2u] = vec4<f32>(t.c0a.y, t.c1a.y, t.c2a.y, t.c3a.y);
    St[(b + 1u * BQ + 4u) >> 2u] = vec4<f32>(t.c4a.y, t.c5a.y, t.c6a.y, t.c7a.y);
    St[(b + 2u * BQ) >> 2u] = vec4<f32>(t.c0a.z, t.c1a.z, t.c2a.z, t.c3a.z);
    St[(b + 2u * BQ + 4u) >> 2u] = vec4<f32>(t.c4a.z, t.c5a.z, t.c6a.z, t.c7a.z);
    St[(b + 3u * BQ) >> 2u] = vec4<f32>(t.c0a.w, t.c1a.w, t.c2a.w, t.c3a.w);
    St[(b + 3u * BQ + 4u) >> 2u] = vec4<f32>(t.c4a.w, t.c5a.w, t.c6a.w, t.c7a.w);
    St[(b + 4u * BQ) >> 2u] = vec4<f32>(t.c0b.x, t.c1b.x, t.c2b.x, t.c3b.x);
    St[(b + 4u * BQ + 4u) >> 2u] = vec4<f32>(t.c4b.x, t.c5b.x, t.c6b.x, t.c7b.x);
    St[(b + 5u * BQ) >> 2u] = vec4<f32>(t.c0b.y, t.c1b.y, t.c2b.y, t.c3b.y);
    St[(b + 5u * BQ + 4u) >> 2u] = vec4<f32>(t.c4b.y, t.c5b.y, t.c6b.y, t.c7b.y);
    St[(b + 6u * BQ) >> 2u] = vec4<f32>(t.c0b.z, t.c1b.z, t.c2b.z, t.c3b.z);
    St[(b + 6u * BQ + 4u) >> 2u] = vec4<f32>(t.c4b.z, t.c5b.z, t.c6b.z, t.c7b.z);
    St[(b + 7u * BQ) >> 2u] = vec4<f32>(t.c0b.w, t.c1b.w, t.c2b.w, t.c3b.w);
    St[(b + 7u * BQ + 4u) >> 2u] = vec4<f32>(t.c4b.w, t.c5b.w, t.c6b.w, t.c7b.w);
}

// Rows r .. r + 7's probabilities of key jj (two vec4 of St).
fn probs8(jj: u32, r: u32) -> Rows8 {
    let i = (jj * BQ + r) >> 2u;
    return splat8(St[i], St[i + 1u]);
}

// The 8 partial values of rows r .. r + 7 (Pm, g = 0 .. 7): their maximum with m, or their sum.
fn pm_max(m: Vec8, r: u32) -> Vec8 {
    var n = m;
    for (var g = 0u; g < 8u; g++) {
        n.lo = max(n.lo, Pm[((g * BQ + r) >> 2u) + 0u]);
        n.hi = max(n.hi, Pm[((g * BQ + r) >> 2u) + 1u]);
    }
    return n;
}

fn pm_sum(r: u32) -> Vec8 {
    var t = Vec8(vec4<f32>(0.0), vec4<f32>(0.0));
    for (var g = 0u; g < 8u; g++) {
        t.lo += Pm[((g * BQ + r) >> 2u) + 0u];
        t.hi += Pm[((g * BQ + r) >> 2u) + 1u];
    }
    return t;
}

// Four output columns c .. c + 3 of key row `kr` (element offset of v), clamped into range.
fn load_v4(kr: u32, c: u32) -> vec4<f32> {
    let dv = p.dv;
    if (V4) {
        return v4((kr + min(c, dv - 4u)) >> 2u);
    }
    return vec4<f32>(v1(kr + min(c, dv - 1u)), v1(kr + min(c + 1u, dv - 1u)), v1(kr + min(c + 2u, dv - 1u)), v1(kr + min(c + 3u, dv - 1u)));
}

// Output row gq (if below nq): columns cc .. cc + 15 = a, b, c, d, times inv, plus (SPLIT_LATER)
// the earlier pieces' result times fp.
fn store_row(gq: u32, bi: u32, hi: u32, cc: u32, a: vec4<f32>, b: vec4<f32>, c: vec4<f32>, d: vec4<f32>, inv: f32, fp: f32) {
    if (gq >= p.nq) {
        return;
    }
    let dv = p.dv;
    let rowbase = ((bi * p.nq + gq) * p.h + hi) * dv;
    store_out4(rowbase, cc + 0u, dv, a, inv, fp);
    store_out4(rowbase, cc + 4u, dv, b, inv, fp);
    if (!NARROW) {
        store_out4(rowbase, cc + 8u, dv, c, inv, fp);
        store_out4(rowbase, cc + 12u, dv, d, inv, fp);
    }
}

// Output rows r .. r + 7 from their column tiles l (cc .. cc + 7) and r (cc + 8 .. cc + 15), those
// below nq, in a loop (tile_row): one copy of store_row, where eight unrolled copies (each
// four guarded stores of four columns) were about 40% of each variant's LLVM compile time
// on llvmpipe.
fn store_rows8(r: u32, bi: u32, hi: u32, cc: u32, l: Tile, rt: Tile, inv: Vec8, fp: Vec8) {
    let rows_in = select(0u, min(8u, p.nq - r), r < p.nq);
    for (var j = 0u; j < rows_in; j++) {
        let a = tile_row(l, j);
        let b = tile_row(rt, j);
        store_row(r + j, bi, hi, cc, a.lo, a.hi, b.lo, b.hi, vec8_at(inv, j), vec8_at(fp, j));
    }
}

// SPLIT: factors of this piece's output (fo) and of the earlier pieces' (fp) for rows
// r .. r + 3 of head hi, given this piece's row maxima m and sums t (attention_io.wgsl's
// merge_row); `write` stores the merged maxima and sums.
struct Merge {
    fo: vec4<f32>,
    fp: vec4<f32>,
}

fn merge_rows(r: u32, hi: u32, m: vec4<f32>, t: vec4<f32>, write: bool) -> Merge {
    let a = merge_row(r, hi, m.x, t.x, write);
    let b = merge_row(r + 1u, hi, m.y, t.y, write);
    let c = merge_row(r + 2u, hi, m.z, t.z, write);
    let d = merge_row(r + 3u, hi, m.w, t.w, write);
    return Merge(vec4<f32>(a.x, b.x, c.x, d.x), vec4<f32>(a.y, b.y, c.y, d.y));
}

// Invocation tid of workgroup wid; `lane` is passed on to q_rows.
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
    let c0 = wid.z * select(DVC, DVC / 2u, NARROW);
    // rows r0 .. r0 + 15; score keys kq0 .. kq0 + 7 of the tile; output columns cc .. cc + 15
    // (NARROW: cc .. cc + 7)
    let r0 = (tid / 8u) * 16u;
    let kq0 = (tid % 8u) * 8u;
    let cc = c0 + (tid % 8u) * select(16u, 8u, NARROW);
    // The query rows of the two tiles (a: rows 0..7, b: 8..15), and the one a subgroup lane
    // loads for the others (attention_subgroup.wgsl).
    let qoa = offs8(bi, nq, q0 + r0, hi, d);
    let qob = offs8(bi, nq, q0 + r0 + 8u, hi, d);
    let qm0 = ((bi * nq + min(q0 + (lane & 7u), nq - 1u)) * H + hi) * d;
    let qm1 = ((bi * nq + min(q0 + (lane & 7u) + 8u, nq - 1u)) * H + hi) * d;
    // Output rows 0..7 / 8..15 (a / b) x columns 0..7 / 8..15 (l / r).
    var oal = Tile();
    var oar = Tile();
    var obl = Tile();
    var obr = Tile();
    let pm0 = ((tid % 8u) * BQ + r0) >> 2u;
    var ma = Vec8(vec4<f32>(MASKED), vec4<f32>(MASKED));
    var mb = ma;
    var la = Vec8(vec4<f32>(0.0), vec4<f32>(0.0));
    var lb = la;
    for (var j0 = 0u; j0 < nk; j0 += BKV) {
        let ko = offs8(bi, nk, j0 + kq0, hi, d);
        var sa = Tile();
        var sb = Tile();
        if (D4) {
            for (var dd = 0u; dd < d; dd += 4u) {
                let kb = rows8(false, ko, dd);
                sa = tile_dot4(sa, q_rows(qoa, qm0, dd), kb);
                sb = tile_dot4(sb, q_rows(qob, qm1, dd), kb);
            }
        } else {
            for (var dd = 0u; dd < d; dd++) {
                let kba = vec4<f32>(k1(ko.lo.x + dd), k1(ko.lo.y + dd), k1(ko.lo.z + dd), k1(ko.lo.w + dd));
                let kbb = vec4<f32>(k1(ko.hi.x + dd), k1(ko.hi.y + dd), k1(ko.hi.z + dd), k1(ko.hi.w + dd));
                sa = tile_fma(sa, q_splat(qoa, dd), kba, kbb);
                sb = tile_fma(sb, q_splat(qob, dd), kba, kbb);
            }
        }
        let nvalid = min(BKV, nk - j0);
        let kva = vec4<u32>(kq0) + vec4<u32>(0u, 1u, 2u, 3u) < vec4<u32>(nvalid);
        let kvb = vec4<u32>(kq0) + vec4<u32>(4u, 5u, 6u, 7u) < vec4<u32>(nvalid);
        sa = tile_mask(sa, kva, kvb);
        sb = tile_mask(sb, kva, kvb);
        let xa = tile_row_max(sa);
        let xb = tile_row_max(sb);
        Pm[pm0 + 0u] = xa.lo;
        Pm[pm0 + 1u] = xa.hi;
        Pm[pm0 + 2u] = xb.lo;
        Pm[pm0 + 3u] = xb.hi;
        workgroupBarrier();
        let na = pm_max(ma, r0);
        let nb = pm_max(mb, r0 + 8u);
        let ala = Vec8(exp(ma.lo - na.lo), exp(ma.hi - na.hi));
        let alb = Vec8(exp(mb.lo - nb.lo), exp(mb.hi - nb.hi));
        ma = na;
        mb = nb;
        sa = tile_exp_sub(sa, na);
        sb = tile_exp_sub(sb, nb);
        let ta = tile_row_sum(sa);
        let tb = tile_row_sum(sb);
        la = Vec8(fma(la.lo, ala.lo, ta.lo), fma(la.hi, ala.hi, ta.hi));
        lb = Vec8(fma(lb.lo, alb.lo, tb.lo), fma(lb.hi, alb.hi, tb.hi));
        store_scores(sa, kq0, r0);
        store_scores(sb, kq0, r0 + 8u);
        oal = tile_scale(oal, ala);
        oar = tile_scale(oar, ala);
        obl = tile_scale(obl, alb);
        obr = tile_scale(obr, alb);
        workgroupBarrier();
        for (var jj = 0u; jj < nvalid; jj++) {
            let pa = probs8(jj, r0);
            let pb = probs8(jj, r0 + 8u);
            let vr = ((bi * nk + j0 + jj) * H + hi) * dv;
            let va = load_v4(vr, cc + 0u);
            let vb = load_v4(vr, cc + 4u);
            oal = tile_fma(oal, pa, va, vb);
            obl = tile_fma(obl, pb, va, vb);
            if (!NARROW) {
                let vc = load_v4(vr, cc + 8u);
                let vd = load_v4(vr, cc + 12u);
                oar = tile_fma(oar, pa, vc, vd);
                obr = tile_fma(obr, pb, vc, vd);
            }
        }
    }
    // row sums: add up the 8 partial sums of each row
    workgroupBarrier();
    Pm[pm0 + 0u] = la.lo;
    Pm[pm0 + 1u] = la.hi;
    Pm[pm0 + 2u] = lb.lo;
    Pm[pm0 + 3u] = lb.hi;
    workgroupBarrier();
    let ta = pm_sum(r0);
    let tb = pm_sum(r0 + 8u);
    var inva = Vec8(1.0 / ta.lo, 1.0 / ta.hi);
    var invb = Vec8(1.0 / tb.lo, 1.0 / tb.hi);
    var fpa = Vec8(vec4<f32>(0.0), vec4<f32>(0.0));
    var fpb = fpa;
    if (SPLIT != SPLIT_NONE) {
        let wr = tid == 0u && wid.z == 0u;
        let g0 = merge_rows(q0 + r0 + 0u, hi, ma.lo, ta.lo, wr);
        let g1 = merge_rows(q0 + r0 + 4u, hi, ma.hi, ta.hi, wr);
        let g2 = merge_rows(q0 + r0 + 8u, hi, mb.lo, tb.lo, wr);
        let g3 = merge_rows(q0 + r0 + 12u, hi, mb.hi, tb.hi, wr);
        inva = Vec8(g0.fo, g1.fo);
        invb = Vec8(g2.fo, g3.fo);
        fpa = Vec8(g0.fp, g1.fp);
        fpb = Vec8(g2.fp, g3.fp);
    }
    store_rows8(q0 + r0, bi, hi, cc, oal, oar, inva, fpa);
    store_rows8(q0 + r0 + 8u, bi, hi, cc, obl, obr, invb, fpb);
}
