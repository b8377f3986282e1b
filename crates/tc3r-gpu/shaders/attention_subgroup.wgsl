
// ---- attention_subgroup.wgsl: the subgroup entry point of attention.wgsl (appended to it). ----
// Needs the SUBGROUP feature and subgroups of exactly 8, so the workgroup of 8 is one subgroup:
// lane j loads query rows j and j + 8 (qm0, qm1) and everyone takes the 16 rows by broadcast.

fn q16(qr: QRows, qm0: u32, qm1: u32, dd: u32) -> Q16 {
    let a = q4((qm0 + dd) >> 2u);
    let b = q4((qm1 + dd) >> 2u);
    return Q16(
        subgroupBroadcast(a, 0u),
        subgroupBroadcast(a, 1u),
        subgroupBroadcast(a, 2u),
        subgroupBroadcast(a, 3u),
        subgroupBroadcast(a, 4u),
        subgroupBroadcast(a, 5u),
        subgroupBroadcast(a, 6u),
        subgroupBroadcast(a, 7u),
        subgroupBroadcast(b, 0u),
        subgroupBroadcast(b, 1u),
        subgroupBroadcast(b, 2u),
        subgroupBroadcast(b, 3u),
        subgroupBroadcast(b, 4u),
        subgroupBroadcast(b, 5u),
        subgroupBroadcast(b, 6u),
        subgroupBroadcast(b, 7u),
    );
}

@compute @workgroup_size(8)
fn attention(
    @builtin(local_invocation_index) tid: u32,
    @builtin(subgroup_invocation_id) lane: u32,
    @builtin(workgroup_id) wid: vec3<u32>,
) {
    attention_main(tid, wid, lane);
}
