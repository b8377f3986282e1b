//! Registry cases of the attention family: `attention` (`attention_as`).

use rand::Rng;
use rand_chacha::ChaCha8Rng;
use tc3r_gpu::DType;

use super::harness::{case, f16_act, inp, random, Case, Op};

/// Attention of q [b, nq, h, d] over k [b, nk, h, d], v [b, nk, h, dv], scaled by 1 / sqrt(d).
pub(crate) fn attn(b: usize, nq: usize, nk: usize, h: usize, d: usize, dv: usize) -> Case {
    case(
        Op::Attention {
            scale: 1.0 / (d as f32).sqrt(),
        },
        vec![inp(&[b, nq, h, d]), inp(&[b, nk, h, d]), inp(&[b, nk, h, dv])],
        1e-4,
    )
}

pub(crate) fn cases(rng: &mut ChaCha8Rng) -> Vec<Case> {
    use DType::{F16, F32};
    let mut v = vec![
        // odd token counts, head dim 128, VAE mid-block (d = channels = 384 over 6x10)
        attn(1, 37, 29, 2, 64, 64),
        attn(2, 50, 70, 2, 128, 128),
        attn(1, 60, 60, 1, 384, 384),
        attn(1, 20, 33, 3, 45, 48),
        attn(1, 17, 5, 1, 32, 200),
    ];
    for _ in 0..2 {
        let (nq, nk, h) = (rng.gen_range(1..70), rng.gen_range(1..70), rng.gen_range(1..3));
        let d = rng.gen_range(1..140);
        v.push(random(attn(1, nq, nk, h, d, d)));
    }
    // activations stored as f16: self (q, k, v f16), cross (q f16, k/v f32); d % 4 == 0 and
    // not; f16 out
    v.extend([
        f16_act(attn(1, 70, 90, 2, 128, 128), &[0, 1, 2], F32),
        f16_act(attn(1, 37, 45, 3, 22, 22), &[0, 1, 2], F32),
        f16_act(attn(2, 17, 9, 1, 16, 16), &[0], F32),
        f16_act(attn(1, 20, 64, 2, 32, 40), &[1, 2], F32),
        f16_act(attn(1, 70, 90, 2, 128, 128), &[0, 1, 2], F16),
        f16_act(attn(1, 37, 45, 3, 22, 22), &[0], F16),
        f16_act(attn(1, 20, 40, 1, 32, 200), &[0, 1, 2], F16),
    ]);
    v
}

pub(crate) fn split_cases() -> Vec<(Case, bool)> {
    use DType::{F16, F32};
    vec![
        // queries split; keys split (merged by log-sum-exp); batched; dv over several chunks
        (attn(1, 100, 130, 2, 16, 16), false),
        (attn(2, 64, 64, 1, 32, 32), false),
        (attn(1, 40, 50, 1, 32, 200), false),
        (attn(1, 300, 20, 1, 8, 8), true),
        (f16_act(attn(1, 100, 260, 2, 16, 16), &[0, 1, 2], F32), false),
        (f16_act(attn(1, 300, 20, 1, 8, 8), &[0], F32), true),
        (f16_act(attn(1, 100, 260, 2, 16, 16), &[0, 1, 2], F16), false),
    ]
}
