//! Bilinear resize with aligned corners.

use super::{need_f32, need_rank, CpuBackend, CpuTensor};
use crate::error::{shape_err, Result};

pub(super) fn resize_bilinear(be: &CpuBackend, x: &CpuTensor, h: usize, w: usize) -> Result<CpuTensor> {
    const OP: &str = "resize_bilinear";
    need_f32(OP, x)?;
    need_rank(OP, "x", x, 4)?;
    let (b, c, hi, wi) = (x.shape[0], x.shape[1], x.shape[2], x.shape[3]);
    if h == 0 || w == 0 || hi == 0 || wi == 0 {
        return shape_err(OP, format!("x {:?} to {h} x {w}: sizes must be positive", x.shape));
    }
    // (lower tap, upper tap, weight of the upper) per output index, corners aligned; the
    // source coordinate in f32 as PyTorch forms it (the blend in f64)
    let taps = |n_in: usize, n_out: usize| -> Vec<(usize, usize, f64)> {
        let step = if n_out > 1 {
            (n_in - 1) as f32 / (n_out - 1) as f32
        } else {
            0.0
        };
        (0..n_out)
            .map(|o| {
                let src = step * o as f32;
                let i0 = (src.floor() as usize).min(n_in - 1);
                (i0, (i0 + 1).min(n_in - 1), (src - i0 as f32).clamp(0.0, 1.0) as f64)
            })
            .collect()
    };
    let (ty, tx) = (taps(hi, h), taps(wi, w));
    let mut out = vec![0f32; b * c * h * w];
    for (plane, o) in out.chunks_mut(h * w).enumerate() {
        let src = &x.data()[plane * hi * wi..(plane + 1) * hi * wi];
        for (y, &(y0, y1, fy)) in ty.iter().enumerate() {
            for (xx, &(x0, x1, fx)) in tx.iter().enumerate() {
                let at = |r: usize, col: usize| src[r * wi + col] as f64;
                let top = (1.0 - fx) * at(y0, x0) + fx * at(y0, x1);
                let bot = (1.0 - fx) * at(y1, x0) + fx * at(y1, x1);
                o[y * w + xx] = ((1.0 - fy) * top + fy * bot) as f32;
            }
        }
    }
    Ok(be.make(&[b, c, h, w], out))
}
