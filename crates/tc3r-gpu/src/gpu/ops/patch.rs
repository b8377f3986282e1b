//! Patchify and unpatchify of the DiT: permuted strided copies (`copy.wgsl`, through
//! [`StridedCopy::permuted`]) between a video latent [C, F, h, w] and its tokens.

use super::copy::{contiguous_strides, StridedCopy};
use super::{shape_err, want_f32};
use crate::gpu::{GpuBackend, GpuTensor};
use crate::Result;

pub(crate) fn patchify(be: &GpuBackend, x: &GpuTensor, frames: usize, h: usize, w: usize) -> Result<GpuTensor> {
    const OP: &str = "patchify";
    want_f32(OP, "x", x)?;
    let [c, f, hh, ww] = x.shape[..] else {
        return shape_err(OP, format!("x {:?} must be [C, F, h, w]", x.shape));
    };
    if f != frames || hh != h || ww != w || !h.is_multiple_of(2) || !w.is_multiple_of(2) {
        return shape_err(
            OP,
            format!("x {:?} must be [C, {frames}, {h}, {w}] with h and w even", x.shape),
        );
    }
    let (hp, wp) = (h / 2, w / 2);
    // view [C, F, hp, 2, wp, 2] -> [F, hp, wp, C, 2, 2]
    let view = [c, f, hp, 2, wp, 2];
    StridedCopy::permuted(
        be,
        OP,
        x,
        &view,
        &contiguous_strides(&view),
        &[1, 2, 4, 0, 3, 5],
        &[f * hp * wp, c * 4],
    )
}

pub(crate) fn unpatchify(be: &GpuBackend, x: &GpuTensor, frames: usize, hp: usize, wp: usize) -> Result<GpuTensor> {
    const OP: &str = "unpatchify";
    want_f32(OP, "x", x)?;
    let [n, feat] = x.shape[..] else {
        return shape_err(OP, format!("x {:?} must be [F * hp * wp, 4 C]", x.shape));
    };
    if n != frames * hp * wp || feat % 4 != 0 {
        return shape_err(OP, format!("x {:?} must be [{frames} * {hp} * {wp}, 4 C]", x.shape));
    }
    let c = feat / 4;
    // view [F, hp, wp, 2, 2, C] -> [C, F, hp, ph, wp, pw]
    let view = [frames, hp, wp, 2, 2, c];
    StridedCopy::permuted(
        be,
        OP,
        x,
        &view,
        &contiguous_strides(&view),
        &[5, 0, 1, 3, 2, 4],
        &[c, frames, 2 * hp, 2 * wp],
    )
}
