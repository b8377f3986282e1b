// Generic strided copy of up to 8 axes (32-bit elements): for every index (i_0, .., i_{n-1})
// of the copy shape, dst[out_off + sum i_a * out_stride_a] = src[in_off + sum i_a * in_stride_a].
// Permute, slice, concat, patchify and unpatchify are all this.

override WG: u32 = 256u;

struct Params {
    numel: u32,
    ndim: u32,
    in_off: u32,
    out_off: u32,
    shape: array<vec4<u32>, 2>,
    in_stride: array<vec4<u32>, 2>,
    out_stride: array<vec4<u32>, 2>,
}

@group(0) @binding(0) var<storage, read> src: array<u32>;
@group(0) @binding(1) var<storage, read_write> dst: array<u32>;
@group(0) @binding(2) var<uniform> p: Params;

@compute @workgroup_size(WG)
fn strided_copy(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let idx = gid.x + gid.y * nwg.x * WG;
    if (idx >= p.numel) {
        return;
    }
    var rem = idx;
    var si = p.in_off;
    var di = p.out_off;
    for (var a = i32(p.ndim) - 1; a >= 0; a--) {
        let v = u32(a) / 4u;
        let c = u32(a) % 4u;
        let n = p.shape[v][c];
        let ia = rem % n;
        rem = rem / n;
        si += ia * p.in_stride[v][c];
        di += ia * p.out_stride[v][c];
    }
    dst[di] = src[si];
}
