//! Registry cases of the upsample family: `upsample_nearest2`.

use rand_chacha::ChaCha8Rng;

use super::harness::{case, inp, Case, Op};

pub(crate) fn cases(_: &mut ChaCha8Rng) -> Vec<Case> {
    vec![
        case(Op::Upsample, vec![inp(&[1, 3, 5, 7])], 1e-6),
        case(Op::Upsample, vec![inp(&[2, 4, 6, 10])], 1e-6),
    ]
}

pub(crate) fn split_cases() -> Vec<(Case, bool)> {
    vec![(case(Op::Upsample, vec![inp(&[2, 4, 12, 20])], 1e-6), true)]
}
