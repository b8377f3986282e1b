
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

const GT_BM: u32 = 64u;
const GT_BN: u32 = 64u;
const GT_BK: u32 = 16u;

// The tiles' element type: f32, or f16 in the f16 variant (pipeline.rs `Shader::f16`, the
// f16 precision: operands rounded to f16 as they are staged, products accumulated in f32).
alias gt_vec = vec4<f32>; // tile precision
alias gt_elem = f32; // tile precision

// [BK][BM / 4]: at k, rows 4i .. 4i + 3 of the A tile.
var<workgroup> gt_a: array<gt_vec, 256>;
// [BK][BN / 4]: at k, columns 4j .. 4j + 3 of the op(B) tile.
var<workgroup> gt_b: array<gt_vec, 256>;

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

@compute @workgroup_size(16, 16, 1)
fn gemm_tiled(
    @builtin(local_invocation_id) lid: vec3<u32>,
    @builtin(local_invocation_index) li: u32,
    @builtin(workgroup_id) wid: vec3<u32>,
) {
    let m_base = wid.y * GT_BM;
    let n_base = wid.x * GT_BN;
    var acc0 = vec4<f32>();
    var acc1 = vec4<f32>();
    var acc2 = vec4<f32>();
    var acc3 = vec4<f32>();
    let steps = (p.k + GT_BK - 1u) / GT_BK;
    for (var s = 0u; s < steps; s++) {
        let k0 = s * GT_BK;
        for (var j = 0u; j < 4u; j++) {
            let e = li + 256u * j;
            // A: 16 invocations read 16 consecutive k of one row.
            let ar = e / GT_BK;
            let ak = e % GT_BK;
            gt_a[ak * 16u + ar / 4u][ar % 4u] = gt_elem(gt_load_a(m_base + ar, k0 + ak));
            // op(B): along K for a transposed B ([N, K]), along N for a plain one ([K, N]).
            var bc = e % GT_BN;
            var bk = e / GT_BN;
            if (B_TRANS) {
                bc = e / GT_BK;
                bk = e % GT_BK;
            }
            gt_b[bk * 16u + bc / 4u][bc % 4u] = gt_elem(gt_load_b(n_base + bc, k0 + bk));
        }
        workgroupBarrier();
        for (var kk = 0u; kk < GT_BK; kk++) {
            let av = vec4<f32>(gt_a[kk * 16u + lid.y]);
            let bv = vec4<f32>(gt_b[kk * 16u + lid.x]);
            acc0 = fma(vec4<f32>(av.x), bv, acc0);
            acc1 = fma(vec4<f32>(av.y), bv, acc1);
            acc2 = fma(vec4<f32>(av.z), bv, acc2);
            acc3 = fma(vec4<f32>(av.w), bv, acc3);
        }
        workgroupBarrier();
    }
    let m0 = m_base + lid.y * 4u;
    let n0 = n_base + lid.x * 4u;
    store(m0, n0, acc0);
    store(m0 + 1u, n0, acc1);
    store(m0 + 2u, n0, acc2);
    store(m0 + 3u, n0, acc3);
}
