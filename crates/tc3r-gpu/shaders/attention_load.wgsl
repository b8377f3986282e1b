
// ---- attention_load.wgsl: how the attention kernels read q, k and v (appended to both
// families' files, which bind them as array<vec4<u32>>). ----
// Each of q, k, v is f32 (one element per word) or an activation stored as f16 (Q_F16, K_F16,
// V_F16: packed pairs, element 2i in the low half of word i), widened exactly to f32 here, so
// every later step computes in f32 whatever the storage.

override Q_F16: bool = false;
override K_F16: bool = false;
override V_F16: bool = false;

// Elements 4j .. 4j + 3 from the packed f16 word vector that holds them (index j / 2).
fn unpack_h4(w: vec4<u32>, j: u32) -> vec4<f32> {
    let h = select(w.xy, w.zw, (j & 1u) == 1u);
    return vec4<f32>(unpack2x16float(h.x), unpack2x16float(h.y));
}

// Element i of a packed f16 tensor bound as vec4 words.
fn unpack_h1(w: vec4<u32>, i: u32) -> f32 {
    return unpack2x16float(w[(i >> 1u) & 3u])[i & 1u];
}

fn q4(j: u32) -> vec4<f32> {
    if (Q_F16) {
        return unpack_h4(q[j >> 1u], j);
    }
    return bitcast<vec4<f32>>(q[j]);
}

fn k4(j: u32) -> vec4<f32> {
    if (K_F16) {
        return unpack_h4(k[j >> 1u], j);
    }
    return bitcast<vec4<f32>>(k[j]);
}

fn v4(j: u32) -> vec4<f32> {
    if (V_F16) {
        return unpack_h4(v[j >> 1u], j);
    }
    return bitcast<vec4<f32>>(v[j]);
}

fn q1(i: u32) -> f32 {
    if (Q_F16) {
        return unpack_h1(q[i >> 3u], i);
    }
    return bitcast<f32>(q[i >> 2u][i & 3u]);
}

fn k1(i: u32) -> f32 {
    if (K_F16) {
        return unpack_h1(k[i >> 3u], i);
    }
    return bitcast<f32>(k[i >> 2u][i & 3u]);
}

fn v1(i: u32) -> f32 {
    if (V_F16) {
        return unpack_h1(v[i >> 3u], i);
    }
    return bitcast<f32>(v[i >> 2u][i & 3u]);
}
