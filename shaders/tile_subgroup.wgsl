
// ---- tile_subgroup.wgsl: what the subgroup entry points of the register-tiled kernels share
// (appended to gemm_subgroup's and attention_subgroup's modules; needs the SUBGROUP feature).

// The 8 rows of a tile from the subgroup's lanes 0..7 (lane j holding row j).
fn broadcast8(v: vec4<f32>) -> Rows8 {
    return Rows8(
        subgroupBroadcast(v, 0u),
        subgroupBroadcast(v, 1u),
        subgroupBroadcast(v, 2u),
        subgroupBroadcast(v, 3u),
        subgroupBroadcast(v, 4u),
        subgroupBroadcast(v, 5u),
        subgroupBroadcast(v, 6u),
        subgroupBroadcast(v, 7u),
    );
}
