// Elementwise kernels: unary activations, binary ops, row-broadcast modulate / gated residual.
// One thread per output element; the grid spills into y past 65535 workgroups:
// index = gid.x + gid.y * num_workgroups.x * WG.

override WG: u32 = 256u;
// unary: UNARY_GELU (tanh), UNARY_SILU, UNARY_SIGMOID, UNARY_GELU_ERF (exact), UNARY_RELU,
// UNARY_EXP, UNARY_EXP_PLUS1; binary: BINARY_ADD, BINARY_MUL
// (constants of tc3r-shaders' codes, declared by the prelude).
override OP: u32 = UNARY_GELU;
// Activation storage of binary's b (in1) and gated_residual's y (in2): f32, or f16 (packed
// pairs, element 2i in the low half of word i), widened exactly; the output is f32.
override IN1_F16: bool = false;
override IN2_F16: bool = false;

struct Params {
    n: u32, // output elements
    d: u32, // broadcast row length (modulate, gated_residual)
    _p0: u32,
    _p1: u32,
}

@group(0) @binding(0) var<storage, read> in0: array<f32>;
@group(0) @binding(1) var<storage, read> in1: array<u32>; // f32 bits or packed f16
@group(0) @binding(2) var<storage, read> in2: array<u32>; // f32 bits or packed f16
@group(0) @binding(3) var<storage, read_write> out: array<f32>;
@group(0) @binding(4) var<uniform> p: Params;

fn tanh_safe(x: f32) -> f32 {
    return tanh(clamp(x, -15.0, 15.0));
}

fn gelu(x: f32) -> f32 {
    return 0.5 * x * (1.0 + tanh_safe(0.7978845608028654 * (x + 0.044715 * x * x * x)));
}

fn sigmoid(x: f32) -> f32 {
    return 1.0 / (1.0 + exp(-x));
}

// erfc(z) with a fractional error below 1.2e-7 everywhere (the Chebyshev fit of Numerical
// Recipes' erfcc), so that GELU keeps its relative precision in the negative tail too.
fn erfc(z: f32) -> f32 {
    let a = abs(z);
    let t = 1.0 / (1.0 + 0.5 * a);
    let poly = -1.26551223 + t * (1.00002368 + t * (0.37409196 + t * (0.09678418 + t * (-0.18628806
        + t * (0.27886807 + t * (-1.13520398 + t * (1.48851587 + t * (-0.82215223 + t * 0.17087277))))))));
    let r = t * exp(-a * a + poly);
    return select(2.0 - r, r, z >= 0.0);
}

// Exact GELU, 0.5 x (1 + erf(x / sqrt 2)) = 0.5 x erfc(-x / sqrt 2).
fn gelu_erf(x: f32) -> f32 {
    return 0.5 * x * erfc(-0.7071067811865476 * x);
}

fn ld1(i: u32) -> f32 {
    if (IN1_F16) {
        return unpack2x16float(in1[i >> 1u])[i & 1u];
    }
    return bitcast<f32>(in1[i]);
}

fn ld2(i: u32) -> f32 {
    if (IN2_F16) {
        return unpack2x16float(in2[i >> 1u])[i & 1u];
    }
    return bitcast<f32>(in2[i]);
}

fn index(gid: vec3<u32>, nwg: vec3<u32>) -> u32 {
    return gid.x + gid.y * nwg.x * WG;
}

@compute @workgroup_size(WG)
fn unary(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let i = index(gid, nwg);
    if (i >= p.n) {
        return;
    }
    let x = in0[i];
    var y: f32;
    if (OP == UNARY_GELU) {
        y = gelu(x);
    } else if (OP == UNARY_SILU) {
        y = x * sigmoid(x);
    } else if (OP == UNARY_SIGMOID) {
        y = sigmoid(x);
    } else if (OP == UNARY_GELU_ERF) {
        y = gelu_erf(x);
    } else if (OP == UNARY_RELU) {
        y = max(x, 0.0);
    } else if (OP == UNARY_EXP) {
        y = exp(x);
    } else {
        y = exp(x) + 1.0;
    }
    out[i] = y;
}

@compute @workgroup_size(WG)
fn binary(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let i = index(gid, nwg);
    if (i >= p.n) {
        return;
    }
    if (OP == BINARY_ADD) {
        out[i] = in0[i] + ld1(i);
    } else {
        out[i] = in0[i] * ld1(i);
    }
}

// out = x * (1 + scale[c]) + shift[c]; in0 = x, in1 = shift, in2 = scale.
@compute @workgroup_size(WG)
fn modulate(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let i = index(gid, nwg);
    if (i >= p.n) {
        return;
    }
    let c = i % p.d;
    out[i] = in0[i] * (1.0 + ld2(c)) + ld1(c);
}

// out = x + gate[c] * y; in0 = x, in1 = gate, in2 = y.
@compute @workgroup_size(WG)
fn gated_residual(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let i = index(gid, nwg);
    if (i >= p.n) {
        return;
    }
    out[i] = in0[i] + ld1(i % p.d) * ld2(i);
}
