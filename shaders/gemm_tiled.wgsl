
// ---- gemm_tiled.wgsl: the GPU family's entry point of gemm.wgsl (appended after
// gemm_entry.wgsl, whose portable `gemm` stays in the module unused). ----
// For discrete and integrated GPUs, where loads that neighbouring invocations make together
// coalesce and workgroup memory is on-chip: a workgroup of 16 x 16 invocations computes a
// 64 x 64 output tile. Each step along K, the 256 invocations load the A tile [64 rows, 16 k]
// and the op(B) tile [16 k, 64 columns] into workgroup memory together (4 elements each;
// consecutive invocations read consecutive addresses of one row, along K for A and for a
// transposed B, along N for a plain B), then each multiplies its 4 x 4 outputs out of the
// shared tiles: 2 vec4 workgroup loads per 16 FMAs, each element of A and B read from global
// memory once per workgroup instead of once per output column or row.
// The epilogue (alpha, bias, C, activation) is gemm.wgsl's `store`.
//
// Bounds: every global index is in range. Elements past M, N or K load as 0 through the
// guards in gt_load_a / gt_load_b (their indices are formed only inside the guard), workgroup
// indices are below 256 by construction (kk < 16, lid < 16, e / 16 < 64, e % 64 < 64), and
// `store` masks rows and columns past the edge.

// GT_BM x GT_BN outputs, GT_BK per step (tc3r-shaders `tiles::gemm_tiled`, declared by the
// prelude): 16 x 16 invocations of 4 x 4 outputs over [16][16] tiles (tl_fma16).
const_assert GT_BM == 16u * 4u && GT_BN == 16u * 4u && GT_BK == 16u;

// The tiles are tiled.wgsl's tl_a (A) and tl_b (op(B)).

fn gt_load_a(row: u32, k: u32) -> f32 {
    if (row >= p.m || k >= p.k) {
        return 0.0;
    }
    return load_a(row * p.k + k);
}

fn gt_load_b(col: u32, k: u32) -> f32 {
    if (col >= p.n || k >= p.k) {
        return 0.0;
    }
    if (B_TRANS) {
        return load_b(col * p.k + k);
    }
    return load_b(k * p.n + col);
}

// One step of the 256 invocations (local index li): the A tile [bn rows, bk k] and the op(B)
// tile [bk k, bn columns] from k0 into tl_a / tl_b ([bk][bn / 4] vec4 each, bk * bn = 1024;
// both tilings are square, GT_BM == GT_BN and GL_BM == GL_BN), 4 elements each. A: bk invocations read bk consecutive k of one row; op(B): along K for a
// transposed B ([N, K]), along N for a plain one ([K, N]). Both tilings stage through this
// (GT: bk 16, bn 64; GL: bk 8, bn 128), so their tiles hold the same values.
fn gt_stage(li: u32, m_base: u32, n_base: u32, k0: u32, bk: u32, bn: u32) {
    let w4 = bn / 4u;
    for (var j = 0u; j < 4u; j++) {
        let e = li + 256u * j;
        let ar = e / bk;
        let ak = e % bk;
        tl_a[ak * w4 + ar / 4u][ar % 4u] = stage_elem(gt_load_a(m_base + ar, k0 + ak));
        var bc = e % bn;
        var kb = e / bn;
        if (B_TRANS) {
            bc = e / bk;
            kb = e % bk;
        }
        tl_b[kb * w4 + bc / 4u][bc % 4u] = stage_elem(gt_load_b(n_base + bc, k0 + kb));
    }
}

@compute @workgroup_size(16, 16, 1)
fn gemm_tiled(
    @builtin(local_invocation_id) lid: vec3<u32>,
    @builtin(local_invocation_index) li: u32,
    @builtin(workgroup_id) wid: vec3<u32>,
) {
    let m_base = wid.y * GT_BM;
    let n_base = wid.x * GT_BN;
    var acc = Acc4();
    let steps = (p.k + GT_BK - 1u) / GT_BK;
    for (var s = 0u; s < steps; s++) {
        let k0 = s * GT_BK;
        gt_stage(li, m_base, n_base, k0, GT_BK, GT_BN);
        workgroupBarrier();
        acc = tl_fma16(acc, lid.y, lid.x);
        workgroupBarrier();
    }
    let m0 = m_base + lid.y * 4u;
    let n0 = n_base + lid.x * 4u;
    store(m0, n0, acc.r0);
    store(m0 + 1u, n0, acc.r1);
    store(m0 + 2u, n0, acc.r2);
    store(m0 + 3u, n0, acc.r3);
}

// ---- gemm_tiled128: the large-tile entry point, for GEMMs with enough output tiles to fill
// a GPU with them (gemm.rs). A workgroup of 16 x 16 invocations computes 128 x 128 outputs,
// 8 x 8 per invocation: rows 4 ty .. 4 ty + 3 and 64 + 4 ty .. 64 + 4 ty + 3, columns likewise
// (so the 16 invocations of a row read 16 consecutive vec4s of the B tile). Each step of
// GL_BK = 8 along K, the 256 invocations load the A tile [128 rows, 8 k] and the op(B) tile
// [8 k, 128 columns] into tiled.wgsl's tl_a and tl_b (256 vec4 each: 8 KiB in f32), 4 elements each, then each invocation takes 4 vec4 workgroup loads per 64 FMAs
// (gemm_tiled: 2 per 16). Every output is the same FMA chain in K order as gemm_tiled's (and
// the CPU family's), so the tile choice does not change a bit.
//
// Bounds: as gemm_tiled: global indices only inside gt_load_a / gt_load_b's guards; workgroup
// indices below 256 (kk < 8, ar / 4 < 32, lid < 16: kk * 32 + 16 + lid < 256); `store` masks.

// 16 x 16 invocations of 8 x 8 outputs; the [8][32] tiles fill tiled.wgsl's 256 vec4.
const_assert GL_BM == 16u * 8u && GL_BN == 16u * 8u && GL_BK * GL_BM / 4u == 256u;

@compute @workgroup_size(16, 16, 1)
fn gemm_tiled128(
    @builtin(local_invocation_id) lid: vec3<u32>,
    @builtin(local_invocation_index) li: u32,
    @builtin(workgroup_id) wid: vec3<u32>,
) {
    let m_base = wid.y * GL_BM;
    let n_base = wid.x * GL_BN;
    // acc[i * 2 + h]: row i of the invocation's 8 (0-3: 4 ty + i, 4-7: 64 + 4 ty + i - 4),
    // columns 4 tx .. 4 tx + 3 (h = 0) or 64 + 4 tx .. (h = 1).
    var acc: array<vec4<f32>, 16>;
    for (var i = 0u; i < 16u; i++) {
        acc[i] = vec4<f32>();
    }
    let steps = (p.k + GL_BK - 1u) / GL_BK;
    for (var s = 0u; s < steps; s++) {
        let k0 = s * GL_BK;
        gt_stage(li, m_base, n_base, k0, GL_BK, GL_BN);
        workgroupBarrier();
        for (var kk = 0u; kk < GL_BK; kk++) {
            let a0 = vec4<f32>(tl_a[kk * 32u + lid.y]);
            let a1 = vec4<f32>(tl_a[kk * 32u + 16u + lid.y]);
            let b0 = vec4<f32>(tl_b[kk * 32u + lid.x]);
            let b1 = vec4<f32>(tl_b[kk * 32u + 16u + lid.x]);
            for (var i = 0u; i < 4u; i++) {
                acc[i * 2u] = fma(vec4<f32>(a0[i]), b0, acc[i * 2u]);
                acc[i * 2u + 1u] = fma(vec4<f32>(a0[i]), b1, acc[i * 2u + 1u]);
                acc[8u + i * 2u] = fma(vec4<f32>(a1[i]), b0, acc[8u + i * 2u]);
                acc[8u + i * 2u + 1u] = fma(vec4<f32>(a1[i]), b1, acc[8u + i * 2u + 1u]);
            }
        }
        workgroupBarrier();
    }
    let m0 = m_base + lid.y * 4u;
    let n0 = n_base + lid.x * 4u;
    for (var i = 0u; i < 4u; i++) {
        store(m0 + i, n0, acc[i * 2u]);
        store(m0 + i, n0 + 64u, acc[i * 2u + 1u]);
        store(m0 + 64u + i, n0, acc[8u + i * 2u]);
        store(m0 + 64u + i, n0 + 64u, acc[8u + i * 2u + 1u]);
    }
}
