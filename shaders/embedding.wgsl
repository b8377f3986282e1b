// The sinusoidal timestep embedding of the DiT: out [2 half] with out[i] = cos(t f_i) and
// out[i + half] = sin(t f_i), f_i = 10000^(-i / half), one thread per i < half.

override WG: u32 = 256u;

struct Params {
    half: u32,
    t: f32, // timestep
    _p0: u32,
    _p1: u32,
}

@group(0) @binding(0) var<storage, read_write> out: array<f32>;
@group(0) @binding(1) var<uniform> p: Params;

@compute @workgroup_size(WG)
fn timestep_embedding(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let i = gid.x + gid.y * nwg.x * WG;
    if (i >= p.half) {
        return;
    }
    let f = exp(-log(10000.0) * f32(i) / f32(p.half));
    let a = p.t * f;
    out[i] = cos(a);
    out[i + p.half] = sin(a);
}
