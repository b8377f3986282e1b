// rope3d: 3D rotary embedding of x [N, H, d] with positions pos [N, 3] (frame, row, column).
// The head dim splits into parts of m0 = d - 2 (d / 3), m1 = m2 = d / 3; pair (2i, 2i+1) of a
// part of size m rotates by pos * theta^(-2i / m). One thread per pair.
// x and the output are f32, or both f16 (F16: one packed word per pair, rounded to nearest
// even; the rotation is computed in f32).

override WG: u32 = 256u;
override F16: bool = false;

struct Params {
    n: u32,
    h: u32,
    d: u32,
    _p0: u32,
    log2_theta: f32,
    _p1: u32,
    _p2: u32,
    _p3: u32,
}

@group(0) @binding(0) var<storage, read> x: array<u32>;
@group(0) @binding(1) var<storage, read> pos: array<f32>;
@group(0) @binding(2) var<storage, read_write> out: array<u32>;
@group(0) @binding(3) var<uniform> p: Params;

@compute @workgroup_size(WG)
fn rope3d(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let idx = gid.x + gid.y * nwg.x * WG;
    let half = p.d / 2u;
    if (idx >= p.n * p.h * half) {
        return;
    }
    let pair = idx % half;
    let token = idx / (half * p.h);
    let m1 = p.d / 3u;
    let m0 = p.d - 2u * m1;
    var part = 0u;
    var i = pair;
    var m = m0;
    if (2u * pair >= m0 + m1) {
        part = 2u;
        i = pair - (m0 + m1) / 2u;
        m = m1;
    } else if (2u * pair >= m0) {
        part = 1u;
        i = pair - m0 / 2u;
        m = m1;
    }
    let freq = exp2(-f32(2u * i) / f32(m) * p.log2_theta);
    let ang = pos[token * 3u + part] * freq;
    let c = cos(ang);
    let s = sin(ang);
    let base = (idx / half) * p.d + 2u * pair;
    if (F16) {
        let ab = unpack2x16float(x[base >> 1u]);
        out[base >> 1u] = pack_f16x2(ab.x * c - ab.y * s, ab.x * s + ab.y * c);
        return;
    }
    let a = bitcast<f32>(x[base]);
    let b = bitcast<f32>(x[base + 1u]);
    out[base] = bitcast<u32>(a * c - b * s);
    out[base + 1u] = bitcast<u32>(a * s + b * c);
}

// rope2d: 2D rotary embedding (rotate-half form) of x [N, H, d] (f32) with positions pos [N, 2]
// (row, column). Half 0 of the head dim turns with the row, half 1 with the column; within a
// half of m = d / 2, element j < m / 2 pairs with j + m / 2 and both turn by
// pos * theta^(-2j / m). One thread per pair (d / 2 per head); x is f32 (F16 false).
@compute @workgroup_size(WG)
fn rope2d(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let idx = gid.x + gid.y * nwg.x * WG;
    let pairs = p.d / 2u;
    if (idx >= p.n * p.h * pairs) {
        return;
    }
    let m = p.d / 2u;
    let q = m / 2u;
    let pair = idx % pairs;
    let token = idx / (pairs * p.h);
    let part = pair / q;
    let j = pair % q;
    let freq = exp2(-f32(2u * j) / f32(m) * p.log2_theta);
    let ang = pos[token * 2u + part] * freq;
    let c = cos(ang);
    let s = sin(ang);
    let i0 = (idx / pairs) * p.d + part * m + j;
    let i1 = i0 + q;
    let a = bitcast<f32>(x[i0]);
    let b = bitcast<f32>(x[i1]);
    out[i0] = bitcast<u32>(a * c - b * s);
    out[i1] = bitcast<u32>(b * c + a * s);
}
