// Reductions over the channel axis of x [B, C, P] (P = H * W), one thread per (b, p):
// adjacent threads read adjacent pixels of the same channel.
// channel_rms_norm: x / max(||x||_C, 1e-12) * sqrt(C) * gamma[c], then SiLU when SILU.
// channel_mean: mean over C -> [B, P].

override WG: u32 = 256u;
override SILU: bool = false;

struct Params {
    b: u32,
    c: u32,
    p: u32,
    _p0: u32,
}

@group(0) @binding(0) var<storage, read> x: array<f32>;
@group(0) @binding(1) var<storage, read> gamma: array<f32>;
@group(0) @binding(2) var<storage, read_write> out: array<f32>;
@group(0) @binding(3) var<uniform> p: Params;

@compute @workgroup_size(WG)
fn channel_rms_norm(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let i = gid.x + gid.y * nwg.x * WG;
    if (i >= p.b * p.p) {
        return;
    }
    let bi = i / p.p;
    let pi = i % p.p;
    let base = bi * p.c * p.p + pi;
    var s = 0.0;
    for (var c = 0u; c < p.c; c++) {
        let v = x[base + c * p.p];
        s += v * v;
    }
    let inv = sqrt(f32(p.c)) / max(sqrt(s), 1e-12);
    for (var c = 0u; c < p.c; c++) {
        var y = x[base + c * p.p] * inv * gamma[c];
        if (SILU) {
            y = y / (1.0 + exp(-y));
        }
        out[base + c * p.p] = y;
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
    for (var c = 0u; c < p.c; c++) {
        s += x[base + c * p.p];
    }
    out[i] = s / f32(p.c);
}
