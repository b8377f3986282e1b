//! 2D convolution with zero padding, one output plane per thread, one output row at a time.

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
    // One output plane (image bi, channel oc) at a time per thread. Every output value is one
    // f64 sum, bias first, then input channel by channel, kernel row by row, column by column
    // (taps over the padding skipped): the same order whatever the thread count. A whole output
    // row is accumulated at once, tap by tap, which keeps each value's order and lets the
    // inner loop run over contiguous columns instead of one long dependent chain per value.
    let plane = ho * wo;
    let threads = std::thread::available_parallelism().map_or(1, |t| t.get());
    let planes_per = (bn * o).div_ceil(threads).max(1);
    // The output columns whose tap kx lands inside the input row: lo..hi.
    let columns = |kx: usize| -> (usize, usize) {
        let lo = pad[2].saturating_sub(kx).div_ceil(stride);
        let end = wi + pad[2];
        let hi = if end > kx {
            (end - kx).div_ceil(stride).min(wo)
        } else {
            0
        };
        (lo.min(hi), hi)
    };
    if plane > 0 {
        std::thread::scope(|sc| {
            for (chunk, outs) in out.chunks_mut(planes_per * plane).enumerate() {
                sc.spawn(move || {
                    let mut acc = vec![0f64; wo];
                    for (lp, op) in outs.chunks_mut(plane).enumerate() {
                        let (bi, oc) = ((chunk * planes_per + lp) / o, (chunk * planes_per + lp) % o);
                        let bias = b.map_or(0.0, |b| b.data()[oc] as f64);
                        for (y, orow) in op.chunks_mut(wo).enumerate() {
                            acc.fill(bias);
                            for ic in 0..c {
                                let xplane = &xd[(bi * c + ic) * hi * wi..][..hi * wi];
                                let wk = &wd[(oc * c + ic) * kh * kw..][..kh * kw];
                                for ky in 0..kh {
                                    let iy = (y * stride + ky) as isize - pad[0] as isize;
                                    if iy < 0 || iy >= hi as isize {
                                        continue;
                                    }
                                    let xrow = &xplane[iy as usize * wi..][..wi];
                                    for kx in 0..kw {
                                        let wv = wk[ky * kw + kx] as f64;
                                        let (lo, hi_) = columns(kx);
                                        if lo == hi_ {
                                            continue;
                                        }
                                        // Input column of output column xx: xx * stride + kx - pad[2].
                                        let first = lo * stride + kx - pad[2];
                                        if stride == 1 {
                                            let xs = &xrow[first..first + (hi_ - lo)];
                                            for (a, &xv) in acc[lo..hi_].iter_mut().zip(xs) {
                                                *a += xv as f64 * wv;
                                            }
                                        } else {
                                            for (i, a) in acc[lo..hi_].iter_mut().enumerate() {
                                                *a += xrow[first + i * stride] as f64 * wv;
                                            }
                                        }
                                    }
                                }
                            }
                            for (v, a) in orow.iter_mut().zip(&acc) {
                                *v = *a as f32;
                            }
                        }
                    }
                });
            }
        });
    }
    Ok(be.make(&[bn, o, ho, wo], out))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::Backend;

    /// The per-value loop this file had before it accumulated rows: one f64 chain per output,
    /// bias, then channels, kernel rows and columns in order, padding taps skipped.
    fn per_value(x: &CpuTensor, w: &CpuTensor, b: Option<&CpuTensor>, stride: usize, pad: [usize; 4]) -> Vec<f32> {
        let (bn, c, hi, wi) = (x.shape[0], x.shape[1], x.shape[2], x.shape[3]);
        let (o, _, kh, kw) = (w.shape[0], w.shape[1], w.shape[2], w.shape[3]);
        let ho = (hi + pad[0] + pad[1] - kh) / stride + 1;
        let wo = (wi + pad[2] + pad[3] - kw) / stride + 1;
        let (xd, wd) = (x.data(), w.data());
        let mut out = vec![0f32; bn * o * ho * wo];
        for bi in 0..bn {
            for oc in 0..o {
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
                        out[((bi * o + oc) * ho + y) * wo + xx] = acc as f32;
                    }
                }
            }
        }
        out
    }

    fn values(n: usize, seed: u64) -> Vec<f32> {
        let mut s = seed.wrapping_mul(0x9e37_79b9_7f4a_7c15) | 1;
        (0..n)
            .map(|_| {
                s ^= s << 13;
                s ^= s >> 7;
                s ^= s << 17;
                ((s >> 40) as f32 / (1u64 << 24) as f32) * 2.0 - 1.0
            })
            .collect()
    }

    #[test]
    fn rows_at_a_time_equal_the_per_value_sums_bit_for_bit() {
        let be = CpuBackend::new();
        // (batch, channels in, h, w, channels out, kernel h, kernel w, stride, pad [t, b, l, r])
        let cases = [
            (1, 3, 7, 9, 4, 3, 3, 1, [1, 1, 1, 1]),
            (2, 5, 8, 6, 3, 3, 3, 2, [1, 1, 1, 1]),
            (1, 4, 9, 11, 2, 3, 3, 2, [0, 1, 0, 1]),
            (1, 2, 5, 5, 3, 1, 1, 1, [0, 0, 0, 0]),
            (1, 3, 6, 4, 2, 3, 5, 1, [2, 0, 4, 3]),
            (3, 2, 4, 13, 2, 2, 3, 3, [0, 0, 2, 0]),
            (1, 1, 3, 3, 1, 3, 3, 1, [4, 4, 4, 4]),
        ];
        for (i, &(bn, c, h, wd, o, kh, kw, stride, pad)) in cases.iter().enumerate() {
            let x = be
                .upload(&[bn, c, h, wd], &values(bn * c * h * wd, 3 * i as u64 + 1))
                .unwrap();
            let w = be
                .upload(&[o, c, kh, kw], &values(o * c * kh * kw, 3 * i as u64 + 2))
                .unwrap();
            let b = be.upload(&[o], &values(o, 3 * i as u64 + 3)).unwrap();
            for bias in [None, Some(&b)] {
                let got = conv2d(&be, &x, &w, bias, stride, pad).unwrap();
                let want = per_value(&x, &w, bias, stride, pad);
                let bits = |v: &[f32]| v.iter().map(|f| f.to_bits()).collect::<Vec<_>>();
                assert_eq!(bits(got.data()), bits(&want), "case {i} (bias {})", bias.is_some());
            }
        }
    }
}
