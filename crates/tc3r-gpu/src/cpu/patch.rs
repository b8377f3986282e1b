//! Patchify and unpatchify of the DiT, as index loops.

use super::{need_f32, CpuBackend, CpuTensor};
use crate::error::{shape_err, Result};

pub(super) fn patchify(be: &CpuBackend, x: &CpuTensor, frames: usize, h: usize, w: usize) -> Result<CpuTensor> {
    const OP: &str = "patchify";
    need_f32(OP, x)?;
    if x.shape.len() != 4 || x.shape[1..] != [frames, h, w] || !h.is_multiple_of(2) || !w.is_multiple_of(2) {
        return shape_err(
            OP,
            format!("x must be [C, {frames}, {h}, {w}] with even h, w, got {:?}", x.shape),
        );
    }
    let c = x.shape[0];
    let (hp, wp) = (h / 2, w / 2);
    let mut out = vec![0f32; frames * hp * wp * c * 4];
    for f in 0..frames {
        for r in 0..hp {
            for col in 0..wp {
                let tok = (f * hp + r) * wp + col;
                for ci in 0..c {
                    for ph in 0..2 {
                        for pw in 0..2 {
                            let src = ((ci * frames + f) * h + 2 * r + ph) * w + 2 * col + pw;
                            out[tok * c * 4 + ci * 4 + ph * 2 + pw] = x.data()[src];
                        }
                    }
                }
            }
        }
    }
    Ok(be.make(&[frames * hp * wp, c * 4], out))
}

pub(super) fn unpatchify(be: &CpuBackend, x: &CpuTensor, frames: usize, hp: usize, wp: usize) -> Result<CpuTensor> {
    const OP: &str = "unpatchify";
    need_f32(OP, x)?;
    if x.shape.len() != 2 || x.shape[0] != frames * hp * wp || !x.shape[1].is_multiple_of(4) {
        return shape_err(
            OP,
            format!(
                "x must be [{}, 4*C] for {frames} frames of {hp}x{wp} patches, got {:?}",
                frames * hp * wp,
                x.shape
            ),
        );
    }
    let c = x.shape[1] / 4;
    let (h, w) = (2 * hp, 2 * wp);
    let mut out = vec![0f32; c * frames * h * w];
    for f in 0..frames {
        for r in 0..hp {
            for col in 0..wp {
                let tok = (f * hp + r) * wp + col;
                for ph in 0..2 {
                    for pw in 0..2 {
                        for ci in 0..c {
                            let dst = ((ci * frames + f) * h + 2 * r + ph) * w + 2 * col + pw;
                            out[dst] = x.data()[tok * 4 * c + (ph * 2 + pw) * c + ci];
                        }
                    }
                }
            }
        }
    }
    Ok(be.make(&[c, frames, h, w], out))
}
