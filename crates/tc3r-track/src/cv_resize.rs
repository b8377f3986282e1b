//! OpenCV's `cv::resize` on 8-bit interleaved images, reproduced bit for bit: the resampling
//! that Depth Anything 3's input processor applies (`INTER_CUBIC` when enlarging,
//! `INTER_AREA` when shrinking).
//!
//! Three resamplers, each the exact arithmetic of one OpenCV code path:
//! - [`CvInterpolation::Cubic`]: OpenCV's own `INTER_CUBIC` for `CV_8U` (what every build
//!   without Intel IPP computes: ARM Linux, Apple silicon, or `cv2.ipp.setUseIPP(False)`).
//!   Separable: a horizontal pass in integers with 11-bit coefficients (`A = -0.75`, replicated
//!   border), then a vertical pass whose first `8 * floor(width * cn / 8)` outputs of each row
//!   are computed in f32 (OpenCV's SSE vector loop) and the rest in integers (its scalar tail).
//! - [`CvInterpolation::CubicIpp`]: what the x86-64 OpenCV wheels compute for `INTER_CUBIC` on
//!   `CV_8U` by default, where the call goes to Intel IPP. IPP's code is closed; this is a
//!   separable f32 model of it (f64 source coordinates and coefficients rounded to f32,
//!   horizontal pass first, round to nearest even) that matches it on all but a few pixels in
//!   100 000 of ordinary images (each off by one level) and differs more on sources of 2 or 3
//!   pixels along an axis. The tests state the bound.
//! - [`CvInterpolation::Area`]: OpenCV's `INTER_AREA` for shrinking (IPP is not used for it):
//!   the exact 2 x 2 average `(a + b + c + d + 2) >> 2`, the integer-ratio box average
//!   `round(sum * (1 / area))`, and otherwise the fractional-coverage box filter computed in f32
//!   in OpenCV's order.
//!
//! Rounding follows OpenCV: `cvRound` is round half to even; float to `u8` saturates.

/// Which OpenCV resampler to reproduce.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum CvInterpolation {
    /// `INTER_CUBIC`, OpenCV's own fixed-point code (bit-exact).
    Cubic,
    /// `INTER_CUBIC` as the x86-64 wheels compute it through Intel IPP (a close model, see the
    /// module docs).
    CubicIpp,
    /// `INTER_AREA` for an output no larger than the input on both axes (bit-exact).
    Area,
}

/// Errors of [`resize_u8`].
#[derive(Debug, thiserror::Error, PartialEq, Eq)]
pub enum CvResizeError {
    /// A zero or overflowing size.
    #[error("cv_resize: bad size {in_h}x{in_w}x{channels} -> {out_h}x{out_w} ({detail})")]
    Size {
        in_h: usize,
        in_w: usize,
        out_h: usize,
        out_w: usize,
        channels: usize,
        detail: &'static str,
    },
    /// The source buffer does not hold `h * w * channels` bytes.
    #[error("cv_resize: source holds {len} bytes, {h}x{w}x{channels} needs {expected}")]
    Length {
        len: usize,
        h: usize,
        w: usize,
        channels: usize,
        expected: usize,
    },
    /// `INTER_AREA` asked to enlarge an axis (OpenCV then runs a bilinear variant, which is
    /// not reproduced here; Depth Anything 3 never asks for it).
    #[error("cv_resize: INTER_AREA enlarges {in_h}x{in_w} -> {out_h}x{out_w}; only shrinking is supported")]
    AreaEnlarges {
        in_h: usize,
        in_w: usize,
        out_h: usize,
        out_w: usize,
    },
}

/// Bits of the fixed-point cubic coefficients (`INTER_RESIZE_COEF_BITS`).
const COEF_BITS: u32 = 11;
/// `INTER_RESIZE_COEF_SCALE`.
const COEF_SCALE: f32 = (1 << COEF_BITS) as f32;
/// Lanes of OpenCV's `v_int16` in the baseline (SSE) build: the vertical cubic pass computes
/// whole groups of this many outputs in f32.
const VERTICAL_LANES: usize = 8;

/// Resize an interleaved 8-bit image `src` (`in_h` rows of `in_w` pixels of `channels` bytes)
/// to `out_h x out_w` as `cv2.resize(src, (out_w, out_h), interpolation=...)` does.
pub fn resize_u8(
    src: &[u8],
    in_h: usize,
    in_w: usize,
    channels: usize,
    out_h: usize,
    out_w: usize,
    interp: CvInterpolation,
) -> Result<Vec<u8>, CvResizeError> {
    let size_err = |detail| CvResizeError::Size {
        in_h,
        in_w,
        out_h,
        out_w,
        channels,
        detail,
    };
    if in_h == 0 || in_w == 0 || out_h == 0 || out_w == 0 || channels == 0 {
        return Err(size_err("every size must be positive"));
    }
    // OpenCV indexes with i32; refuse what it could not address.
    let limit = i32::MAX as usize;
    let in_len = in_h
        .checked_mul(in_w)
        .and_then(|n| n.checked_mul(channels))
        .filter(|&n| n <= limit)
        .ok_or_else(|| size_err("source too large"))?;
    out_h
        .checked_mul(out_w)
        .and_then(|n| n.checked_mul(channels))
        .filter(|&n| n <= limit)
        .ok_or_else(|| size_err("output too large"))?;
    if src.len() != in_len {
        return Err(CvResizeError::Length {
            len: src.len(),
            h: in_h,
            w: in_w,
            channels,
            expected: in_len,
        });
    }
    let img = Img {
        data: src,
        h: in_h,
        w: in_w,
        cn: channels,
    };
    Ok(match interp {
        CvInterpolation::Cubic => cubic_opencv(&img, out_h, out_w),
        CvInterpolation::CubicIpp => cubic_ipp(&img, out_h, out_w),
        CvInterpolation::Area => {
            if out_h > in_h || out_w > in_w {
                return Err(CvResizeError::AreaEnlarges {
                    in_h,
                    in_w,
                    out_h,
                    out_w,
                });
            }
            area(&img, out_h, out_w)
        }
    })
}

struct Img<'a> {
    data: &'a [u8],
    h: usize,
    w: usize,
    cn: usize,
}

/// `cvRound` of an f32: round half to even.
fn cv_round(v: f32) -> i32 {
    v.round_ties_even() as i32
}

fn sat_u8(v: i32) -> u8 {
    v.clamp(0, 255) as u8
}

/// OpenCV's `interpolateCubic` (f32, `A = -0.75`).
fn cubic_coeffs_f32(x: f32) -> [f32; 4] {
    const A: f32 = -0.75;
    let c0 = ((A * (x + 1.0) - 5.0 * A) * (x + 1.0) + 8.0 * A) * (x + 1.0) - 4.0 * A;
    let c1 = ((A + 2.0) * x - (A + 3.0)) * x * x + 1.0;
    let c2 = ((A + 2.0) * (1.0 - x) - (A + 3.0)) * (1.0 - x) * (1.0 - x) + 1.0;
    [c0, c1, c2, 1.0 - c0 - c1 - c2]
}

/// Per output index along one axis: the source index of tap 1 (`floor` of the source
/// coordinate) and the four 11-bit coefficients, as `cv::resize` prepares them.
fn cubic_taps_fixed(n_in: usize, n_out: usize) -> Vec<(i64, [i32; 4])> {
    let inv_scale = n_out as f64 / n_in as f64;
    let scale = 1.0 / inv_scale;
    (0..n_out)
        .map(|d| {
            let f = ((d as f64 + 0.5) * scale - 0.5) as f32;
            let s = f.floor();
            let c = cubic_coeffs_f32(f - s);
            let fixed = c.map(|v| cv_round(v * COEF_SCALE).clamp(i16::MIN as i32, i16::MAX as i32));
            (s as i64, fixed)
        })
        .collect()
}

fn clamp_index(i: i64, n: usize) -> usize {
    i.clamp(0, n as i64 - 1) as usize
}

fn cubic_opencv(img: &Img, out_h: usize, out_w: usize) -> Vec<u8> {
    let cn = img.cn;
    let tx = cubic_taps_fixed(img.w, out_w);
    let ty = cubic_taps_fixed(img.h, out_h);
    let row_len = out_w * cn;
    // Horizontal pass of every source row (integers, replicated border).
    let mut rows = vec![0i32; img.h * row_len];
    for y in 0..img.h {
        let s = &img.data[y * img.w * cn..(y + 1) * img.w * cn];
        let d = &mut rows[y * row_len..(y + 1) * row_len];
        for (dx, (sx, a)) in tx.iter().enumerate() {
            let idx = [0, 1, 2, 3].map(|k| clamp_index(sx - 1 + k, img.w));
            for c in 0..cn {
                d[dx * cn + c] = (0..4).map(|k| s[idx[k as usize] * cn + c] as i32 * a[k as usize]).sum();
            }
        }
    }
    let vec_end = (row_len / VERTICAL_LANES) * VERTICAL_LANES;
    let inv = 1.0f32 / (COEF_SCALE * COEF_SCALE);
    let mut out = vec![0u8; out_h * row_len];
    for (dy, (sy, b)) in ty.iter().enumerate() {
        let r = [0, 1, 2, 3].map(|k| {
            let y = clamp_index(sy - 1 + k, img.h);
            &rows[y * row_len..(y + 1) * row_len]
        });
        let o = &mut out[dy * row_len..(dy + 1) * row_len];
        let bf = b.map(|v| v as f32 * inv);
        for x in 0..vec_end {
            // v_muladd without FMA, innermost first: s0*b0 + (s1*b1 + (s2*b2 + s3*b3)).
            let t3 = r[3][x] as f32 * bf[3];
            let t2 = r[2][x] as f32 * bf[2] + t3;
            let t1 = r[1][x] as f32 * bf[1] + t2;
            let t0 = r[0][x] as f32 * bf[0] + t1;
            o[x] = sat_u8(cv_round(t0));
        }
        for x in vec_end..row_len {
            let sum: i64 = (0..4).map(|k| r[k][x] as i64 * b[k] as i64).sum();
            o[x] = sat_u8(((sum + (1 << 21)) >> 22) as i32);
        }
    }
    out
}

/// f32 taps of the IPP model along one axis: clamped source indices and coefficients.
fn cubic_taps_ipp(n_in: usize, n_out: usize) -> Vec<([usize; 4], [f32; 4])> {
    let scale = n_in as f64 / n_out as f64;
    (0..n_out)
        .map(|d| {
            let f = (d as f64 + 0.5) * scale - 0.5;
            let s = f.floor();
            let x = f - s;
            const A: f64 = -0.75;
            let c0 = ((A * (x + 1.0) - 5.0 * A) * (x + 1.0) + 8.0 * A) * (x + 1.0) - 4.0 * A;
            let c1 = ((A + 2.0) * x - (A + 3.0)) * x * x + 1.0;
            let c2 = ((A + 2.0) * (1.0 - x) - (A + 3.0)) * (1.0 - x) * (1.0 - x) + 1.0;
            let c3 = 1.0 - c0 - c1 - c2;
            let s = s as i64;
            (
                [0, 1, 2, 3].map(|k| clamp_index(s - 1 + k, n_in)),
                [c0 as f32, c1 as f32, c2 as f32, c3 as f32],
            )
        })
        .collect()
}

fn cubic_ipp(img: &Img, out_h: usize, out_w: usize) -> Vec<u8> {
    let cn = img.cn;
    let tx = cubic_taps_ipp(img.w, out_w);
    let ty = cubic_taps_ipp(img.h, out_h);
    let row_len = out_w * cn;
    let mut rows = vec![0f32; img.h * row_len];
    for y in 0..img.h {
        let s = &img.data[y * img.w * cn..(y + 1) * img.w * cn];
        let d = &mut rows[y * row_len..(y + 1) * row_len];
        for (dx, (i, c)) in tx.iter().enumerate() {
            for ch in 0..cn {
                let v = |k: usize| s[i[k] * cn + ch] as f32 * c[k];
                d[dx * cn + ch] = ((v(0) + v(1)) + v(2)) + v(3);
            }
        }
    }
    let mut out = vec![0u8; out_h * row_len];
    for (dy, (i, c)) in ty.iter().enumerate() {
        let o = &mut out[dy * row_len..(dy + 1) * row_len];
        for (x, o) in o.iter_mut().enumerate() {
            let v = |k: usize| rows[i[k] * row_len + x] * c[k];
            *o = sat_u8(cv_round(((v(0) + v(1)) + v(2)) + v(3)));
        }
    }
    out
}

fn area(img: &Img, out_h: usize, out_w: usize) -> Vec<u8> {
    let inv_x = out_w as f64 / img.w as f64;
    let inv_y = out_h as f64 / img.h as f64;
    let scale_x = 1.0 / inv_x;
    let scale_y = 1.0 / inv_y;
    // `saturate_cast<int>(double)` rounds to nearest.
    let is_x = scale_x.round_ties_even();
    let is_y = scale_y.round_ties_even();
    if (scale_x - is_x).abs() < f64::EPSILON && (scale_y - is_y).abs() < f64::EPSILON {
        area_fast(img, out_h, out_w, is_x as usize, is_y as usize)
    } else {
        area_general(img, out_h, out_w, scale_x, scale_y)
    }
}

/// `resizeAreaFast_`: integer ratios `sx x sy`.
fn area_fast(img: &Img, out_h: usize, out_w: usize, sx: usize, sy: usize) -> Vec<u8> {
    let cn = img.cn;
    let row = img.w * cn;
    let px = |y: usize, x: usize, c: usize| img.data[y * row + x * cn + c] as i32;
    let mut out = vec![0u8; out_h * out_w * cn];
    // Columns and rows whose whole block lies inside the source.
    let full_w = img.w / sx;
    let inv_area = 1.0f32 / (sx * sy) as f32;
    for dy in 0..out_h {
        let y0 = dy * sy;
        let full_row = y0 + sy <= img.h;
        for dx in 0..out_w {
            let x0 = dx * sx;
            for c in 0..cn {
                let o = &mut out[(dy * out_w + dx) * cn + c];
                if full_row && dx < full_w {
                    let mut sum = 0i32;
                    for yy in 0..sy {
                        for xx in 0..sx {
                            sum += px(y0 + yy, x0 + xx, c);
                        }
                    }
                    *o = if sx == 2 && sy == 2 && matches!(cn, 1 | 3 | 4) {
                        ((sum + 2) >> 2) as u8
                    } else {
                        sat_u8(cv_round(sum as f32 * inv_area))
                    };
                } else {
                    // A block cut by the border: the mean of the pixels inside.
                    let (mut sum, mut count) = (0i32, 0i32);
                    for yy in (y0..y0 + sy).take_while(|&y| y < img.h) {
                        for xx in (x0..x0 + sx).take_while(|&x| x < img.w) {
                            sum += px(yy, xx, c);
                            count += 1;
                        }
                    }
                    *o = if count == 0 {
                        0
                    } else {
                        sat_u8(cv_round(sum as f32 / count as f32))
                    };
                }
            }
        }
    }
    out
}

/// One entry of OpenCV's `DecimateAlpha` table: destination, source, weight.
struct Decimate {
    di: usize,
    si: usize,
    alpha: f32,
}

/// `computeResizeAreaTab` (in pixels; the caller multiplies by the channel count).
fn area_tab(n_in: usize, n_out: usize, scale: f64) -> Vec<Decimate> {
    let mut tab = Vec::with_capacity(n_in * 2);
    for d in 0..n_out {
        let fs1 = d as f64 * scale;
        let fs2 = fs1 + scale;
        let cell = scale.min(n_in as f64 - fs1);
        let mut s1 = fs1.ceil() as i64;
        let mut s2 = fs2.floor() as i64;
        s2 = s2.min(n_in as i64 - 1);
        s1 = s1.min(s2);
        if s1 as f64 - fs1 > 1e-3 {
            tab.push(Decimate {
                di: d,
                si: (s1 - 1) as usize,
                alpha: ((s1 as f64 - fs1) / cell) as f32,
            });
        }
        for s in s1..s2 {
            tab.push(Decimate {
                di: d,
                si: s as usize,
                alpha: (1.0 / cell) as f32,
            });
        }
        if fs2 - s2 as f64 > 1e-3 {
            tab.push(Decimate {
                di: d,
                si: s2 as usize,
                alpha: ((fs2 - s2 as f64).min(1.0).min(cell) / cell) as f32,
            });
        }
    }
    tab
}

/// `resizeArea_<uchar, float>`: fractional box filter in f32.
fn area_general(img: &Img, out_h: usize, out_w: usize, scale_x: f64, scale_y: f64) -> Vec<u8> {
    let cn = img.cn;
    let xtab = area_tab(img.w, out_w, scale_x);
    let ytab = area_tab(img.h, out_h, scale_y);
    let width = out_w * cn;
    let mut out = vec![0u8; out_h * width];
    let mut buf = vec![0f32; width];
    let mut sum = vec![0f32; width];
    let flush = |out: &mut [u8], dy: usize, sum: &[f32]| {
        for (o, &s) in out[dy * width..(dy + 1) * width].iter_mut().zip(sum) {
            *o = sat_u8(cv_round(s));
        }
    };
    let mut prev_dy = ytab[0].di;
    for e in &ytab {
        let beta = e.alpha;
        let s = &img.data[e.si * img.w * cn..(e.si + 1) * img.w * cn];
        buf.iter_mut().for_each(|b| *b = 0.0);
        for t in &xtab {
            for c in 0..cn {
                buf[t.di * cn + c] += s[t.si * cn + c] as f32 * t.alpha;
            }
        }
        if e.di != prev_dy {
            flush(&mut out, prev_dy, &sum);
            for (s, &b) in sum.iter_mut().zip(&buf) {
                *s = beta * b;
            }
            prev_dy = e.di;
        } else {
            for (s, &b) in sum.iter_mut().zip(&buf) {
                *s += beta * b;
            }
        }
    }
    flush(&mut out, prev_dy, &sum);
    out
}
