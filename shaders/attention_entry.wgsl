
// ---- attention_entry.wgsl: the portable entry point of attention.wgsl (appended to it). ----
// Every invocation loads the query rows itself.

// The 8 query rows at offsets `o` at one vec4 position dd along d.
fn q_rows(o: Offs8, qm: u32, dd: u32) -> Rows8 {
    return Rows8(
        q4((o.lo.x + dd) >> 2u),
        q4((o.lo.y + dd) >> 2u),
        q4((o.lo.z + dd) >> 2u),
        q4((o.lo.w + dd) >> 2u),
        q4((o.hi.x + dd) >> 2u),
        q4((o.hi.y + dd) >> 2u),
        q4((o.hi.z + dd) >> 2u),
        q4((o.hi.w + dd) >> 2u),
    );
}

@compute @workgroup_size(8)
fn attention(@builtin(local_invocation_index) tid: u32, @builtin(workgroup_id) wid: vec3<u32>) {
    attention_main(tid, wid, 0u);
}
