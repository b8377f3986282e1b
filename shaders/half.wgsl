
// ---- half.wgsl: f16 activation storage (appended to the shaders that store f16). ----
// f32 -> f16 bits, rounded to nearest, ties to even, exactly as the host's `half` crate (and
// so the CPU reference) rounds: overflow goes to infinity, NaN stays NaN (quiet, its payload's
// top bits kept), results below the f16 normal range become subnormals or signed zero. Written
// out in integer arithmetic because WGSL leaves pack2x16float's rounding to the implementation.

fn f16_bits(v: f32) -> u32 {
    let x = bitcast<u32>(v);
    let sign = (x >> 16u) & 0x8000u;
    let e = (x >> 23u) & 0xffu;
    let man = x & 0x7fffffu;
    if (e == 0xffu) {
        return sign | 0x7c00u | select(0u, 0x200u, man != 0u) | (man >> 13u);
    }
    let he = i32(e) - 112; // the f16 biased exponent: e - 127 + 15
    if (he >= 31) {
        return sign | 0x7c00u;
    }
    if (he <= 0) {
        if (he < -10) {
            return sign;
        }
        // Subnormal: the hidden bit made explicit, shifted by 14 - he (14 ..= 24).
        let m = man | 0x800000u;
        let sh = u32(14 - he);
        let rb = 1u << (sh - 1u);
        var hm = m >> sh;
        if ((m & rb) != 0u && (m & (3u * rb - 1u)) != 0u) {
            hm += 1u;
        }
        return sign | hm;
    }
    let h = sign | (u32(he) << 10u) | (man >> 13u);
    // Round bit 0x1000; round up when it is set and the value is past the tie or odd.
    if ((man & 0x1000u) != 0u && (man & 0x2fffu) != 0u) {
        return h + 1u;
    }
    return h;
}

// Two f32 as one word of packed f16: `lo` is the even element.
fn pack_f16x2(lo: f32, hi: f32) -> u32 {
    return f16_bits(lo) | (f16_bits(hi) << 16u);
}
