
// ---- attention_subgroup.wgsl: the subgroup entry point of attention.wgsl (appended to it). ----
// Needs the SUBGROUP feature and subgroups of exactly 8, so the workgroup of 8 is one subgroup:
// for each tile of query rows, lane j loads row j (qm: rows j and j + 8 for the two tiles) and
// everyone takes the 8 rows by broadcast.

// The 8 query rows of a tile at one vec4 position dd along d: this lane's row qm, broadcast.
fn q_rows(o: Offs8, qm: u32, dd: u32) -> Rows8 {
    return broadcast8(q4((qm + dd) >> 2u));
}

@compute @workgroup_size(8)
fn attention(
    @builtin(local_invocation_index) tid: u32,
    @builtin(subgroup_invocation_id) lane: u32,
    @builtin(workgroup_id) wid: vec3<u32>,
) {
    attention_main(tid, wid, lane);
}
