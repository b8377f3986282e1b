//! Registry cases of the embedding family: `timestep_embedding` (no inputs, so no split path).

use rand_chacha::ChaCha8Rng;

use super::harness::{case, Case, Op};

pub(crate) fn cases(_: &mut ChaCha8Rng) -> Vec<Case> {
    vec![
        case(Op::Timestep { t: 4.96875, dim: 256 }, vec![], 1e-5),
        case(Op::Timestep { t: 50.0, dim: 32 }, vec![], 1e-4),
    ]
}

pub(crate) fn split_cases() -> Vec<(Case, bool)> {
    Vec::new()
}
