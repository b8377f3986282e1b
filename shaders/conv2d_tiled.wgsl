
// ---- conv2d_tiled.wgsl: the GPU family's entry point of conv2d.wgsl (appended after
// conv2d_entry.wgsl, whose portable `conv2d` stays in the module unused). ----
// The same implicit GEMM (rows: output channels, columns: output pixels of all images, depth:
// K = C * kh * kw) tiled like gemm_tiled.wgsl, with no im2col buffer: a workgroup of 16 x 16
// invocations computes 64 channels x 64 pixels. Each step along K, the 256 invocations load
// the weight tile [64 channels, 16 k] (consecutive invocations read consecutive k of one
// weight row) and the input tile [16 k, 64 pixels] (consecutive invocations read neighbouring
// pixels of one input row; each element's image, row and column are computed from its pixel
// and k, zero outside the image) into workgroup memory together, then each multiplies its
// 4 x 4 outputs out of the shared tiles (2 vec4 workgroup loads per 16 FMAs).
// Weights come as given (W_DTYPE, `wt`) or, for 3x3 stride 1 (ROW3) and stride 2 (S2), in the
// blocked layout of conv2d.wgsl (`wp`, WP_DTYPE: uploaded blocked or blocked per call by
// pack_w3), read
// element by element here. Channel slabs (c0, cw, o0) and ACC are conv2d.wgsl's.
//
// Bounds: every global index is in range. Channels past p.o, k past C * kh * kw and pixels past
// B * Ho * Wo load as 0 through the guards of ct_load_w / ct_load_x (their indices are formed
// only inside the guards; load_x clamps the input row and column and masks the padding);
// workgroup indices are below 256 by construction (k < 16, lid < 16, e / 16 < 64, e % 64 < 64);
// ct_store masks channels and pixels past the edge.

// CT_BM channels x CT_BN pixels, CT_BK per step (tc3r-shaders `tiles::conv2d_tiled`, declared
// by the prelude): 16 x 16 invocations of 4 x 4 outputs over [16][16] tiles (tl_fma16).
const_assert CT_BM == 16u * 4u && CT_BN == 16u * 4u && CT_BK == 16u;

// The tiles are tiled.wgsl's tl_a (weights) and tl_b (inputs).

// Weight of output channel `o` (of the slab) at depth `k` (of the slab's C * kh * kw).
fn ct_load_w(o: u32, k: u32) -> f32 {
    let KK = p.kh * p.kw;
    if (o >= p.o || k >= p.c * KK) {
        return 0.0;
    }
    let og = p.o0 + o;
    if (ROW3 || S2) {
        // wp[((ob * cw + c) * 9 + tap) * 8 + r] for channel og = 8 ob + r.
        let e = (((og / TM) * p.cw + p.c0 + k / 9u) * 9u + k % 9u) * TM + og % TM;
        if (WP_DTYPE == DTYPE_F32) {
            return bitcast<f32>(wp[e >> 2u][e & 3u]);
        }
        let word = wp[e >> 3u][(e >> 1u) & 3u];
        let h = select(word & 0xffffu, word >> 16u, (e & 1u) == 1u);
        if (WP_DTYPE == DTYPE_F16) {
            return unpack2x16float(h).x;
        }
        return bitcast<f32>(h << 16u);
    }
    return load_w(og * p.cw * KK + p.c0 * KK + k);
}

// Input feeding output pixel `n` (of B * Ho * Wo) at depth `k`.
fn ct_load_x(n: u32, k: u32) -> f32 {
    let KK = p.kh * p.kw;
    let HWo = p.ho * p.wo;
    if (n >= p.batch * HWo || k >= p.c * KK) {
        return 0.0;
    }
    let bi = n / HWo;
    let pix = n % HWo;
    let ci = k / KK;
    let r = k % KK;
    let iy = i32((pix / p.wo) * p.stride + r / p.kw) - i32(p.pad_top);
    let ix = i32((pix % p.wo) * p.stride + r % p.kw) - i32(p.pad_left);
    return load_x((bi * p.c + ci) * p.h * p.w, iy, ix);
}

// Output channel `o` of the slab at pixels n0 .. n0 + 3, masked to the real ones.
fn ct_store(o: u32, n0: u32, v: vec4<f32>) {
    let HWo = p.ho * p.wo;
    if (o >= p.o) {
        return;
    }
    for (var j = 0u; j < 4u; j++) {
        let n = n0 + j;
        if (n < p.batch * HWo) {
            var r = v[j];
            if (HAS_BIAS) {
                r += bias[p.o0 + o];
            }
            let i = ((n / HWo) * p.o + o) * HWo + n % HWo;
            if (ACC) {
                r += out[i];
            }
            out[i] = r;
        }
    }
}

@compute @workgroup_size(16, 16, 1)
fn conv2d_tiled(
    @builtin(local_invocation_id) lid: vec3<u32>,
    @builtin(local_invocation_index) li: u32,
    @builtin(workgroup_id) wid: vec3<u32>,
) {
    let m_base = wid.y * CT_BM;
    let n_base = wid.x * CT_BN;
    var acc = Acc4();
    let depth = p.c * p.kh * p.kw;
    let steps = (depth + CT_BK - 1u) / CT_BK;
    for (var s = 0u; s < steps; s++) {
        let k0 = s * CT_BK;
        for (var j = 0u; j < 4u; j++) {
            let e = li + 256u * j;
            // Weights: 16 invocations read 16 consecutive k of one channel's row.
            let ar = e / CT_BK;
            let ak = e % CT_BK;
            tl_a[ak * 16u + ar / 4u][ar % 4u] = stage_elem(ct_load_w(m_base + ar, k0 + ak));
            // Inputs: 64 invocations read 64 consecutive pixels at one k.
            let bc = e % CT_BN;
            let bk = e / CT_BN;
            tl_b[bk * 16u + bc / 4u][bc % 4u] = stage_elem(ct_load_x(n_base + bc, k0 + bk));
        }
        workgroupBarrier();
        acc = tl_fma16(acc, lid.y, lid.x);
        workgroupBarrier();
    }
    let m0 = m_base + lid.y * 4u;
    let n0 = n_base + lid.x * 4u;
    ct_store(m0, n0, acc.r0);
    ct_store(m0 + 1u, n0, acc.r1);
    ct_store(m0 + 2u, n0, acc.r2);
    ct_store(m0 + 3u, n0, acc.r3);
}
