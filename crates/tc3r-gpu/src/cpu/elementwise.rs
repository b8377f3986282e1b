//! Unary activations, binary ops, row-broadcast modulate and gated residual.

use super::{gelu_tanh, need_act, need_f32, need_vec, rows_of, silu, CpuBackend, CpuTensor};
use crate::backend::{Binary, Unary};
use crate::error::{shape_err, Result};

pub(super) fn modulate(be: &CpuBackend, x: &CpuTensor, shift: &CpuTensor, scale: &CpuTensor) -> Result<CpuTensor> {
    const OP: &str = "modulate";
    need_f32(OP, x)?;
    let (_, d) = rows_of(OP, x)?;
    need_vec(OP, "shift", shift, d)?;
    need_vec(OP, "scale", scale, d)?;
    let out = x
        .data()
        .iter()
        .enumerate()
        .map(|(i, &v)| (v as f64 * (1.0 + scale.data()[i % d] as f64) + shift.data()[i % d] as f64) as f32)
        .collect();
    Ok(be.make(&x.shape, out))
}

pub(super) fn gated_residual(be: &CpuBackend, x: &CpuTensor, gate: &CpuTensor, y: &CpuTensor) -> Result<CpuTensor> {
    const OP: &str = "gated_residual";
    need_f32(OP, x)?;
    need_act(OP, y)?;
    let (_, d) = rows_of(OP, x)?;
    if x.shape != y.shape {
        return shape_err(OP, format!("x {:?} and y {:?} differ", x.shape, y.shape));
    }
    need_vec(OP, "gate", gate, d)?;
    let out = x
        .data()
        .iter()
        .zip(y.data())
        .enumerate()
        .map(|(i, (&a, &b))| (a as f64 + gate.data()[i % d] as f64 * b as f64) as f32)
        .collect();
    Ok(be.make(&x.shape, out))
}

pub(super) fn unary(be: &CpuBackend, x: &CpuTensor, op: Unary) -> Result<CpuTensor> {
    need_f32("unary", x)?;
    let f = |v: f32| -> f32 {
        let v = v as f64;
        (match op {
            Unary::Gelu => gelu_tanh(v),
            Unary::Silu => silu(v),
            Unary::Sigmoid => 1.0 / (1.0 + (-v).exp()),
            Unary::GeluErf => 0.5 * v * (1.0 + libm::erf(v / std::f64::consts::SQRT_2)),
            Unary::Relu => v.max(0.0),
            Unary::Exp => v.exp(),
            Unary::ExpPlus1 => v.exp() + 1.0,
        }) as f32
    };
    Ok(be.make(&x.shape, x.data().iter().map(|&v| f(v)).collect()))
}

pub(super) fn binary(be: &CpuBackend, a: &CpuTensor, b: &CpuTensor, op: Binary) -> Result<CpuTensor> {
    const OP: &str = "binary";
    need_f32(OP, a)?;
    need_act(OP, b)?;
    if a.shape != b.shape {
        return shape_err(OP, format!("{op:?} of {:?} and {:?}: shapes differ", a.shape, b.shape));
    }
    let out = a
        .data()
        .iter()
        .zip(b.data())
        .map(|(&x, &y)| match op {
            Binary::Add => x + y,
            Binary::Mul => x * y,
        })
        .collect();
    Ok(be.make(&a.shape, out))
}
