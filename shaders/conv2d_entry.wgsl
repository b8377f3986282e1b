
// ---- conv2d_entry.wgsl: the portable entry point of conv2d.wgsl (appended to it). ----
// Invocation (lx, ly) of a WG_X x WG_Y tile grid from the local index; every invocation loads
// its own weights.

fn taps9(t: u32, lane: u32) -> Taps9 {
    return Taps9(
        load_tap(t),
        load_tap(t + 1u),
        load_tap(t + 2u),
        load_tap(t + 3u),
        load_tap(t + 4u),
        load_tap(t + 5u),
        load_tap(t + 6u),
        load_tap(t + 7u),
        load_tap(t + 8u),
    );
}

fn w8(r: WRows, wm: u32, k: u32) -> W8 {
    return W8(
        vec4<f32>(load_w(r.r0 + k), load_w(r.r1 + k), load_w(r.r2 + k), load_w(r.r3 + k)),
        vec4<f32>(load_w(r.r4 + k), load_w(r.r5 + k), load_w(r.r6 + k), load_w(r.r7 + k)),
    );
}

@compute @workgroup_size(WG_X * WG_Y)
fn conv2d(@builtin(local_invocation_index) li: u32, @builtin(workgroup_id) wid: vec3<u32>) {
    conv2d_main(li % WG_X, li / WG_X, wid, 0u);
}
