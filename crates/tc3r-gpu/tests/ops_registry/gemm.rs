//! Registry cases of the GEMM family: `linear` (`linear_as`), `lora_merge` and
//! `lora_merge_host`.

use rand::Rng;
use rand_chacha::ChaCha8Rng;
use tc3r_gpu::{Act, DType};

use super::harness::{case, f16_act, inp, random, winp, Case, Op};

/// `x` [m.., k] times a weight [n, k] of `dt`, with a bias [n] or not.
pub(crate) fn linear(m: &[usize], k: usize, n: usize, dt: DType, bias: bool, act: Act) -> Case {
    let mut xs = m.to_vec();
    xs.push(k);
    let mut ins = vec![inp(&xs), winp(&[n, k], dt)];
    if bias {
        ins.push(inp(&[n]));
    }
    case(Op::Linear { bias, act }, ins, 1e-4)
}

pub(crate) fn cases(rng: &mut ChaCha8Rng) -> Vec<Case> {
    use DType::{BF16, F16, F32};
    let mut v = vec![
        // odd sizes, aligned sizes, activations, weight dtypes, leading dims, model shapes
        linear(&[37], 45, 29, F32, true, Act::None),
        linear(&[37], 45, 29, F32, false, Act::Gelu),
        linear(&[37], 45, 29, F32, true, Act::Silu),
        linear(&[64], 128, 96, F32, true, Act::None),
        linear(&[2, 5], 48, 40, F32, true, Act::Gelu),
        linear(&[1], 256, 1536, F32, true, Act::Silu),
        linear(&[24], 1536, 256, F32, true, Act::None),
        linear(&[37], 45, 29, F16, true, Act::None),
        linear(&[37], 45, 29, BF16, true, Act::Gelu),
        linear(&[33], 64, 70, F16, false, Act::None),
        linear(&[33], 64, 70, BF16, true, Act::Silu),
        linear(&[3], 7, 5, F16, true, Act::None),
        // enough 128 x 128 output tiles for the GPU family's large-tile GEMM (odd edges too)
        linear(&[2047], 37, 2049, F32, true, Act::Gelu),
        linear(&[2100], 24, 2050, BF16, false, Act::None),
        // lora merge, w in every dtype
        case(
            Op::LoraMerge { scale: 0.5 },
            vec![inp(&[29, 45]), inp(&[29, 4]), inp(&[4, 45])],
            1e-4,
        ),
        case(
            Op::LoraMerge { scale: 1.0 },
            vec![winp(&[64, 96], BF16), inp(&[64, 8]), inp(&[8, 96])],
            // stored as bf16: one rounding step apart at most (2^-7 of the largest value)
            8e-3,
        ),
        case(
            Op::LoraMerge { scale: 2.0 },
            vec![winp(&[40, 33], F16), inp(&[40, 3]), inp(&[3, 33])],
            // stored as f16: one rounding step apart at most (2^-10 of the largest value)
            1e-3,
        ),
        // lora merge, pairs in bf16/f16 as released (widened on the device), odd rank
        case(
            Op::LoraMerge { scale: 1.0 },
            vec![winp(&[72, 40], BF16), winp(&[72, 16], BF16), winp(&[16, 40], BF16)],
            8e-3,
        ),
        case(
            Op::LoraMerge { scale: 1.0 },
            vec![inp(&[24, 56]), winp(&[24, 5], BF16), winp(&[5, 56], F16)],
            1e-4,
        ),
        case(
            Op::LoraMerge { scale: 0.25 },
            vec![winp(&[33, 17], F16), winp(&[33, 64], F16), winp(&[64, 17], BF16)],
            1e-3,
        ),
        // A with an odd element count (its transposed half copy ends in a half-used word)
        case(
            Op::LoraMerge { scale: 1.5 },
            vec![inp(&[40, 33]), inp(&[40, 3]), winp(&[3, 33], BF16)],
            1e-4,
        ),
        // the same merge from host bytes: f32, and bf16 as released (a weight rounded to bf16
        // may land one step from the reference's: 2^-7 of the largest value)
        case(
            Op::LoraMergeHost { scale: 0.5 },
            vec![inp(&[29, 45]), inp(&[29, 4]), inp(&[4, 45])],
            1e-4,
        ),
        case(
            Op::LoraMergeHost { scale: 1.0 },
            vec![winp(&[72, 40], BF16), winp(&[72, 16], BF16), winp(&[16, 40], BF16)],
            8e-3,
        ),
        case(
            Op::LoraMergeHost { scale: 0.25 },
            vec![winp(&[33, 17], F16), winp(&[33, 64], F16), winp(&[64, 17], BF16)],
            1e-3,
        ),
    ];
    // a few random shapes per run, from the seeded generator
    for _ in 0..3 {
        let (m, k, n) = (rng.gen_range(1..80), rng.gen_range(1..90), rng.gen_range(1..80));
        let dt = [F32, F16, BF16][rng.gen_range(0..3)];
        v.push(random(linear(&[m], k, n, dt, rng.gen_bool(0.5), Act::None)));
    }
    // activations stored as f16: f16 x (vector path K % 8, K % 4 only, scalar path), f16 out,
    // both
    v.extend([
        f16_act(linear(&[37], 64, 30, F32, true, Act::None), &[0], F32),
        f16_act(linear(&[37], 44, 30, F32, true, Act::Gelu), &[0], F16),
        f16_act(linear(&[33], 45, 30, F16, false, Act::None), &[0], F16),
        f16_act(linear(&[2, 9], 64, 70, BF16, true, Act::Silu), &[], F16),
        f16_act(linear(&[65], 128, 96, BF16, true, Act::Gelu), &[0], F16),
        f16_act(linear(&[2047], 40, 2050, F32, true, Act::None), &[0], F16),
    ]);
    v
}

pub(crate) fn split_cases() -> Vec<(Case, bool)> {
    use DType::{BF16, F16, F32};
    vec![
        (linear(&[300], 40, 20, F32, true, Act::Gelu), true),
        (linear(&[7, 30], 64, 24, BF16, false, Act::None), true),
        (linear(&[130], 45, 29, F16, true, Act::Silu), true),
        (f16_act(linear(&[300], 40, 20, F32, true, Act::Gelu), &[0], F16), true),
        (f16_act(linear(&[130], 45, 30, F16, true, Act::None), &[0], F32), true),
    ]
}
