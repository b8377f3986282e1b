// 2D convolution as an implicit GEMM:
//   out[b, o, oy, ox] = bias[o] + sum_{c, ky, kx} w[o, c, ky, kx] * x[b, c, oy*S + ky - pt, ox*S + kx - pl]
// GEMM rows are output channels (M = O), columns are output pixels of all images
// (N = B * Ho * Wo), depth is K = C * kh * kw (the weight's own row layout); the weight is
// f32, f16 or bf16 (W_DTYPE, packed u32 words, unpacked in-shader).
//
// Tuned for CPU Vulkan (llvmpipe) like gemm.wgsl: no workgroup memory or barriers, every
// invocation reads weights and inputs straight from storage into an 8 x 8 register tile
// (8 output channels x 8 pixels, named variables), edges clamped for loading and masked with
// select (zero padding) or at the store, so the loops have no branches.
// ROW3 (3x3 kernel, stride 1): the 8 pixels are consecutive in one output row, so per input
// channel and kernel row the 10 input values they need are loaded once and shared by the
// three kernel columns. Its weights come blocked (out-channel blocks of 8 innermost:
// wp[((ob * C + c) * 9 + k) * 8 + r] = w[8 ob + r, c, k], O padded to a multiple of 8), either
// once at upload in the weight's dtype (WP_DTYPE; `Backend::upload_conv2d_weight`) or per call
// as f32 by `pack_w3`, so the 8 channels' weights of one tap are two vec4 loads (f32) or one
// (f16 / bf16, unpacked in-shader); with X4 (W % 4 == 0, left padding 1) the 10 inputs
// are two aligned vec4 loads plus two scalars (per channel and kernel row: 4 input + 6
// weight loads per 192 FMAs). S2 (3x3 kernel, stride 2, the weight blocked at upload): the
// same output-row tiles, whose 8 pixels read 17 inputs per channel and kernel row (columns
// 2 ox0 - pl .. 2 ox0 - pl + 16), shared by the three kernel columns; with X4 (W % 4 == 0,
// left padding 0) four aligned vec4 loads and one scalar (per channel and kernel row: 5 input
// + 6 weight loads per 192 FMAs). PIX8 (1x1 kernel, stride 1, no padding, Ho * Wo % 8 == 0):
// the 8 pixels are consecutive in one image, two aligned vec4 loads per input channel (plus the
// 8 channels' weights) per 64 FMAs. Otherwise the 8 pixels are consecutive in N (any kernel,
// stride, batch; 16 loads per 64 FMAs).
//
// The tile (tile.wgsl) and the conv2d entry point, in one of two small files, are appended to
// this one (see pipeline.rs):
// conv2d_entry.wgsl runs anywhere; conv2d_subgroup.wgsl, for devices with subgroups of one
// fixed size S >= 8, makes each subgroup one row of S invocations (the same 8 output channels,
// S pixel tiles), whose lanes load one ROW3 channel's 18 weight vec4s between them (3 loads
// each instead of 18), or in the generic path the 8 channels' weights of one k (1 instead of
// 8), and broadcast them. Both define `taps9` and `w8`.

override WG_X: u32 = 8u;
override WG_Y: u32 = 8u;
override W_DTYPE: u32 = DTYPE_F32;
override HAS_BIAS: bool = false;
override ROW3: bool = false;
// 3x3, stride 2, blocked weights (see above).
override S2: bool = false;
// Aligned vec4 input rows: ROW3 with W % 4 == 0 and left padding 1, S2 with W % 4 == 0 and
// left padding 0.
override X4: bool = false;
// 1x1, stride 1, no padding, Ho * Wo a multiple of 8 (see above).
override PIX8: bool = false;
// dtype of the blocked weight wp of ROW3 and S2 (DTYPE_F32, DTYPE_F16 or DTYPE_BF16).
override WP_DTYPE: u32 = DTYPE_F32;
// Add to the output instead of storing (input-channel slabs of an operand beyond one binding
// window, accumulated slab after slab; the bias comes with the last).
override ACC: bool = false;

// TM x TN (8 x 8): the register tile of tile.wgsl, declared by the prelude.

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
    // Channel slabs (operands beyond one binding window): x and out hold input channels
    // c0 .. c0 + c and output channels o0 .. o0 + o of a weight with cw input channels.
    cw: u32,
    c0: u32,
    o0: u32,
    _p0: u32,
}

@group(0) @binding(0) var<storage, read> x: array<f32>;
@group(0) @binding(1) var<storage, read> wt: array<u32>;
@group(0) @binding(2) var<storage, read> bias: array<f32>;
@group(0) @binding(3) var<storage, read_write> out: array<f32>;
@group(0) @binding(4) var<uniform> p: Params;
// The same buffer as x, for aligned vec4 loads (X4).
@group(0) @binding(5) var<storage, read> x4: array<vec4<f32>>;
// ROW3 and S2: the blocked weights (f32 as bits, or f16 / bf16 pairs).
@group(0) @binding(6) var<storage, read> wp: array<vec4<u32>>;

// The 8 output channels' weights of one tap (channels 0-3 in a, 4-7 in b).
struct Tap {
    a: vec4<f32>,
    b: vec4<f32>,
}

// Weight row offsets of the 8 output channels (generic path), and the 8 channels' weights at
// one k: w8(rows, wm, k) in the entry files reads them at `rows`, or (subgroups) has lane j
// read its row wm and broadcast it.
struct WRows {
    r0: u32,
    r1: u32,
    r2: u32,
    r3: u32,
    r4: u32,
    r5: u32,
    r6: u32,
    r7: u32,
}

struct W8 {
    a: vec4<f32>,
    b: vec4<f32>,
}

// The 9 taps of one input channel (k = ky * 3 + kx), see taps9 in the entry files.
struct Taps9 {
    t0: Tap,
    t1: Tap,
    t2: Tap,
    t3: Tap,
    t4: Tap,
    t5: Tap,
    t6: Tap,
    t7: Tap,
    t8: Tap,
}

// Tap `t` (= (ob * C + c) * 9 + k) of the blocked weights.
fn load_tap(t: u32) -> Tap {
    if (WP_DTYPE == DTYPE_F32) {
        return Tap(bitcast<vec4<f32>>(wp[2u * t]), bitcast<vec4<f32>>(wp[2u * t + 1u]));
    }
    return unpack_tap(wp[t]);
}

// One tap of f16 / bf16 weights (WP_DTYPE DTYPE_F16 / DTYPE_BF16) from its packed word quad.
fn unpack_tap(q: vec4<u32>) -> Tap {
    if (WP_DTYPE == DTYPE_F16) {
        return Tap(
            vec4<f32>(unpack2x16float(q.x), unpack2x16float(q.y)),
            vec4<f32>(unpack2x16float(q.z), unpack2x16float(q.w)),
        );
    }
    let lo = bitcast<vec4<f32>>(q << vec4<u32>(16u));
    let hi = bitcast<vec4<f32>>(q & vec4<u32>(0xffff0000u));
    return Tap(vec4<f32>(lo.x, hi.x, lo.y, hi.y), vec4<f32>(lo.z, hi.z, lo.w, hi.w));
}

fn load_w(i: u32) -> f32 {
    if (W_DTYPE == DTYPE_F32) {
        return bitcast<f32>(wt[i]);
    }
    let word = wt[i >> 1u];
    let h = select(word & 0xffffu, word >> 16u, (i & 1u) == 1u);
    if (W_DTYPE == DTYPE_F16) {
        return unpack2x16float(h).x;
    }
    return bitcast<f32>(h << 16u);
}

// Input value at (plane base, iy, ix), zero outside the image.
fn load_x(base: u32, iy: i32, ix: i32) -> f32 {
    let ok = iy >= 0 && iy < i32(p.h) && ix >= 0 && ix < i32(p.w);
    let v = x[base + u32(clamp(iy, 0, i32(p.h) - 1)) * p.w + u32(clamp(ix, 0, i32(p.w) - 1))];
    return select(0.0, v, ok);
}

// The tile channels a ROW3 / S2 slab discards (see store).
fn chan_shift() -> u32 {
    return select(0u, p.o0 % TM, ROW3 || S2);
}

// How many of tile channels m0 .. m0 + 7 can be stored (the rest are past O), as a loop bound
// that is not a constant: the tile stores loop over rows (tile_row) with one copy of the
// store's epilogue, where eight unrolled copies were most of each variant's LLVM compile time
// on llvmpipe.
fn tile_rows_in(m0: u32) -> u32 {
    let end = p.o + chan_shift();
    return select(0u, min(TM, end - m0), m0 < end);
}

// Output (channel o, flat pixel index pix of image bi), masked to the real ones.
// ROW3 and S2 tiles start on the weight's blocks of 8: a slab starting at o0 inside one shifts
// its channels by o0 % 8 (the tile channels before it are discarded).
fn store(ot: u32, bi: u32, pix: u32, ok: bool, v: f32) {
    let sh = chan_shift();
    let o = ot - sh;
    if (ok && ot >= sh && o < p.o) {
        var r = v;
        if (HAS_BIAS) {
            r += bias[p.o0 + o];
        }
        let i = (bi * p.o + o) * p.ho * p.wo + pix;
        if (ACC) {
            r += out[i];
        }
        out[i] = r;
    }
}

// Packs the weight for ROW3 into `out` (see above; rows past O are clamped copies). One
// invocation per (r, k) of a (c, ob) pair: workgroup (1, c, ob), no index divisions.
@compute @workgroup_size(72)
fn pack_w3(@builtin(local_invocation_index) i: u32, @builtin(workgroup_id) wid: vec3<u32>) {
    let r = i % 8u;
    let k = i / 8u;
    let ci = wid.y;
    let ob = wid.z;
    out[(ob * p.c + ci) * 72u + i] = load_w((min(ob * 8u + r, p.o - 1u) * p.c + ci) * 9u + k);
}

// Where a ROW3 tile's 10 inputs of one row (columns ox0 - 1 .. ox0 + 8) are for X4: one scalar
// (l), two aligned vec4s (m, h) and one scalar (r), offsets clamped into the row, and whether
// each is inside it.
struct Cols10 {
    om: u32,
    oh: u32,
    ol: u32,
    orr: u32,
    okm: bool,
    okh: bool,
    okl: bool,
    okr: bool,
}

// The 10 inputs of one ROW3 tile in one input row: columns ix0 .. ix0 + 9 of row iy of the
// plane at `base` (`rb` that row's clamped offset, `ok` whether iy is inside the image).
struct Row10 {
    x0: f32,
    x1: f32,
    x2: f32,
    x3: f32,
    x4: f32,
    x5: f32,
    x6: f32,
    x7: f32,
    x8: f32,
    x9: f32,
}

fn load_row10(base: u32, rb: u32, ok: bool, iy: i32, ix0: i32, c: Cols10) -> Row10 {
    if (X4) {
        let m = select(vec4<f32>(0.0), x4[(rb + c.om) >> 2u], ok && c.okm);
        let h = select(vec4<f32>(0.0), x4[(rb + c.oh) >> 2u], ok && c.okh);
        let l = select(0.0, x[rb + c.ol], ok && c.okl);
        let r = select(0.0, x[rb + c.orr], ok && c.okr);
        return Row10(l, m.x, m.y, m.z, m.w, h.x, h.y, h.z, h.w, r);
    }
    return Row10(
        load_x(base, iy, ix0 + 0),
        load_x(base, iy, ix0 + 1),
        load_x(base, iy, ix0 + 2),
        load_x(base, iy, ix0 + 3),
        load_x(base, iy, ix0 + 4),
        load_x(base, iy, ix0 + 5),
        load_x(base, iy, ix0 + 6),
        load_x(base, iy, ix0 + 7),
        load_x(base, iy, ix0 + 8),
        load_x(base, iy, ix0 + 9),
    );
}

// The tile += one kernel row: its three taps (kernel columns 0, 1, 2) times the tile's 8
// pixels' inputs shifted by the column.
fn row3_fma(t: Tile, r: Row10, t0: Tap, t1: Tap, t2: Tap) -> Tile {
    let xl0 = vec4<f32>(r.x0, r.x1, r.x2, r.x3);
    let xh0 = vec4<f32>(r.x4, r.x5, r.x6, r.x7);
    let xl1 = vec4<f32>(r.x1, r.x2, r.x3, r.x4);
    let xh1 = vec4<f32>(r.x5, r.x6, r.x7, r.x8);
    let xl2 = vec4<f32>(r.x2, r.x3, r.x4, r.x5);
    let xh2 = vec4<f32>(r.x6, r.x7, r.x8, r.x9);
    let a0 = tile_fma(t, splat8(t0.a, t0.b), xl0, xh0);
    let a1 = tile_fma(a0, splat8(t1.a, t1.b), xl1, xh1);
    return tile_fma(a1, splat8(t2.a, t2.b), xl2, xh2);
}

// The 17 inputs of one S2 tile in one input row: columns ix0 .. ix0 + 16 of row iy of the
// plane at `base` (output columns ox0 .. ox0 + 7 at stride 2; ix0 = 2 ox0 - pl).
struct Row17 {
    x0: f32,
    x1: f32,
    x2: f32,
    x3: f32,
    x4: f32,
    x5: f32,
    x6: f32,
    x7: f32,
    x8: f32,
    x9: f32,
    x10: f32,
    x11: f32,
    x12: f32,
    x13: f32,
    x14: f32,
    x15: f32,
    x16: f32,
}

// With X4 (left padding 0, so ix0 = 2 ox0 is a multiple of 16): four aligned vec4s and one
// scalar of the row at clamped offset `rb` (`ok`: the row is inside the image), each masked
// to the columns inside it; else 17 scalar loads.
fn load_row17(base: u32, rb: u32, ok: bool, iy: i32, ix0: i32) -> Row17 {
    if (X4) {
        let W = p.w;
        let c = u32(ix0);
        let v0 = select(vec4<f32>(0.0), x4[(rb + min(c, W - 4u)) >> 2u], ok && c < W);
        let v1 = select(vec4<f32>(0.0), x4[(rb + min(c + 4u, W - 4u)) >> 2u], ok && c + 4u < W);
        let v2 = select(vec4<f32>(0.0), x4[(rb + min(c + 8u, W - 4u)) >> 2u], ok && c + 8u < W);
        let v3 = select(vec4<f32>(0.0), x4[(rb + min(c + 12u, W - 4u)) >> 2u], ok && c + 12u < W);
        let e = select(0.0, x[rb + min(c + 16u, W - 1u)], ok && c + 16u < W);
        return Row17(
            v0.x, v0.y, v0.z, v0.w, v1.x, v1.y, v1.z, v1.w,
            v2.x, v2.y, v2.z, v2.w, v3.x, v3.y, v3.z, v3.w, e,
        );
    }
    return Row17(
        load_x(base, iy, ix0 + 0),
        load_x(base, iy, ix0 + 1),
        load_x(base, iy, ix0 + 2),
        load_x(base, iy, ix0 + 3),
        load_x(base, iy, ix0 + 4),
        load_x(base, iy, ix0 + 5),
        load_x(base, iy, ix0 + 6),
        load_x(base, iy, ix0 + 7),
        load_x(base, iy, ix0 + 8),
        load_x(base, iy, ix0 + 9),
        load_x(base, iy, ix0 + 10),
        load_x(base, iy, ix0 + 11),
        load_x(base, iy, ix0 + 12),
        load_x(base, iy, ix0 + 13),
        load_x(base, iy, ix0 + 14),
        load_x(base, iy, ix0 + 15),
        load_x(base, iy, ix0 + 16),
    );
}

// The S2 tile += one kernel row: kernel column kx takes the inputs 2j + kx of the 8 pixels j.
fn row3s2_fma(t: Tile, r: Row17, t0: Tap, t1: Tap, t2: Tap) -> Tile {
    let a0 = tile_fma(t, splat8(t0.a, t0.b), vec4<f32>(r.x0, r.x2, r.x4, r.x6), vec4<f32>(r.x8, r.x10, r.x12, r.x14));
    let a1 = tile_fma(a0, splat8(t1.a, t1.b), vec4<f32>(r.x1, r.x3, r.x5, r.x7), vec4<f32>(r.x9, r.x11, r.x13, r.x15));
    return tile_fma(a1, splat8(t2.a, t2.b), vec4<f32>(r.x2, r.x4, r.x6, r.x8), vec4<f32>(r.x10, r.x12, r.x14, r.x16));
}

// Stores tile row m of a ROW3 tile: pixels pix .. pix + 7 of output row (bi, oy), columns
// ox0 .. ox0 + 7, masked to the real ones (`ok`: the row is).
fn store_row3(m: u32, bi: u32, pix: u32, ok: bool, ox0: u32, lo: vec4<f32>, hi: vec4<f32>) {
    for (var j = 0u; j < 4u; j++) {
        store(m, bi, pix + j, ok && ox0 + j < p.wo, lo[j]);
        store(m, bi, pix + 4u + j, ok && ox0 + 4u + j < p.wo, hi[j]);
    }
}

// Stores tile row m of a generic tile: flat pixels n0 .. n0 + 7 of N = B * Ho * Wo.
fn store_pixels(m: u32, n0: u32, lo: vec4<f32>, hi: vec4<f32>) {
    let HWo = p.ho * p.wo;
    let N = p.batch * HWo;
    for (var j = 0u; j < 4u; j++) {
        let ga = n0 + j;
        let gb = n0 + 4u + j;
        store(m, ga / HWo, ga % HWo, ga < N, lo[j]);
        store(m, gb / HWo, gb % HWo, gb < N, hi[j]);
    }
}

// Stores a ROW3 / S2 tile: its 8 channels m0 .. m0 + 7 at pixels pix .. pix + 7 of output row
// (bi, oy), columns ox0 .. ox0 + 7.
fn store_tile_row3(acc: Tile, m0: u32, bi: u32, pix: u32, ok: bool, ox0: u32) {
    for (var j = 0u; j < tile_rows_in(m0); j++) {
        let r = tile_row(acc, j);
        store_row3(m0 + j, bi, pix, ok, ox0, r.lo, r.hi);
    }
}

// Stores a generic / PIX8 tile: its 8 channels m0 .. m0 + 7 at flat pixels n0 .. n0 + 7.
fn store_tile_pixels(acc: Tile, m0: u32, n0: u32) {
    for (var j = 0u; j < tile_rows_in(m0); j++) {
        let r = tile_row(acc, j);
        store_pixels(m0 + j, n0, r.lo, r.hi);
    }
}

// The tile of invocation (lx, ly) of workgroup wid; `lane` is passed on to taps9.
fn conv2d_main(lx: u32, ly: u32, wid: vec3<u32>, lane: u32) {
    let M = p.o;
    let C = p.c;
    let KK = p.kh * p.kw;
    // weight rows o0 + m (cw * KK long) from column c0 * KK
    let K = p.cw * KK;
    let k0 = p.c0 * KK;
    let HW = p.h * p.w;
    let m0 = (wid.y * WG_Y + ly) * TM;
    let t = wid.x * WG_X + lx;
    let wr0 = (p.o0 + min(m0 + 0u, M - 1u)) * K + k0;
    let wr1 = (p.o0 + min(m0 + 1u, M - 1u)) * K + k0;
    let wr2 = (p.o0 + min(m0 + 2u, M - 1u)) * K + k0;
    let wr3 = (p.o0 + min(m0 + 3u, M - 1u)) * K + k0;
    let wr4 = (p.o0 + min(m0 + 4u, M - 1u)) * K + k0;
    let wr5 = (p.o0 + min(m0 + 5u, M - 1u)) * K + k0;
    let wr6 = (p.o0 + min(m0 + 6u, M - 1u)) * K + k0;
    let wr7 = (p.o0 + min(m0 + 7u, M - 1u)) * K + k0;
    let wrs = WRows(wr0, wr1, wr2, wr3, wr4, wr5, wr6, wr7);
    // The weight row a subgroup lane loads for the others (conv2d_subgroup.wgsl).
    let wm = (p.o0 + min(m0 + (lane & 7u), M - 1u)) * K + k0;
    var acc = Tile();
    if (S2) {
        // Tile t: output row `row` (over batch * Ho), columns ox0 .. ox0 + 7, reading input rows
        // 2 oy - pt + ky and columns 2 ox0 - pl .. + 16.
        let tpr = (p.wo + TN - 1u) / TN;
        let row = t / tpr;
        let ox0 = (t % tpr) * TN;
        let bi = min(row / p.ho, p.batch - 1u);
        let oy = row % p.ho;
        let ix0 = i32(2u * ox0) - i32(p.pad_left);
        let tb = (p.o0 / TM + wid.y * WG_Y + ly) * p.cw * 9u + p.c0 * 9u;
        let iy0 = i32(2u * oy) - i32(p.pad_top);
        let ok0 = iy0 >= 0 && iy0 < i32(p.h);
        let ry0 = u32(clamp(iy0, 0, i32(p.h) - 1)) * p.w;
        let iy1 = iy0 + 1;
        let ok1 = iy1 >= 0 && iy1 < i32(p.h);
        let ry1 = u32(clamp(iy1, 0, i32(p.h) - 1)) * p.w;
        let iy2 = iy0 + 2;
        let ok2 = iy2 >= 0 && iy2 < i32(p.h);
        let ry2 = u32(clamp(iy2, 0, i32(p.h) - 1)) * p.w;
        for (var ci = 0u; ci < C; ci++) {
            let base = (bi * C + ci) * HW;
            let w9 = taps9(tb + ci * 9u, lane);
            acc = row3s2_fma(acc, load_row17(base, base + ry0, ok0, iy0, ix0), w9.t0, w9.t1, w9.t2);
            acc = row3s2_fma(acc, load_row17(base, base + ry1, ok1, iy1, ix0), w9.t3, w9.t4, w9.t5);
            acc = row3s2_fma(acc, load_row17(base, base + ry2, ok2, iy2, ix0), w9.t6, w9.t7, w9.t8);
        }
        let ok = row < p.batch * p.ho;
        let pix = oy * p.wo + ox0;
        store_tile_row3(acc, m0, bi, pix, ok, ox0);
        return;
    }
    if (ROW3) {
        // Tile t: output row `row` (over batch * Ho), columns ox0 .. ox0 + 7.
        let tpr = (p.wo + TN - 1u) / TN;
        let row = t / tpr;
        let ox0 = (t % tpr) * TN;
        let bi = min(row / p.ho, p.batch - 1u);
        let oy = row % p.ho;
        let ix0 = i32(ox0) - i32(p.pad_left);
        let tb = (p.o0 / TM + wid.y * WG_Y + ly) * p.cw * 9u + p.c0 * 9u;
        let W = p.w;
        // X4: inputs ox0 - 1 (l), ox0 .. ox0 + 7 (two vec4 m, h), ox0 + 8 (r)
        let okm = ox0 < W;
        let okh = ox0 + 4u < W;
        let okl = ox0 >= 1u && ox0 - 1u < W;
        let okr = ox0 + 8u < W;
        let om = min(ox0, W - 4u);
        let oh = min(ox0 + 4u, W - 4u);
        let ol = min(max(ox0, 1u) - 1u, W - 1u);
        let orr = min(ox0 + 8u, W - 1u);
        let iy0 = i32(oy + 0u) - i32(p.pad_top);
        let ok0 = iy0 >= 0 && iy0 < i32(p.h);
        let ry0 = u32(clamp(iy0, 0, i32(p.h) - 1)) * W;
        let iy1 = i32(oy + 1u) - i32(p.pad_top);
        let ok1 = iy1 >= 0 && iy1 < i32(p.h);
        let ry1 = u32(clamp(iy1, 0, i32(p.h) - 1)) * W;
        let iy2 = i32(oy + 2u) - i32(p.pad_top);
        let ok2 = iy2 >= 0 && iy2 < i32(p.h);
        let ry2 = u32(clamp(iy2, 0, i32(p.h) - 1)) * W;
        let cols = Cols10(om, oh, ol, orr, okm, okh, okl, okr);
        // The three kernel rows are three calls on purpose: as a `for ky` loop llvmpipe keeps the
        // loop, and the 3x3 convs measured 10-30% slower (tc3r-bench --ops-only --quick).
        for (var ci = 0u; ci < C; ci++) {
            let base = (bi * C + ci) * HW;
            let w9 = taps9(tb + ci * 9u, lane);
            acc = row3_fma(acc, load_row10(base, base + ry0, ok0, iy0, ix0, cols), w9.t0, w9.t1, w9.t2);
            acc = row3_fma(acc, load_row10(base, base + ry1, ok1, iy1, ix0, cols), w9.t3, w9.t4, w9.t5);
            acc = row3_fma(acc, load_row10(base, base + ry2, ok2, iy2, ix0, cols), w9.t6, w9.t7, w9.t8);
        }
        let ok = row < p.batch * p.ho;
        let pix = oy * p.wo + ox0;
        store_tile_row3(acc, m0, bi, pix, ok, ox0);
        return;
    }
    // Pixels n0 .. n0 + 7 of N = B * Ho * Wo (clamped for loading).
    let HWo = p.ho * p.wo;
    let N = p.batch * HWo;
    let n0 = t * TN;
    if (PIX8) {
        // One image's pixels pix .. pix + 7 (HWo % 8 == 0, so never across images), the input
        // at the same pixels (1x1, stride 1, no padding: HW == HWo): two aligned vec4 per channel.
        let g = min(n0, N - TN);
        let xb = (g / HWo) * C * HW + g % HWo;
        for (var ci = 0u; ci < C; ci++) {
            let wq = w8(wrs, wm, ci);
            let i = (xb + ci * HW) >> 2u;
            acc = tile_fma(acc, splat8(wq.a, wq.b), x4[i], x4[i + 1u]);
        }
        store_tile_pixels(acc, m0, n0);
        return;
    }
    let g0 = min(n0 + 0u, N - 1u);
    let b0 = (g0 / HWo) * C * HW;
    let y0 = i32(((g0 % HWo) / p.wo) * p.stride) - i32(p.pad_top);
    let z0 = i32(((g0 % HWo) % p.wo) * p.stride) - i32(p.pad_left);
    let g1 = min(n0 + 1u, N - 1u);
    let b1 = (g1 / HWo) * C * HW;
    let y1 = i32(((g1 % HWo) / p.wo) * p.stride) - i32(p.pad_top);
    let z1 = i32(((g1 % HWo) % p.wo) * p.stride) - i32(p.pad_left);
    let g2 = min(n0 + 2u, N - 1u);
    let b2 = (g2 / HWo) * C * HW;
    let y2 = i32(((g2 % HWo) / p.wo) * p.stride) - i32(p.pad_top);
    let z2 = i32(((g2 % HWo) % p.wo) * p.stride) - i32(p.pad_left);
    let g3 = min(n0 + 3u, N - 1u);
    let b3 = (g3 / HWo) * C * HW;
    let y3 = i32(((g3 % HWo) / p.wo) * p.stride) - i32(p.pad_top);
    let z3 = i32(((g3 % HWo) % p.wo) * p.stride) - i32(p.pad_left);
    let g4 = min(n0 + 4u, N - 1u);
    let b4 = (g4 / HWo) * C * HW;
    let y4 = i32(((g4 % HWo) / p.wo) * p.stride) - i32(p.pad_top);
    let z4 = i32(((g4 % HWo) % p.wo) * p.stride) - i32(p.pad_left);
    let g5 = min(n0 + 5u, N - 1u);
    let b5 = (g5 / HWo) * C * HW;
    let y5 = i32(((g5 % HWo) / p.wo) * p.stride) - i32(p.pad_top);
    let z5 = i32(((g5 % HWo) % p.wo) * p.stride) - i32(p.pad_left);
    let g6 = min(n0 + 6u, N - 1u);
    let b6 = (g6 / HWo) * C * HW;
    let y6 = i32(((g6 % HWo) / p.wo) * p.stride) - i32(p.pad_top);
    let z6 = i32(((g6 % HWo) % p.wo) * p.stride) - i32(p.pad_left);
    let g7 = min(n0 + 7u, N - 1u);
    let b7 = (g7 / HWo) * C * HW;
    let y7 = i32(((g7 % HWo) / p.wo) * p.stride) - i32(p.pad_top);
    let z7 = i32(((g7 % HWo) % p.wo) * p.stride) - i32(p.pad_left);
    for (var ci = 0u; ci < C; ci++) {
        let plane = ci * HW;
        for (var ky = 0u; ky < p.kh; ky++) {
            for (var kx = 0u; kx < p.kw; kx++) {
                let k = (ci * p.kh + ky) * p.kw + kx;
                let dy = i32(ky);
                let dx = i32(kx);
                let wq = w8(wrs, wm, k);
                let xl = vec4<f32>(load_x(b0 + plane, y0 + dy, z0 + dx), load_x(b1 + plane, y1 + dy, z1 + dx), load_x(b2 + plane, y2 + dy, z2 + dx), load_x(b3 + plane, y3 + dy, z3 + dx));
                let xh = vec4<f32>(load_x(b4 + plane, y4 + dy, z4 + dx), load_x(b5 + plane, y5 + dy, z5 + dx), load_x(b6 + plane, y6 + dy, z6 + dx), load_x(b7 + plane, y7 + dy, z7 + dx));
                acc = tile_fma(acc, splat8(wq.a, wq.b), xl, xh);
            }
        }
    }
    store_tile_pixels(acc, m0, n0);
}
