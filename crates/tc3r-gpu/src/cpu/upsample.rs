//! Nearest-neighbour x2 upsampling.

use super::{need_f32, need_rank, CpuBackend, CpuTensor};
use crate::error::Result;

pub(super) fn upsample_nearest2(be: &CpuBackend, x: &CpuTensor) -> Result<CpuTensor> {
    const OP: &str = "upsample_nearest2";
    need_f32(OP, x)?;
    need_rank(OP, "x", x, 4)?;
    let (bc, h, w) = (x.shape[0] * x.shape[1], x.shape[2], x.shape[3]);
    let mut out = vec![0f32; bc * 4 * h * w];
    for i in 0..bc {
        for y in 0..2 * h {
            for xx in 0..2 * w {
                out[(i * 2 * h + y) * 2 * w + xx] = x.data()[(i * h + y / 2) * w + xx / 2];
            }
        }
    }
    Ok(be.make(&[x.shape[0], x.shape[1], 2 * h, 2 * w], out))
}
