
// ---- attention_entry.wgsl: the portable entry point of attention.wgsl (appended to it). ----
// Every invocation loads the 16 query rows itself.

fn q16(qr: QRows, qm0: u32, qm1: u32, dd: u32) -> Q16 {
    return Q16(
        q4((qr.r0 + dd) >> 2u),
        q4((qr.r1 + dd) >> 2u),
        q4((qr.r2 + dd) >> 2u),
        q4((qr.r3 + dd) >> 2u),
        q4((qr.r4 + dd) >> 2u),
        q4((qr.r5 + dd) >> 2u),
        q4((qr.r6 + dd) >> 2u),
        q4((qr.r7 + dd) >> 2u),
        q4((qr.r8 + dd) >> 2u),
        q4((qr.r9 + dd) >> 2u),
        q4((qr.r10 + dd) >> 2u),
        q4((qr.r11 + dd) >> 2u),
        q4((qr.r12 + dd) >> 2u),
        q4((qr.r13 + dd) >> 2u),
        q4((qr.r14 + dd) >> 2u),
        q4((qr.r15 + dd) >> 2u),
    );
}

@compute @workgroup_size(8)
fn attention(@builtin(local_invocation_index) tid: u32, @builtin(workgroup_id) wid: vec3<u32>) {
    attention_main(tid, wid, 0u);
}
