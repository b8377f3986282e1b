
// ---- attention_entry.wgsl: the portable entry point of attention.wgsl (appended to it). ----
// Every invocation loads the query rows itself.

// The 8 query rows at offsets `o` at one vec4 position dd along d.
fn q_rows(o: Offs8, qm: u32, dd: u32) -> Rows8 {
    return rows8(true, o, dd);
}

@compute @workgroup_size(8)
fn attention(@builtin(local_invocation_index) tid: u32, @builtin(workgroup_id) wid: vec3<u32>) {
    attention_main(tid, wid, 0u);
}
