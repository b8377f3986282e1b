
// ---- conv2d_subgroup.wgsl: the subgroup entry point of conv2d.wgsl (appended to it). ----
// Needs the SUBGROUP feature and a fixed subgroup size S >= 8 with WG_X == S: subgroup `sg` is
// tile row ly = sg (one block of 8 output channels) and its lane is the pixel tile lx, so all
// S lanes use the same weights. The 9 taps of one input channel are 18 vec4s in f32 (lanes
// 0..7 load 0..7 and 8..15, lanes 0 and 1 load 16 and 17) or 9 packed quads in f16 / bf16
// (lanes 0..7 load 0..7, every lane loads 8), and everyone takes them by broadcast; in the
// generic path lane j loads channel j's weight at each k.

fn taps9(t: u32, lane: u32) -> Taps9 {
    let l = lane & 7u;
    if (WP_DTYPE == DTYPE_F32) {
        let v0 = wp[2u * t + l];
        let v1 = wp[2u * t + 8u + l];
        let v2 = wp[2u * t + 16u + (l & 1u)];
        return Taps9(
            Tap(bitcast<vec4<f32>>(subgroupBroadcast(v0, 0u)), bitcast<vec4<f32>>(subgroupBroadcast(v0, 1u))),
            Tap(bitcast<vec4<f32>>(subgroupBroadcast(v0, 2u)), bitcast<vec4<f32>>(subgroupBroadcast(v0, 3u))),
            Tap(bitcast<vec4<f32>>(subgroupBroadcast(v0, 4u)), bitcast<vec4<f32>>(subgroupBroadcast(v0, 5u))),
            Tap(bitcast<vec4<f32>>(subgroupBroadcast(v0, 6u)), bitcast<vec4<f32>>(subgroupBroadcast(v0, 7u))),
            Tap(bitcast<vec4<f32>>(subgroupBroadcast(v1, 0u)), bitcast<vec4<f32>>(subgroupBroadcast(v1, 1u))),
            Tap(bitcast<vec4<f32>>(subgroupBroadcast(v1, 2u)), bitcast<vec4<f32>>(subgroupBroadcast(v1, 3u))),
            Tap(bitcast<vec4<f32>>(subgroupBroadcast(v1, 4u)), bitcast<vec4<f32>>(subgroupBroadcast(v1, 5u))),
            Tap(bitcast<vec4<f32>>(subgroupBroadcast(v1, 6u)), bitcast<vec4<f32>>(subgroupBroadcast(v1, 7u))),
            Tap(bitcast<vec4<f32>>(subgroupBroadcast(v2, 0u)), bitcast<vec4<f32>>(subgroupBroadcast(v2, 1u))),
        );
    }
    let q = wp[t + l];
    return Taps9(
        unpack_tap(subgroupBroadcast(q, 0u)),
        unpack_tap(subgroupBroadcast(q, 1u)),
        unpack_tap(subgroupBroadcast(q, 2u)),
        unpack_tap(subgroupBroadcast(q, 3u)),
        unpack_tap(subgroupBroadcast(q, 4u)),
        unpack_tap(subgroupBroadcast(q, 5u)),
        unpack_tap(subgroupBroadcast(q, 6u)),
        unpack_tap(subgroupBroadcast(q, 7u)),
        unpack_tap(wp[t + 8u]),
    );
}

fn w8(r: WRows, wm: u32, k: u32) -> W8 {
    let v = load_w(wm + k);
    return W8(
        vec4<f32>(subgroupBroadcast(v, 0u), subgroupBroadcast(v, 1u), subgroupBroadcast(v, 2u), subgroupBroadcast(v, 3u)),
        vec4<f32>(subgroupBroadcast(v, 4u), subgroupBroadcast(v, 5u), subgroupBroadcast(v, 6u), subgroupBroadcast(v, 7u)),
    );
}

@compute @workgroup_size(WG_X * WG_Y)
fn conv2d(
    @builtin(subgroup_invocation_id) lane: u32,
    @builtin(subgroup_id) sg: u32,
    @builtin(workgroup_id) wid: vec3<u32>,
) {
    conv2d_main(lane, sg, wid, lane);
}
