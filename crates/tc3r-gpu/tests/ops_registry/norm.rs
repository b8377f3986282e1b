//! Registry cases of the norm family: `layer_norm` (`layer_norm_as`), `rms_norm` and
//! `layer_norm_modulate` (`layer_norm_modulate_as`).

use rand::Rng;
use rand_chacha::ChaCha8Rng;
use tc3r_gpu::DType;

use super::harness::{case, f16_act, inp, random, Case, Op};

/// LayerNorm of `x` with the optional affine vectors of its last axis.
fn layer_norm(x: &[usize], weight: bool, bias: bool) -> Case {
    let d = x.last().copied().unwrap_or(1);
    let mut ins = vec![inp(x)];
    ins.extend((0..weight as usize + bias as usize).map(|_| inp(&[d])));
    case(Op::LayerNorm { weight, bias }, ins, 1e-4)
}

/// RMSNorm of `x` [rows, d] with its weight [d].
fn rms_norm(x: &[usize]) -> Case {
    let d = x[x.len() - 1];
    case(Op::RmsNorm, vec![inp(x), inp(&[d])], 1e-4)
}

/// LayerNorm + modulate of `x` [rows, d] with its shift and scale [d].
fn layer_norm_modulate(x: &[usize]) -> Case {
    let d = x[x.len() - 1];
    case(Op::LayerNormModulate, vec![inp(x), inp(&[d]), inp(&[d])], 1e-4)
}

pub(crate) fn cases(rng: &mut ChaCha8Rng) -> Vec<Case> {
    use DType::{F16, F32};
    let mut v = vec![
        // width-1536 rows as in the DiT, odd widths
        layer_norm(&[7, 1536], true, true),
        layer_norm(&[7, 1536], false, false),
        layer_norm(&[3, 37], true, false),
        layer_norm(&[2, 2, 45], false, true),
        rms_norm(&[5, 1536]),
        rms_norm(&[3, 45]),
        layer_norm_modulate(&[6, 1536]),
        layer_norm_modulate(&[4, 37]),
    ];
    for _ in 0..2 {
        let (r, d) = (rng.gen_range(1..9), rng.gen_range(1..300));
        v.push(random(layer_norm(&[r, d], true, true)));
    }
    // activations stored as f16: f32 -> f16, f16 -> f16, f16 -> f32 (odd row counts, D below
    // and above WG)
    v.extend([
        f16_act(layer_norm(&[7, 48], true, true), &[], F16),
        f16_act(layer_norm(&[5, 1536], true, true), &[0], F16),
        f16_act(layer_norm(&[9, 30], false, false), &[0], F32),
        f16_act(layer_norm_modulate(&[11, 1536]), &[], F16),
        f16_act(layer_norm_modulate(&[3, 46]), &[0], F16),
        f16_act(rms_norm(&[13, 1536]), &[0], F16),
        f16_act(rms_norm(&[6, 34]), &[0], F16),
    ]);
    v
}

pub(crate) fn split_cases() -> Vec<(Case, bool)> {
    use DType::F16;
    vec![
        (layer_norm(&[300, 37], true, true), true),
        (rms_norm(&[200, 45]), true),
        (layer_norm_modulate(&[100, 48]), true),
        (f16_act(layer_norm(&[300, 38], true, true), &[], F16), true),
        (f16_act(rms_norm(&[200, 46]), &[0], F16), true),
        (f16_act(layer_norm_modulate(&[100, 48]), &[0], F16), true),
    ]
}
