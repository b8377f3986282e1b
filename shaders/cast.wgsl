// Conversions between f32 and packed halves. Word i of an f16/bf16 tensor holds elements 2i
// (low half) and 2i+1 (high half).
// - cast_half: f32 -> packed half (f16 or bf16, round to nearest even), one thread per word.
//   Stores merged LoRA weights in the base weight's dtype.
// - unpack_f32: f32, f16 or bf16 [rows, cols] -> f32, transposed to [cols, rows] when
//   TRANSPOSE, one thread per output element. Widens LoRA pairs on the device (the released
//   ones are bf16) into the layout the tiled GEMM reads fastest.
// - transpose_half: packed halves [rows, cols] -> packed halves [cols, rows], the bits
//   unchanged, one thread per output word. The LoRA merge's `A` [r, K] becomes the GEMM's
//   transposed half operand [K, r] without being widened (half the bytes read per FMA).

override WG: u32 = 256u;
override DTYPE: u32 = DTYPE_BF16; // DTYPE_F32 (unpack_f32 only), DTYPE_F16 or DTYPE_BF16
override TRANSPOSE: bool = false;

struct Params {
    n: u32, // elements
    rows: u32, // unpack_f32, transpose_half: input [rows, cols]
    cols: u32,
    _p0: u32,
}

// f32 bits (cast_half) or packed halves (unpack_f32).
@group(0) @binding(0) var<storage, read> x: array<u32>;
@group(0) @binding(1) var<storage, read_write> out: array<u32>; // packed halves or f32 bits
@group(0) @binding(2) var<uniform> p: Params;

fn to_bf16(v: f32) -> u32 {
    let b = bitcast<u32>(v);
    if ((b & 0x7f800000u) == 0x7f800000u && (b & 0x007fffffu) != 0u) {
        return (b >> 16u) | 0x40u; // quiet NaN
    }
    return (b + 0x7fffu + ((b >> 16u) & 1u)) >> 16u;
}

fn to_half(v: f32) -> u32 {
    if (DTYPE == DTYPE_F16) {
        return pack2x16float(vec2<f32>(v, 0.0)) & 0xffffu;
    }
    return to_bf16(v);
}

@compute @workgroup_size(WG)
fn cast_half(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let i = gid.x + gid.y * nwg.x * WG;
    let e = 2u * i;
    if (e >= p.n) {
        return;
    }
    var hi = 0u;
    if (e + 1u < p.n) {
        hi = to_half(bitcast<f32>(x[e + 1u]));
    }
    out[i] = to_half(bitcast<f32>(x[e])) | (hi << 16u);
}

fn load_elem(i: u32) -> f32 {
    if (DTYPE == DTYPE_F32) {
        return bitcast<f32>(x[i]);
    }
    let word = x[i >> 1u];
    let h = select(word & 0xffffu, word >> 16u, (i & 1u) == 1u);
    if (DTYPE == DTYPE_F16) {
        return unpack2x16float(h).x;
    }
    return bitcast<f32>(h << 16u);
}

@compute @workgroup_size(WG)
fn unpack_f32(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let o = gid.x + gid.y * nwg.x * WG;
    if (o >= p.n) {
        return;
    }
    var src = o;
    if (TRANSPOSE) {
        // Output [cols, rows]: element (c, r) comes from input (r, c).
        let c = o / p.rows;
        let r = o % p.rows;
        src = r * p.cols + c;
    }
    out[o] = bitcast<u32>(load_elem(src)); // f32 bits
}

// Half e of the packed tensor x, as the low 16 bits.
fn half_bits(e: u32) -> u32 {
    let word = x[e >> 1u];
    return select(word & 0xffffu, word >> 16u, (e & 1u) == 1u);
}

// Output element e of [cols, rows] (e < n) is input element (e % rows, e / rows).
fn transposed_src(e: u32) -> u32 {
    return (e % p.rows) * p.cols + e / p.rows;
}

@compute @workgroup_size(WG)
fn transpose_half(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let i = gid.x + gid.y * nwg.x * WG;
    let e = 2u * i;
    if (e >= p.n) {
        return;
    }
    var hi = 0u;
    if (e + 1u < p.n) {
        hi = half_bits(transposed_src(e + 1u));
    }
    out[i] = half_bits(transposed_src(e)) | (hi << 16u);
}
