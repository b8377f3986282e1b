// Row normalizations, one workgroup per row of length d (rows spill into y past 65535), or
// (the `*_rows` entry points, the CPU kernel family's) one invocation per row: on llvmpipe a
// workgroup barrier is a coroutine switch, and the workgroup reduction made 2 log2(WG) + 4 of
// them per row (DA3's QK-norm: 13,840 rows of 64), where a row per invocation sums its row in
// order with none. The rows grid is 1-D (index = gid.x + gid.y * num_workgroups.x * WG).
// layer_norm: two-pass mean / biased variance; MODE NORM_PLAIN, NORM_AFFINE (in1 weight and/or
// in2 bias, flags in the uniform) or NORM_MODULATE: y * (1 + in2) + in1 (in1 = shift, in2 = scale).
// rms_norm: x * rsqrt(mean(x^2) + eps) * in1.
// Activation storage: x is f32 or f16 (X_F16), the output f32 or f16 (OUT_F16, d even: each
// invocation then writes column pairs). Sums are f32 in the same order either way.

override WG: u32 = 256u; // power of two
override MODE: u32 = NORM_PLAIN;
override X_F16: bool = false;
override OUT_F16: bool = false;

struct Params {
    rows: u32,
    d: u32,
    has_w: u32,
    has_b: u32,
    eps: f32,
    _p0: u32,
    _p1: u32,
    _p2: u32,
}

@group(0) @binding(0) var<storage, read> x: array<u32>;
@group(0) @binding(1) var<storage, read> in1: array<f32>;
@group(0) @binding(2) var<storage, read> in2: array<f32>;
@group(0) @binding(3) var<storage, read_write> out: array<u32>;
@group(0) @binding(4) var<uniform> p: Params;

var<workgroup> red: array<f32, WG>;

fn load_x(i: u32) -> f32 {
    if (X_F16) {
        return unpack2x16float(x[i >> 1u])[i & 1u];
    }
    return bitcast<f32>(x[i]);
}

fn reduce_sum(v: f32, lid: u32) -> f32 {
    red[lid] = v;
    workgroupBarrier();
    for (var s = WG / 2u; s > 0u; s = s / 2u) {
        if (lid < s) {
            red[lid] = red[lid] + red[lid + s];
        }
        workgroupBarrier();
    }
    let r = red[0];
    workgroupBarrier();
    return r;
}

// Output column i of the row at `base`.
fn ln_out(base: u32, i: u32, mean: f32, inv: f32) -> f32 {
    var y = (load_x(base + i) - mean) * inv;
    if (MODE == NORM_AFFINE) {
        if (p.has_w != 0u) {
            y = y * in1[i];
        }
        if (p.has_b != 0u) {
            y = y + in2[i];
        }
    } else if (MODE == NORM_MODULATE) {
        y = y * (1.0 + in2[i]) + in1[i];
    }
    return y;
}

@compute @workgroup_size(WG)
fn layer_norm(
    @builtin(local_invocation_index) lid: u32,
    @builtin(workgroup_id) wid: vec3<u32>,
    @builtin(num_workgroups) nwg: vec3<u32>,
) {
    let row = wid.x + wid.y * nwg.x;
    if (row >= p.rows) {
        return;
    }
    let d = p.d;
    let base = row * d;
    var s = 0.0;
    for (var i = lid; i < d; i += WG) {
        s += load_x(base + i);
    }
    let mean = reduce_sum(s, lid) / f32(d);
    var q = 0.0;
    for (var i = lid; i < d; i += WG) {
        let c = load_x(base + i) - mean;
        q += c * c;
    }
    let inv = inverseSqrt(reduce_sum(q, lid) / f32(d) + p.eps);
    if (OUT_F16) {
        for (var i = 2u * lid; i < d; i += 2u * WG) {
            out[(base + i) >> 1u] = pack_f16x2(ln_out(base, i, mean, inv), ln_out(base, i + 1u, mean, inv));
        }
        return;
    }
    for (var i = lid; i < d; i += WG) {
        out[base + i] = bitcast<u32>(ln_out(base, i, mean, inv));
    }
}

@compute @workgroup_size(WG)
fn rms_norm(
    @builtin(local_invocation_index) lid: u32,
    @builtin(workgroup_id) wid: vec3<u32>,
    @builtin(num_workgroups) nwg: vec3<u32>,
) {
    let row = wid.x + wid.y * nwg.x;
    if (row >= p.rows) {
        return;
    }
    let d = p.d;
    let base = row * d;
    var s = 0.0;
    for (var i = lid; i < d; i += WG) {
        let v = load_x(base + i);
        s += v * v;
    }
    let inv = inverseSqrt(reduce_sum(s, lid) / f32(d) + p.eps);
    if (OUT_F16) {
        for (var i = 2u * lid; i < d; i += 2u * WG) {
            out[(base + i) >> 1u] = pack_f16x2(load_x(base + i) * inv * in1[i], load_x(base + i + 1u) * inv * in1[i + 1u]);
        }
        return;
    }
    for (var i = lid; i < d; i += WG) {
        out[base + i] = bitcast<u32>(load_x(base + i) * inv * in1[i]);
    }
}

// The row of invocation gid of a 1-D grid (the `*_rows` entry points).
fn grid_row(gid: vec3<u32>, nwg: vec3<u32>) -> u32 {
    return gid.x + gid.y * nwg.x * WG;
}

@compute @workgroup_size(WG)
fn layer_norm_rows(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let row = grid_row(gid, nwg);
    if (row >= p.rows) {
        return;
    }
    let d = p.d;
    let base = row * d;
    var s = 0.0;
    for (var i = 0u; i < d; i++) {
        s += load_x(base + i);
    }
    let mean = s / f32(d);
    var q = 0.0;
    for (var i = 0u; i < d; i++) {
        let c = load_x(base + i) - mean;
        q += c * c;
    }
    let inv = inverseSqrt(q / f32(d) + p.eps);
    if (OUT_F16) {
        for (var i = 0u; i < d; i += 2u) {
            out[(base + i) >> 1u] = pack_f16x2(ln_out(base, i, mean, inv), ln_out(base, i + 1u, mean, inv));
        }
        return;
    }
    for (var i = 0u; i < d; i++) {
        out[base + i] = bitcast<u32>(ln_out(base, i, mean, inv));
    }
}

@compute @workgroup_size(WG)
fn rms_norm_rows(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let row = grid_row(gid, nwg);
    if (row >= p.rows) {
        return;
    }
    let d = p.d;
    let base = row * d;
    var s = 0.0;
    for (var i = 0u; i < d; i++) {
        let v = load_x(base + i);
        s += v * v;
    }
    let inv = inverseSqrt(s / f32(d) + p.eps);
    if (OUT_F16) {
        for (var i = 0u; i < d; i += 2u) {
            out[(base + i) >> 1u] = pack_f16x2(load_x(base + i) * inv * in1[i], load_x(base + i + 1u) * inv * in1[i + 1u]);
        }
        return;
    }
    for (var i = 0u; i < d; i++) {
        out[base + i] = bitcast<u32>(load_x(base + i) * inv * in1[i]);
    }
}
