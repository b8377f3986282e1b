
// ---- gemm_entry.wgsl: the portable entry point of gemm.wgsl (appended to it). ----
// Invocation (lx, ly) of a WG_X x WG_Y tile grid from the local index; every invocation loads
// its own 8 rows of A.

fn a_rows(m0: u32, i: u32, lane: u32) -> Rows8 {
    let last = p.m - 1u;
    let k4 = p.k / 4u;
    return Rows8(
        a4(min(m0, last) * k4 + i),
        a4(min(m0 + 1u, last) * k4 + i),
        a4(min(m0 + 2u, last) * k4 + i),
        a4(min(m0 + 3u, last) * k4 + i),
        a4(min(m0 + 4u, last) * k4 + i),
        a4(min(m0 + 5u, last) * k4 + i),
        a4(min(m0 + 6u, last) * k4 + i),
        a4(min(m0 + 7u, last) * k4 + i),
    );
}

@compute @workgroup_size(WG_X * WG_Y)
fn gemm(@builtin(local_invocation_index) li: u32, @builtin(workgroup_id) wid: vec3<u32>) {
    gemm_main(li % WG_X, li / WG_X, wid, 0u);
}
