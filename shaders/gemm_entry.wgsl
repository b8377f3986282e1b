
// ---- gemm_entry.wgsl: the portable entry point of gemm.wgsl (appended to it). ----
// Invocation (lx, ly) of a WG_X x WG_Y tile grid from the local index; every invocation loads
// its own 8 rows of A.

fn a_rows(m0: u32, i: u32, lane: u32) -> Rows8 {
    let o = offs_mul(clamp8(m0, p.m), p.k / 4u);
    return Rows8(
        a4(o.lo.x + i),
        a4(o.lo.y + i),
        a4(o.lo.z + i),
        a4(o.lo.w + i),
        a4(o.hi.x + i),
        a4(o.hi.y + i),
        a4(o.hi.z + i),
        a4(o.hi.w + i),
    );
}

@compute @workgroup_size(WG_X * WG_Y)
fn gemm(@builtin(local_invocation_index) li: u32, @builtin(workgroup_id) wid: vec3<u32>) {
    gemm_main(li % WG_X, li / WG_X, wid, 0u);
}
