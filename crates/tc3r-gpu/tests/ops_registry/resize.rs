//! Registry cases of the resize family: `resize_bilinear`.

use rand_chacha::ChaCha8Rng;

use super::harness::{case, inp, Case, Op};

/// Bilinear resize with aligned corners of `x` [B, C, H, W] to `h x w`.
fn resize(x: &[usize], h: usize, w: usize) -> Case {
    case(Op::ResizeBilinear { h, w }, vec![inp(x)], 1e-6)
}

pub(crate) fn cases(_: &mut ChaCha8Rng) -> Vec<Case> {
    vec![
        // bilinear, corners aligned: DPT's x2 fusion steps, to the image size, down, 1-pixel sides
        resize(&[1, 8, 2, 3], 4, 6),
        resize(&[1, 5, 4, 6], 8, 12),
        resize(&[2, 3, 32, 48], 56, 84),
        resize(&[1, 4, 9, 7], 5, 3),
        resize(&[1, 2, 1, 5], 3, 1),
        resize(&[1, 3, 6, 1], 1, 4),
    ]
}

pub(crate) fn split_cases() -> Vec<(Case, bool)> {
    vec![(resize(&[20, 2, 8, 8], 16, 16), true)]
}
