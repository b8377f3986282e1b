// Bench-only: the device's own FMA peak. Every invocation runs ITERS rounds of CHAINS x 4
// independent fma chains on registers (no memory traffic in the loop), then writes one value so
// nothing is optimized away. FLOPs = invocations * iters * 8 (vec4 chains) * 4 (unroll) * 4 * 2.

override WG: u32 = 256u;

struct Params {
    iters: u32,
    _p0: u32,
    _p1: u32,
    _p2: u32,
}

@group(0) @binding(0) var<storage, read_write> out: array<vec4<SCALAR>>;
@group(0) @binding(1) var<uniform> p: Params;

@compute @workgroup_size(WG)
fn peak(@builtin(global_invocation_id) gid: vec3<u32>) {
    let s = SCALAR(gid.x & 255u) * SCALAR(0.001);
    let m = vec4<SCALAR>(SCALAR(0.999));
    let c = vec4<SCALAR>(SCALAR(0.001));
    var a0 = vec4<SCALAR>(s, s + SCALAR(0.1), s + SCALAR(0.2), s + SCALAR(0.3));
    var a1 = a0 + c;
    var a2 = a1 + c;
    var a3 = a2 + c;
    var a4 = a3 + c;
    var a5 = a4 + c;
    var a6 = a5 + c;
    var a7 = a6 + c;
    for (var i = 0u; i < p.iters; i++) {
        for (var u = 0u; u < 4u; u++) {
            a0 = fma(a0, m, c);
            a1 = fma(a1, m, c);
            a2 = fma(a2, m, c);
            a3 = fma(a3, m, c);
            a4 = fma(a4, m, c);
            a5 = fma(a5, m, c);
            a6 = fma(a6, m, c);
            a7 = fma(a7, m, c);
        }
    }
    out[gid.x] = a0 + a1 + a2 + a3 + a4 + a5 + a6 + a7;
}
