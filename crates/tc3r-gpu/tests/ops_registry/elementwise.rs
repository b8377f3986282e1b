//! Registry cases of the elementwise family: `modulate`, `gated_residual`, `unary`, `binary`.

use rand_chacha::ChaCha8Rng;
use tc3r_gpu::{Binary, DType, Unary};

use super::harness::{case, f16_act, inp, Case, Fill, Input, Op};

/// A unary op over values in [-8, 8] (both tails of the activations).
fn unary(op: Unary) -> Case {
    let x = Input {
        shape: vec![1001],
        dtype: DType::F32,
        fill: Fill::Uniform(8.0),
    };
    case(Op::Unary(op), vec![x], 1e-5)
}

/// `x` [rows, d] modulated by shift and scale [d].
fn modulate(x: &[usize]) -> Case {
    let d = x[x.len() - 1];
    case(Op::Modulate, vec![inp(x), inp(&[d]), inp(&[d])], 1e-5)
}

/// `x + gate * y` for `x`, `y` of shape `x` and a gate [d].
fn gated_residual(x: &[usize]) -> Case {
    let d = x[x.len() - 1];
    case(Op::GatedResidual, vec![inp(x), inp(&[d]), inp(x)], 1e-5)
}

fn binary(op: Binary, x: &[usize]) -> Case {
    case(Op::Binary(op), vec![inp(x), inp(x)], 1e-6)
}

pub(crate) fn cases(_: &mut ChaCha8Rng) -> Vec<Case> {
    vec![
        modulate(&[5, 37]),
        gated_residual(&[5, 37]),
        gated_residual(&[2, 3, 64]),
        unary(Unary::Gelu),
        unary(Unary::Silu),
        unary(Unary::Sigmoid),
        unary(Unary::GeluErf),
        unary(Unary::Relu),
        unary(Unary::Exp),
        unary(Unary::ExpPlus1),
        binary(Binary::Add, &[3, 77]),
        binary(Binary::Mul, &[3, 77]),
        // the residual adds: b / y stored as f16, the output f32
        f16_act(binary(Binary::Add, &[3, 2001]), &[1], DType::F32),
        f16_act(gated_residual(&[37, 48]), &[2], DType::F32),
    ]
}

pub(crate) fn split_cases() -> Vec<(Case, bool)> {
    vec![
        (modulate(&[300, 37]), true),
        (gated_residual(&[300, 37]), true),
        (case(Op::Unary(Unary::Gelu), vec![inp(&[5001])], 1e-5), true),
        (binary(Binary::Add, &[3, 2001]), true),
        (f16_act(gated_residual(&[300, 38]), &[2], DType::F32), true),
        (f16_act(binary(Binary::Add, &[3, 2002]), &[1], DType::F32), true),
    ]
}
