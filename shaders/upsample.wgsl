// Nearest x2 upsampling: x [R, W] -> out [2R, 2W] with out[2r + dy, 2c + dx] = x[r, c], for
// R = B * C * H rows of an NCHW tensor. One invocation per input value writing its 2 x 2 block
// (the generic strided copy's per-element axis loop made it the VAE decoder's slowest memory
// op). The grid spills into y past 65535 workgroups.

override WG: u32 = 256u;

struct Params {
    n: u32, // input values, R * W
    w: u32,
    _p0: u32,
    _p1: u32,
}

@group(0) @binding(0) var<storage, read> src: array<u32>;
@group(0) @binding(1) var<storage, read_write> dst: array<u32>;
@group(0) @binding(2) var<uniform> p: Params;

@compute @workgroup_size(WG)
fn upsample2(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let idx = gid.x + gid.y * nwg.x * WG;
    if (idx >= p.n) {
        return;
    }
    let w = p.w;
    let c = idx % w;
    let r = idx / w;
    let v = src[idx];
    let o = 4u * r * w + 2u * c;
    dst[o] = v;
    dst[o + 1u] = v;
    dst[o + 2u * w] = v;
    dst[o + 2u * w + 1u] = v;
}
