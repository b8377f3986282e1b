//! 2D convolution with zero padding, one output plane per thread.

use super::{need_f32, need_rank, need_vec, CpuBackend, CpuTensor};
use crate::error::{shape_err, Result};

pub(super) fn conv2d(
    be: &CpuBackend,
    x: &CpuTensor,
    w: &CpuTensor,
    b: Option<&CpuTensor>,
    stride: usize,
    pad: [usize; 4],
) -> Result<CpuTensor> {
    const OP: &str = "conv2d";
    need_f32(OP, x)?;
    need_rank(OP, "x", x, 4)?;
    need_rank(OP, "w", w, 4)?;
    let (bn, c, hi, wi) = (x.shape[0], x.shape[1], x.shape[2], x.shape[3]);
    let (o, cw, kh, kw) = (w.shape[0], w.shape[1], w.shape[2], w.shape[3]);
    if c != cw {
        return shape_err(
            OP,
            format!("x {:?} has {c} channels, w {:?} expects {cw}", x.shape, w.shape),
        );
    }
    if stride == 0 || hi + pad[0] + pad[1] < kh || wi + pad[2] + pad[3] < kw {
        return shape_err(
            OP,
            format!(
                "x {:?}, w {:?}, stride {stride}, pad {pad:?}: kernel larger than padded input or zero stride",
                x.shape, w.shape
            ),
        );
    }
    if let Some(b) = b {
        need_vec(OP, "bias", b, o)?;
    }
    let ho = (hi + pad[0] + pad[1] - kh) / stride + 1;
    let wo = (wi + pad[2] + pad[3] - kw) / stride + 1;
    let (xd, wd) = (x.data(), w.data());
    let mut out = vec![0f32; bn * o * ho * wo];
    // One output plane (image bi, channel oc) at a time per thread; every value is the
    // same f64 sum in the same order whatever the thread count.
    let plane = ho * wo;
    let threads = std::thread::available_parallelism().map_or(1, |t| t.get());
    let planes_per = (bn * o).div_ceil(threads).max(1);
    if plane > 0 {
        std::thread::scope(|sc| {
            for (chunk, outs) in out.chunks_mut(planes_per * plane).enumerate() {
                sc.spawn(move || {
                    for (lp, op) in outs.chunks_mut(plane).enumerate() {
                        let (bi, oc) = ((chunk * planes_per + lp) / o, (chunk * planes_per + lp) % o);
                        for y in 0..ho {
                            for xx in 0..wo {
                                let mut acc = b.map_or(0.0, |b| b.data()[oc] as f64);
                                for ic in 0..c {
                                    for ky in 0..kh {
                                        let iy = (y * stride + ky) as isize - pad[0] as isize;
                                        if iy < 0 || iy >= hi as isize {
                                            continue;
                                        }
                                        for kx in 0..kw {
                                            let ix = (xx * stride + kx) as isize - pad[2] as isize;
                                            if ix < 0 || ix >= wi as isize {
                                                continue;
                                            }
                                            acc += xd[((bi * c + ic) * hi + iy as usize) * wi + ix as usize] as f64
                                                * wd[((oc * c + ic) * kh + ky) * kw + kx] as f64;
                                        }
                                    }
                                }
                                op[y * wo + xx] = acc as f32;
                            }
                        }
                    }
                });
            }
        });
    }
    Ok(be.make(&[bn, o, ho, wo], out))
}
