// resize_bilinear: bilinear resize with aligned corners of x [P, hi, wi] (P = B * C planes, f32)
// to [P, ho, wo], one invocation per output value. Output row y samples src = y * sy with
// sy = (hi - 1) / (ho - 1) (0 when ho = 1, computed on the host in f32 as PyTorch does), between
// rows floor(src) and min(floor(src) + 1, hi - 1); likewise columns. The value is the row blend
// of the two column blends, in PyTorch's order. A dispatch covers a range of whole planes.

override WG: u32 = 256u;

struct Params {
    n: u32,      // outputs of this dispatch (whole planes)
    hi: u32,
    wi: u32,
    ho: u32,
    wo: u32,
    sy: f32,
    sx: f32,
    _p0: u32,
}

@group(0) @binding(0) var<storage, read> x: array<f32>;
@group(0) @binding(1) var<storage, read_write> out: array<f32>;
@group(0) @binding(2) var<uniform> p: Params;

@compute @workgroup_size(WG)
fn resize_bilinear(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let idx = gid.x + gid.y * nwg.x * WG;
    if (idx >= p.n) {
        return;
    }
    let ox = idx % p.wo;
    let oy = (idx / p.wo) % p.ho;
    let plane = idx / (p.wo * p.ho);
    let ry = p.sy * f32(oy);
    let rx = p.sx * f32(ox);
    let y0 = min(u32(floor(ry)), p.hi - 1u);
    let x0 = min(u32(floor(rx)), p.wi - 1u);
    let fy = clamp(ry - f32(y0), 0.0, 1.0);
    let fx = clamp(rx - f32(x0), 0.0, 1.0);
    let y1 = min(y0 + 1u, p.hi - 1u);
    let x1 = min(x0 + 1u, p.wi - 1u);
    let base = plane * p.hi * p.wi;
    let top = x[base + y0 * p.wi + x0] * (1.0 - fx) + x[base + y0 * p.wi + x1] * fx;
    let bot = x[base + y1 * p.wi + x0] * (1.0 - fx) + x[base + y1 * p.wi + x1] * fx;
    out[idx] = top * (1.0 - fy) + bot * fy;
}
