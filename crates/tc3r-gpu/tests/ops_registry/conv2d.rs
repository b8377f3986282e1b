//! Registry cases of the conv2d family: `conv2d`, with weights as given and prepared by
//! `upload_conv2d_weight`.

use rand::Rng;
use rand_chacha::ChaCha8Rng;
use tc3r_gpu::DType;

use super::harness::{case, inp, random, winp, Case, Op};

/// A convolution of `x` [B, C, H, W] by `o` output channels of a k x k kernel of `dt` (the
/// weight [o, C, k, k]), with a bias [o] or not.
fn conv(x: [usize; 4], (o, k): (usize, usize), stride: usize, pad: [usize; 4], dt: DType, bias: bool) -> Case {
    let mut ins = vec![inp(&x), winp(&[o, x[1], k, k], dt)];
    if bias {
        ins.push(inp(&[o]));
    }
    case(Op::Conv2d { bias, stride, pad }, ins, 1e-4)
}

/// A [`conv`] case with the weight from `upload_conv2d_weight` (see `Case::prepared`).
fn prepared(mut cs: Case) -> Case {
    cs.prepared = true;
    cs.label = "prepared".into();
    cs
}

pub(crate) fn cases(rng: &mut ChaCha8Rng) -> Vec<Case> {
    use DType::{BF16, F16, F32};
    let same = [1; 4];
    let down = [0, 1, 0, 1];
    let mut v = vec![
        // VAE shapes at 6x10, 1x1, stride-2 downsample with [0,1,0,1], odd channels, dtypes
        conv([1, 96, 6, 10], (96, 3), 1, same, F32, true),
        conv([1, 192, 6, 10], (192, 3), 1, same, F32, true),
        conv([1, 384, 6, 10], (384, 3), 1, same, F32, true),
        conv([1, 96, 6, 10], (192, 1), 1, [0; 4], F32, true),
        conv([1, 32, 6, 10], (32, 1), 1, [0; 4], F32, true),
        conv([1, 96, 6, 10], (96, 3), 2, down, F32, true),
        conv([1, 3, 6, 10], (96, 3), 1, same, F32, true),
        conv([1, 96, 6, 10], (3, 3), 1, same, F32, true),
        conv([2, 5, 7, 9], (7, 3), 1, same, F32, false),
        conv([1, 5, 7, 9], (7, 3), 2, down, F32, false),
        conv([1, 96, 6, 10], (96, 3), 1, same, F16, true),
        conv([1, 96, 6, 10], (96, 3), 1, same, BF16, true),
        conv([1, 9, 5, 6], (11, 1), 1, [0; 4], BF16, false),
        // 3x3 stride 1 with aligned vec4 input rows (X4: W % 4 == 0, left padding 1), the weight
        // blocked per call and once at upload (its dtype kept, O padded to 8)
        conv([1, 8, 6, 8], (8, 3), 1, same, F16, true),
        prepared(conv([1, 8, 6, 8], (8, 3), 1, same, F16, true)),
        conv([1, 7, 5, 12], (13, 3), 1, same, F32, false),
        prepared(conv([1, 7, 5, 12], (13, 3), 1, same, F32, false)),
        conv([2, 16, 4, 16], (24, 3), 1, same, BF16, true),
        prepared(conv([2, 16, 4, 16], (24, 3), 1, same, BF16, true)),
        // prepared weights on the other paths: no X4 (W 10, 9), odd O, bf16, stride 2 and 1x1
        // (stored as given)
        prepared(conv([1, 96, 6, 10], (96, 3), 1, same, F16, true)),
        prepared(conv([1, 96, 6, 10], (3, 3), 1, same, F32, true)),
        prepared(conv([2, 5, 7, 9], (7, 3), 1, same, BF16, false)),
        prepared(conv([1, 96, 6, 10], (96, 3), 2, down, F16, true)),
        prepared(conv([1, 9, 5, 6], (11, 1), 1, [0; 4], BF16, false)),
        // 3x3 stride 2 on blocked weights (S2): aligned rows (X4: W % 4 == 0, left padding 0),
        // odd sizes, odd O, left padding 1, batches
        prepared(conv([2, 16, 8, 16], (24, 3), 2, down, BF16, true)),
        prepared(conv([1, 7, 9, 12], (13, 3), 2, down, F32, false)),
        prepared(conv([1, 8, 6, 8], (8, 3), 2, same, F32, true)),
        prepared(conv([3, 5, 11, 7], (9, 3), 2, down, F16, true)),
        prepared(conv([1, 32, 8, 40], (16, 3), 2, down, F32, true)),
        // 1x1 on 8-pixel vec4 pairs (PIX8: Ho * Wo % 8 == 0): batches, odd O, every dtype
        conv([2, 24, 4, 6], (40, 1), 1, [0; 4], BF16, true),
        conv([3, 16, 2, 4], (8, 1), 1, [0; 4], F16, false),
        conv([1, 96, 8, 12], (1152, 1), 1, [0; 4], F32, true),
        prepared(conv([2, 5, 4, 4], (3, 1), 1, [0; 4], F32, true)),
    ];
    for _ in 0..2 {
        let (cin, o) = (rng.gen_range(1..20), rng.gen_range(1..24));
        let (h, w) = (rng.gen_range(3..12), rng.gen_range(3..12));
        let (k, stride) = [(1, 1), (3, 1), (3, 2)][rng.gen_range(0..3)];
        let pad = if k == 1 {
            [0; 4]
        } else if stride == 2 {
            down
        } else {
            same
        };
        v.push(random(conv([1, cin, h, w], (o, k), stride, pad, F32, true)));
    }
    v
}

pub(crate) fn split_cases() -> Vec<(Case, bool)> {
    use DType::{BF16, F16, F32};
    let same = [1; 4];
    vec![
        // channel slabs (3x3 blocked per call and at upload, f16; 1x1; stride 2), image groups
        (conv([1, 12, 12, 20], (16, 3), 1, same, F32, true), false),
        (prepared(conv([1, 12, 12, 20], (16, 3), 1, same, F16, true)), false),
        (conv([2, 12, 12, 20], (13, 1), 1, [0; 4], F32, true), false),
        (conv([3, 12, 8, 8], (20, 1), 1, [0; 4], BF16, false), true),
        (conv([1, 12, 12, 20], (16, 3), 2, [0, 1, 0, 1], BF16, true), false),
        (
            prepared(conv([1, 12, 12, 20], (16, 3), 2, [0, 1, 0, 1], BF16, true)),
            false,
        ),
        (
            prepared(conv([1, 4, 48, 40], (6, 3), 2, [0, 1, 0, 1], F32, true)),
            false,
        ),
        (conv([6, 4, 8, 12], (6, 3), 1, same, F32, true), true),
        // output slabs starting inside a block of 8 of the blocked 3x3 weight (o0 = 4)
        (conv([1, 4, 24, 20], (6, 3), 1, same, F32, true), true),
        (prepared(conv([1, 4, 24, 20], (6, 3), 1, same, BF16, true)), true),
    ]
}
