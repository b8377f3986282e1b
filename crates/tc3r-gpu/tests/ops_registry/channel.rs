//! Registry cases of the channel family: `channel_mean` and `channel_rms_norm`.

use rand_chacha::ChaCha8Rng;

use super::harness::{case, inp, Case, Op};

/// Channel RMS norm of `x` [B, C, H, W] with its gamma [C].
fn channel_rms_norm(x: &[usize], silu: bool) -> Case {
    case(Op::ChannelRmsNorm { silu }, vec![inp(x), inp(&[x[1]])], 1e-5)
}

fn channel_mean(x: &[usize]) -> Case {
    case(Op::ChannelMean, vec![inp(x)], 1e-5)
}

pub(crate) fn cases(_: &mut ChaCha8Rng) -> Vec<Case> {
    vec![
        channel_mean(&[2, 5, 37]),
        channel_mean(&[1, 3, 60]),
        // (+silu)
        channel_rms_norm(&[1, 96, 6, 10], false),
        channel_rms_norm(&[1, 384, 6, 10], true),
        channel_rms_norm(&[2, 5, 3, 7], true),
        // several images, pixels in whole vec4s (the V4 path), odd channels
        channel_rms_norm(&[3, 7, 4, 6], false),
    ]
}

pub(crate) fn split_cases() -> Vec<(Case, bool)> {
    vec![
        (channel_rms_norm(&[2, 12, 12, 20], true), true),
        (channel_rms_norm(&[12, 16, 3, 5], false), true),
        (channel_mean(&[2, 12, 240]), true),
        (channel_mean(&[6, 4, 96]), true),
    ]
}
