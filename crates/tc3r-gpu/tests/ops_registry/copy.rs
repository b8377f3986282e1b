//! Registry cases of the copy family: `permute`, `slice` and `concat`.

use rand_chacha::ChaCha8Rng;
use tc3r_gpu::DType;

use super::harness::{case, f16_act, inp, Case, Op};

fn slice(x: &[usize], axis: usize, start: usize, end: usize) -> Case {
    case(Op::Slice { axis, start, end }, vec![inp(x)], 1e-6)
}

fn permute(perm: &[usize], x: &[usize]) -> Case {
    case(Op::Permute(perm.to_vec()), vec![inp(x)], 1e-6)
}

/// Parts of these shapes concatenated along `axis`.
fn concat(axis: usize, parts: &[&[usize]]) -> Case {
    case(Op::Concat { axis }, parts.iter().map(|p| inp(p)).collect(), 1e-6)
}

pub(crate) fn cases(_: &mut ChaCha8Rng) -> Vec<Case> {
    use DType::F16;
    vec![
        permute(&[3, 1, 0, 2], &[2, 3, 4, 5]),
        permute(&[5, 4, 3, 2, 1, 0], &[2, 3, 2, 2, 3, 2]),
        permute(&[1, 0], &[37, 45]),
        slice(&[4, 37], 1, 5, 30),
        slice(&[3, 5, 7], 0, 1, 3),
        slice(&[2, 3, 32], 2, 0, 16),
        concat(1, &[&[2, 3, 4], &[2, 5, 4], &[2, 1, 4]]),
        concat(0, &[&[3, 7], &[2, 7]]),
        concat(2, &[&[2, 3, 4], &[2, 3, 5]]),
        // activations stored as f16: rows, and an even range of the (even) last axis; concat
        // likewise
        f16_act(slice(&[40, 96], 0, 7, 31), &[0], F16),
        f16_act(slice(&[6, 5, 20], 2, 4, 18), &[0], F16),
        f16_act(concat(0, &[&[7, 48], &[9, 48], &[2, 48]]), &[0, 1, 2], F16),
        f16_act(concat(1, &[&[5, 20], &[5, 6]]), &[0, 1], F16),
    ]
}

pub(crate) fn split_cases() -> Vec<(Case, bool)> {
    use DType::F16;
    vec![
        (permute(&[3, 1, 0, 2], &[6, 8, 10, 12]), true),
        (slice(&[40, 100], 1, 5, 60), true),
        (f16_act(concat(0, &[&[80, 100], &[70, 100]]), &[0, 1], F16), true),
        (f16_act(slice(&[80, 100], 0, 5, 60), &[0], F16), true),
        (concat(1, &[&[20, 50], &[20, 70]]), true),
    ]
}
