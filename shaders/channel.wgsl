// Reductions over the channel axis of x [B, C, P] (P = H * W), one thread per (b, p):
// adjacent threads read adjacent pixels of the same channel. With V4 (P % 4 == 0) a
// channel_rms_norm thread takes 4 adjacent pixels as one vec4 (llvmpipe runs each load as a
// loop over its SIMD lanes, so a vec4 load costs about what a scalar one does).
// channel_rms_norm: x / max(||x||_C, 1e-12) * sqrt(C) * gamma[c], then SiLU when SILU.
// channel_mean: mean over C -> [B, P].

override WG: u32 = 256u;
override SILU: bool = false;
override V4: bool = false;
// Channel slabs of an image beyond one binding window (x holds channels c0 .. c0 + c of
// ctot): channel_mean adds to the partial sums in out (ACC) and divides only at the last slab
// (not PARTIAL); channel_sumsq accumulates the sums of squares per pixel (ACC: onto those in
// out), channel_apply normalizes a slab with them.
override ACC: bool = false;
override PARTIAL: bool = false;

struct Params {
    b: u32,
    c: u32,
    p: u32,
    _p0: u32,
    ctot: u32,
    c0: u32,
    _p1: u32,
    _p2: u32,
}

@group(0) @binding(0) var<storage, read> x: array<vec4<f32>>;
@group(0) @binding(1) var<storage, read> gamma: array<f32>;
@group(0) @binding(2) var<storage, read_write> out: array<vec4<f32>>;

fn xs(i: u32) -> f32 {
    return x[i >> 2u][i & 3u];
}

fn silu4(y: vec4<f32>) -> vec4<f32> {
    if (SILU) {
        return y / (1.0 + exp(-y));
    }
    return y;
}
@group(0) @binding(3) var<uniform> p: Params;
// channel_apply: the sums of squares of each pixel.
@group(0) @binding(4) var<storage, read> sums: array<vec4<f32>>;

@compute @workgroup_size(WG)
fn channel_rms_norm(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let i = gid.x + gid.y * nwg.x * WG;
    if (V4) {
        // Pixels 4i .. 4i + 3 of one image (P % 4 == 0), in vec4 units.
        let p4 = p.p / 4u;
        if (i >= p.b * p4) {
            return;
        }
        let base = (i / p4) * p.c * p4 + i % p4;
        var s = vec4<f32>(0.0);
        for (var c = 0u; c < p.c; c++) {
            let v = x[base + c * p4];
            s = fma(v, v, s);
        }
        let inv = sqrt(f32(p.c)) / max(sqrt(s), vec4<f32>(1e-12));
        for (var c = 0u; c < p.c; c++) {
            out[base + c * p4] = silu4(x[base + c * p4] * inv * gamma[c]);
        }
        return;
    }
    if (i >= p.b * p.p) {
        return;
    }
    let bi = i / p.p;
    let pi = i % p.p;
    let base = bi * p.c * p.p + pi;
    var s = 0.0;
    for (var c = 0u; c < p.c; c++) {
        let v = xs(base + c * p.p);
        s += v * v;
    }
    let inv = sqrt(f32(p.c)) / max(sqrt(s), 1e-12);
    for (var c = 0u; c < p.c; c++) {
        var y = xs(base + c * p.p) * inv * gamma[c];
        if (SILU) {
            y = y / (1.0 + exp(-y));
        }
        let j = base + c * p.p;
        out[j >> 2u][j & 3u] = y;
    }
}

@compute @workgroup_size(WG)
fn channel_mean(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let i = gid.x + gid.y * nwg.x * WG;
    if (i >= p.b * p.p) {
        return;
    }
    let bi = i / p.p;
    let pi = i % p.p;
    let base = bi * p.c * p.p + pi;
    var s = 0.0;
    if (ACC) {
        s = out[i >> 2u][i & 3u];
    }
    for (var c = 0u; c < p.c; c++) {
        s += xs(base + c * p.p);
    }
    if (PARTIAL) {
        out[i >> 2u][i & 3u] = s;
    } else if (ACC) {
        out[i >> 2u][i & 3u] = s / f32(p.ctot);
    } else {
        out[i >> 2u][i & 3u] = s / f32(p.c);
    }
}

// Sums of squares over the channels of one image's slab x [c, P] into out [P] (ACC: added to
// the sums there, continuing their order).
@compute @workgroup_size(WG)
fn channel_sumsq(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let i = gid.x + gid.y * nwg.x * WG;
    if (V4) {
        if (i >= p.p / 4u) {
            return;
        }
        var s = vec4<f32>(0.0);
        if (ACC) {
            s = out[i];
        }
        for (var c = 0u; c < p.c; c++) {
            let v = x[i + c * (p.p / 4u)];
            s = fma(v, v, s);
        }
        out[i] = s;
        return;
    }
    if (i >= p.p) {
        return;
    }
    var s = 0.0;
    if (ACC) {
        s = out[i >> 2u][i & 3u];
    }
    for (var c = 0u; c < p.c; c++) {
        let v = xs(i + c * p.p);
        s += v * v;
    }
    out[i >> 2u][i & 3u] = s;
}

// channel_rms_norm of one image's slab x [c, P] (channels c0 .. c0 + c of ctot) given the sums
// of squares of all its channels.
@compute @workgroup_size(WG)
fn channel_apply(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let i = gid.x + gid.y * nwg.x * WG;
    if (V4) {
        let p4 = p.p / 4u;
        if (i >= p4) {
            return;
        }
        let s = sums[i];
        let inv = sqrt(f32(p.ctot)) / max(sqrt(s), vec4<f32>(1e-12));
        for (var c = 0u; c < p.c; c++) {
            out[i + c * p4] = silu4(x[i + c * p4] * inv * gamma[p.c0 + c]);
        }
        return;
    }
    if (i >= p.p) {
        return;
    }
    let s = sums[i >> 2u][i & 3u];
    let inv = sqrt(f32(p.ctot)) / max(sqrt(s), 1e-12);
    for (var c = 0u; c < p.c; c++) {
        var y = xs(i + c * p.p) * inv * gamma[p.c0 + c];
        if (SILU) {
            y = y / (1.0 + exp(-y));
        }
        let j = i + c * p.p;
        out[j >> 2u][j & 3u] = y;
    }
}
