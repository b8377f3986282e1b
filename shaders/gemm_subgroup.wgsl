
// ---- gemm_subgroup.wgsl: the subgroup entry point of gemm.wgsl (appended to it). ----
// Needs the SUBGROUP feature and a fixed subgroup size S >= 8 with WG_X == S: subgroup `sg` is
// tile row ly = sg and its lane is tile column lx, so the S lanes of a subgroup share rows
// m0 .. m0 + 7. Lane j (j < 8, and its copies j + 8, j + 16, ...) loads row m0 + j, and
// everyone takes the 8 rows by broadcast: one storage load per lane where there were eight.

fn a_rows(m0: u32, i: u32, lane: u32) -> Rows8 {
    return broadcast8(a4(min(m0 + (lane & 7u), p.m - 1u) * (p.k / 4u) + i));
}

@compute @workgroup_size(WG_X * WG_Y)
fn gemm(
    @builtin(subgroup_invocation_id) lane: u32,
    @builtin(subgroup_id) sg: u32,
    @builtin(workgroup_id) wid: vec3<u32>,
) {
    gemm_main(lane, sg, wid, lane);
}
