//! Registry cases of the rope family: `rope3d`, `rope2d`.

use rand_chacha::ChaCha8Rng;
use tc3r_gpu::DType;

use super::harness::{case, f16_act, inp, Case, Fill, Input, Op};

/// RoPE of `x` [n, h, d] at integer positions below 24.
fn rope(n: usize, h: usize, d: usize) -> Case {
    let pos = Input {
        shape: vec![n, 3],
        dtype: DType::F32,
        fill: Fill::Int(24),
    };
    case(Op::Rope { theta: 10000.0 }, vec![inp(&[n, h, d]), pos], 1e-4)
}

/// 2D RoPE of `n` tokens (positions 0..40, DA3's patch grid at 518) with frequency 100.
fn rope2d(n: usize, h: usize, d: usize) -> Case {
    let pos = Input {
        shape: vec![n, 2],
        dtype: DType::F32,
        fill: Fill::Int(40),
    };
    case(Op::Rope2d { theta: 100.0 }, vec![inp(&[n, h, d]), pos], 1e-5)
}

pub(crate) fn cases(_: &mut ChaCha8Rng) -> Vec<Case> {
    vec![
        // head dim 128 (44/42/42), 48, 24
        rope(12, 2, 128),
        rope(7, 3, 48),
        rope(5, 1, 24),
        f16_act(rope(23, 3, 128), &[0], DType::F16),
        f16_act(rope(9, 2, 24), &[0], DType::F16),
        // rope2d: DA3's head dim 64 (two halves of 16 pairs), the small goldens' 12, and 4
        rope2d(25, 16, 64),
        rope2d(7, 2, 12),
        rope2d(3, 1, 4),
    ]
}

pub(crate) fn split_cases() -> Vec<(Case, bool)> {
    vec![
        (rope(200, 2, 24), true),
        (f16_act(rope(200, 2, 24), &[0], DType::F16), true),
        (rope2d(300, 2, 12), true),
    ]
}
