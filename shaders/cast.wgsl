// f32 -> packed half (f16 or bf16, round to nearest even): word i of `out` holds elements 2i
// (low half) and 2i+1 (high half), the layout of every f16/bf16 tensor. One thread per word.
// Used to store merged LoRA weights in the base weight's dtype.

override WG: u32 = 256u;
override DTYPE: u32 = 2u; // 1 f16, 2 bf16

struct Params {
    n: u32, // elements
    _p0: u32,
    _p1: u32,
    _p2: u32,
}

@group(0) @binding(0) var<storage, read> x: array<f32>;
@group(0) @binding(1) var<storage, read_write> out: array<u32>;
@group(0) @binding(2) var<uniform> p: Params;

fn to_bf16(v: f32) -> u32 {
    let b = bitcast<u32>(v);
    if ((b & 0x7f800000u) == 0x7f800000u && (b & 0x007fffffu) != 0u) {
        return (b >> 16u) | 0x40u; // quiet NaN
    }
    return (b + 0x7fffu + ((b >> 16u) & 1u)) >> 16u;
}

fn to_half(v: f32) -> u32 {
    if (DTYPE == 1u) {
        return pack2x16float(vec2<f32>(v, 0.0)) & 0xffffu;
    }
    return to_bf16(v);
}

@compute @workgroup_size(WG)
fn cast_half(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let i = gid.x + gid.y * nwg.x * WG;
    let e = 2u * i;
    if (e >= p.n) {
        return;
    }
    var hi = 0u;
    if (e + 1u < p.n) {
        hi = to_half(x[e + 1u]);
    }
    out[i] = to_half(x[e]) | (hi << 16u);
}
