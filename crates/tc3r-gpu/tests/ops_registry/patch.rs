//! Registry cases of the patch family: `patchify` and `unpatchify`.

use rand_chacha::ChaCha8Rng;

use super::harness::{case, inp, Case, Op};

fn patchify(c: usize, frames: usize, h: usize, w: usize) -> Case {
    case(Op::Patchify { frames, h, w }, vec![inp(&[c, frames, h, w])], 1e-6)
}

fn unpatchify(frames: usize, hp: usize, wp: usize, c: usize) -> Case {
    case(
        Op::Unpatchify { frames, hp, wp },
        vec![inp(&[frames * hp * wp, 4 * c])],
        1e-6,
    )
}

pub(crate) fn cases(_: &mut ChaCha8Rng) -> Vec<Case> {
    vec![
        patchify(4, 3, 6, 10),
        patchify(32, 1, 2, 4),
        unpatchify(3, 3, 5, 5),
        unpatchify(2, 1, 2, 32),
    ]
}

pub(crate) fn split_cases() -> Vec<(Case, bool)> {
    vec![(patchify(8, 3, 12, 20), true), (unpatchify(3, 6, 10, 8), true)]
}
