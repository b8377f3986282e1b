//! The official preprocessing resize: frames, depth and intrinsics at another resolution
//! brought to the model resolution (docs/model.md §1).
//!
//! The official code resizes with Pillow, and this module reproduces it bit for bit
//! (checked against `golden/tiny/resize_*`):
//! - RGB: `Image.resize(size, BILINEAR)`, Pillow's separable resampler: a triangle filter
//!   whose support grows with the downscale factor (antialiasing), two separable passes
//!   (horizontal first unless the height shrinks by more than twice as many pixels as the
//!   width, as Pillow 13 orders them), weights in 22-bit fixed point, every pass rounded
//!   and clipped to `u8`.
//! - Depth: `Image.resize(size, NEAREST)` on a float image. Pillow samples source index
//!   `floor(x)` where `x` starts at `0.5 * in/out` and is advanced by adding `in/out` in
//!   `f64` for each output pixel. For ratios like 4/3 that accumulated sum lands on either
//!   side of the exact integer, so the result is not `floor((dst + 0.5) * in / out)`
//!   (nor OpenCV's `floor(dst * in / out)`); the golden pad case (128 -> 96) needs the
//!   accumulation.
//! - Pad: scale `s = min(out_h / in_h, out_w / in_w)`, content `round(in * s)`, placed at
//!   `floor((out - content) / 2)` on a black canvas whose depth is 0.
//! - Intrinsics: `fx, cx` times `content_w / in_w`, `fy, cy` times `content_h / in_h`,
//!   then `cx += left`, `cy += top`. No half-pixel correction (pixel centres are integer
//!   coordinates, docs/model.md §2).

use std::fmt;
use std::str::FromStr;

/// How frames at another resolution are brought to the model resolution.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Hash, serde::Serialize, serde::Deserialize)]
#[serde(into = "&'static str", try_from = "String")]
pub enum ResizeMode {
    /// Resize to the model resolution, ignoring the aspect ratio.
    #[default]
    Stretch,
    /// Aspect-preserving resize centred on a black canvas (depth 0 outside the image).
    Pad,
}

impl ResizeMode {
    /// The name used on the command line and in `config.json` (`"stretch"`, `"pad"`).
    pub fn as_str(self) -> &'static str {
        match self {
            ResizeMode::Stretch => "stretch",
            ResizeMode::Pad => "pad",
        }
    }
}

// As JSON, the name [`ResizeMode::as_str`] gives and [`str::parse`] reads: one spelling and one
// error for the command line, config.json and the batch manifest.
impl From<ResizeMode> for &'static str {
    fn from(m: ResizeMode) -> &'static str {
        m.as_str()
    }
}

impl TryFrom<String> for ResizeMode {
    type Error = ParseResizeModeError;
    fn try_from(s: String) -> Result<Self, Self::Error> {
        s.parse()
    }
}

impl fmt::Display for ResizeMode {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.as_str())
    }
}

/// Error of parsing a [`ResizeMode`] from a string other than `stretch` or `pad`.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ParseResizeModeError(
    /// The rejected input.
    pub String,
);

impl fmt::Display for ParseResizeModeError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "resize mode {:?}: use stretch or pad", self.0)
    }
}

impl std::error::Error for ParseResizeModeError {}

impl FromStr for ResizeMode {
    type Err = ParseResizeModeError;

    /// Parses `stretch` or `pad` (ASCII case-insensitive, surrounding spaces ignored).
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        let t = s.trim();
        if t.eq_ignore_ascii_case("stretch") {
            Ok(ResizeMode::Stretch)
        } else if t.eq_ignore_ascii_case("pad") {
            Ok(ResizeMode::Pad)
        } else {
            Err(ParseResizeModeError(s.to_string()))
        }
    }
}

/// Where the resized image lies on the output canvas.
///
/// The source (`in_h` x `in_w`) is resized to `content_h` x `content_w` and placed with
/// its top-left corner at row `top`, column `left` of the `out_h` x `out_w` canvas. In
/// [`ResizeMode::Stretch`] the content is the whole canvas.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ResizePlan {
    /// The mode this plan was made for.
    pub mode: ResizeMode,
    /// Source height in pixels.
    pub in_h: usize,
    /// Source width in pixels.
    pub in_w: usize,
    /// Canvas (model) height in pixels.
    pub out_h: usize,
    /// Canvas (model) width in pixels.
    pub out_w: usize,
    /// Height of the resized image on the canvas.
    pub content_h: usize,
    /// Width of the resized image on the canvas.
    pub content_w: usize,
    /// First canvas row covered by the image.
    pub top: usize,
    /// First canvas column covered by the image.
    pub left: usize,
}

impl ResizePlan {
    /// True when the image covers the whole canvas (no padding).
    pub fn fills_canvas(&self) -> bool {
        self.content_h == self.out_h && self.content_w == self.out_w
    }

    /// True when resizing changes nothing (same size, no padding).
    pub fn is_identity(&self) -> bool {
        self.fills_canvas() && self.in_h == self.out_h && self.in_w == self.out_w
    }
}

/// Plans the resize of `in_h` x `in_w` frames to an `out_h` x `out_w` canvas.
///
/// `Stretch` maps the source onto the whole canvas. `Pad` scales both axes by
/// `s = min(out_h / in_h, out_w / in_w)`, sizes the content `round(in_h * s)` x
/// `round(in_w * s)` (ties to even, like Python's `round`; clamped to `1..=out`) and
/// centres it at `top = (out_h - content_h) / 2`, `left = (out_w - content_w) / 2`,
/// rounded down (the golden pad case puts 45 rows at row 9 of 64). The limiting axis
/// always fills the canvas exactly. The golden case has an exact content size
/// (60 * 0.75 = 45), so it pins the offset rounding but not round-vs-truncate of the
/// content size; rounding is used because truncation can lose a pixel to `f64` error.
///
/// # Panics
/// If any size is zero.
pub fn plan(in_h: usize, in_w: usize, out_h: usize, out_w: usize, mode: ResizeMode) -> ResizePlan {
    assert!(
        in_h > 0 && in_w > 0 && out_h > 0 && out_w > 0,
        "resize sizes must be positive: {in_h}x{in_w} -> {out_h}x{out_w}"
    );
    let (content_h, content_w) = match mode {
        ResizeMode::Stretch => (out_h, out_w),
        ResizeMode::Pad => {
            let sh = out_h as f64 / in_h as f64;
            let sw = out_w as f64 / in_w as f64;
            if sh <= sw {
                // Height limits: it fills the canvas exactly, width follows.
                let w = (in_w as f64 * sh).round_ties_even() as usize;
                (out_h, w.clamp(1, out_w))
            } else {
                let h = (in_h as f64 * sw).round_ties_even() as usize;
                (h.clamp(1, out_h), out_w)
            }
        }
    };
    ResizePlan {
        mode,
        in_h,
        in_w,
        out_h,
        out_w,
        content_h,
        content_w,
        top: (out_h - content_h) / 2,
        left: (out_w - content_w) / 2,
    }
}

/// Pillow's fixed-point precision for 8-bit resampling (`PRECISION_BITS`).
const PRECISION_BITS: u32 = 32 - 8 - 2;

/// Pillow's resampling coefficients for one axis (`precompute_coeffs` followed by
/// `normalize_coeffs_8bpc`): for output pixel `i` the window starts at `start[i]`, holds
/// `len[i]` source pixels, and its weights are `k[i * ksize..][..len[i]]`.
struct Coeffs {
    ksize: usize,
    start: Vec<usize>,
    len: Vec<usize>,
    k: Vec<i32>,
}

fn bilinear_coeffs(in_size: usize, out_size: usize) -> Coeffs {
    // Triangle filter, support 1, widened by the downscale factor.
    fn triangle(x: f64) -> f64 {
        let x = x.abs();
        if x < 1.0 {
            1.0 - x
        } else {
            0.0
        }
    }
    let scale = in_size as f64 / out_size as f64;
    let filterscale = scale.max(1.0);
    let support = filterscale; // bilinear support 1.0 * filterscale
    let ksize = support.ceil() as usize * 2 + 1;
    let ss = 1.0 / filterscale;
    let mut start = Vec::with_capacity(out_size);
    let mut len = Vec::with_capacity(out_size);
    let mut k = vec![0i32; out_size * ksize];
    let mut w = vec![0f64; ksize];
    for xx in 0..out_size {
        let center = (xx as f64 + 0.5) * scale;
        // C's `(int)` truncates toward zero, as does `as`.
        let xmin = ((center - support + 0.5) as i64).max(0) as usize;
        let xmax = ((center + support + 0.5) as i64).min(in_size as i64) as usize;
        let n = xmax.saturating_sub(xmin).min(ksize);
        let mut ww = 0.0;
        for (x, wx) in w.iter_mut().enumerate().take(n) {
            *wx = triangle(((x + xmin) as f64 - center + 0.5) * ss);
            ww += *wx;
        }
        let kk = &mut k[xx * ksize..][..ksize];
        for x in 0..n {
            let v = if ww != 0.0 { w[x] / ww } else { w[x] };
            let f = v * (1u32 << PRECISION_BITS) as f64;
            kk[x] = if v < 0.0 { (-0.5 + f) as i32 } else { (0.5 + f) as i32 };
        }
        start.push(xmin);
        len.push(n);
    }
    Coeffs { ksize, start, len, k }
}

/// Pillow's `clip8`: fixed-point accumulator to `u8`.
#[inline]
fn clip8(acc: i64) -> u8 {
    if acc >= (1i64 << PRECISION_BITS << 8) {
        255
    } else if acc <= 0 {
        0
    } else {
        (acc >> PRECISION_BITS) as u8
    }
}

/// Horizontal pass on interleaved `u8` rows (`h` x `in_w` x `c`) -> `h` x `out_w` x `c`.
fn pass_horizontal(src: &[u8], h: usize, in_w: usize, c: usize, co: &Coeffs) -> Vec<u8> {
    let out_w = co.start.len();
    let mut dst = vec![0u8; h * out_w * c];
    for y in 0..h {
        let row = &src[y * in_w * c..][..in_w * c];
        let orow = &mut dst[y * out_w * c..][..out_w * c];
        for xx in 0..out_w {
            let kk = &co.k[xx * co.ksize..][..co.len[xx]];
            let x0 = co.start[xx];
            for ch in 0..c {
                let mut acc = 1i64 << (PRECISION_BITS - 1);
                for (j, &kj) in kk.iter().enumerate() {
                    acc += row[(x0 + j) * c + ch] as i64 * kj as i64;
                }
                orow[xx * c + ch] = clip8(acc);
            }
        }
    }
    dst
}

/// Vertical pass on interleaved `u8` rows (`in_h` x `w` x `c`) -> `out_h` x `w` x `c`.
fn pass_vertical(src: &[u8], w: usize, c: usize, co: &Coeffs) -> Vec<u8> {
    let out_h = co.start.len();
    let stride = w * c;
    let mut dst = vec![0u8; out_h * stride];
    let mut acc = vec![0i64; stride];
    for yy in 0..out_h {
        let kk = &co.k[yy * co.ksize..][..co.len[yy]];
        let y0 = co.start[yy];
        acc.fill(1i64 << (PRECISION_BITS - 1));
        for (j, &kj) in kk.iter().enumerate() {
            let row = &src[(y0 + j) * stride..][..stride];
            for (a, &p) in acc.iter_mut().zip(row) {
                *a += p as i64 * kj as i64;
            }
        }
        for (d, &a) in dst[yy * stride..][..stride].iter_mut().zip(&acc) {
            *d = clip8(a);
        }
    }
    dst
}

/// Pillow's choice of pass order (`ImagingResampleInner`, Pillow 13): vertical first when
/// the height shrinks by more than twice as many pixels as the width, else horizontal
/// first. Older Pillow releases always ran the horizontal pass first; the two orders
/// differ by at most one level where they differ at all.
fn horizontal_first(in_h: usize, in_w: usize, out_h: usize, out_w: usize) -> bool {
    let dh = in_h as i64 - out_h as i64;
    let dw = in_w as i64 - out_w as i64;
    !(dh > 0 && dh > dw * 2)
}

/// The two-pass Pillow bilinear resize of one interleaved `u8` image; `wc` / `hc` are the
/// horizontal / vertical coefficients, `None` where that axis keeps its size.
fn bilinear_passes(
    src: &[u8],
    (in_h, in_w, c): (usize, usize, usize),
    (out_h, out_w): (usize, usize),
    wc: Option<&Coeffs>,
    hc: Option<&Coeffs>,
) -> Vec<u8> {
    if horizontal_first(in_h, in_w, out_h, out_w) {
        let tmp = match wc {
            Some(co) => pass_horizontal(src, in_h, in_w, c, co),
            None => src.to_vec(),
        };
        match hc {
            Some(co) => pass_vertical(&tmp, out_w, c, co),
            None => tmp,
        }
    } else {
        let tmp = match hc {
            Some(co) => pass_vertical(src, in_w, c, co),
            None => src.to_vec(),
        };
        match wc {
            Some(co) => pass_horizontal(&tmp, out_h, in_w, c, co),
            None => tmp,
        }
    }
}

/// Pillow's NEAREST source indices for one axis (`ImagingScaleAffine`): the coordinate
/// starts at `0.5 * in/out` and is advanced by adding `in/out` in `f64`, then truncated.
fn nearest_indices(in_size: usize, out_size: usize) -> Vec<usize> {
    let a = in_size as f64 / out_size as f64;
    let mut x = a * 0.5;
    let mut idx = Vec::with_capacity(out_size);
    for _ in 0..out_size {
        idx.push((x as usize).min(in_size - 1));
        x += a;
    }
    idx
}

/// Resizes `frames` RGB frames (`frames` x `in_h` x `in_w` x 3, `u8`) as the official
/// preprocessing does: Pillow bilinear to `content_h` x `content_w` and, in pad mode,
/// onto a black `out_h` x `out_w` canvas at (`top`, `left`). Returns
/// `frames` x `out_h` x `out_w` x 3.
///
/// # Panics
/// If `rgb.len() != frames * in_h * in_w * 3`.
pub fn resize_rgb(rgb: &[u8], frames: usize, plan: &ResizePlan) -> Vec<u8> {
    const C: usize = 3;
    let in_len = plan.in_h * plan.in_w * C;
    assert_eq!(
        rgb.len(),
        frames * in_len,
        "rgb: expected {frames} x {} x {} x 3 bytes",
        plan.in_h,
        plan.in_w
    );
    if plan.is_identity() {
        return rgb.to_vec();
    }
    let (ch, cw) = (plan.content_h, plan.content_w);
    let out_len = plan.out_h * plan.out_w * C;
    let hc = (ch != plan.in_h).then(|| bilinear_coeffs(plan.in_h, ch));
    let wc = (cw != plan.in_w).then(|| bilinear_coeffs(plan.in_w, cw));
    let mut out = vec![0u8; frames * out_len];
    for f in 0..frames {
        let src = &rgb[f * in_len..][..in_len];
        let img = bilinear_passes(src, (plan.in_h, plan.in_w, C), (ch, cw), wc.as_ref(), hc.as_ref());
        let canvas = &mut out[f * out_len..][..out_len];
        for y in 0..ch {
            let d = ((plan.top + y) * plan.out_w + plan.left) * C;
            canvas[d..d + cw * C].copy_from_slice(&img[y * cw * C..][..cw * C]);
        }
    }
    out
}

/// Resizes `frames` depth maps (`frames` x `in_h` x `in_w`) with Pillow's NEAREST to
/// `content_h` x `content_w`, placed on an `out_h` x `out_w` canvas that is 0 outside
/// the image (pad mode). Returns `frames` x `out_h` x `out_w`.
///
/// # Panics
/// If `depth.len() != frames * in_h * in_w`.
pub fn resize_depth(depth: &[f32], frames: usize, plan: &ResizePlan) -> Vec<f32> {
    let in_len = plan.in_h * plan.in_w;
    assert_eq!(
        depth.len(),
        frames * in_len,
        "depth: expected {frames} x {} x {} values",
        plan.in_h,
        plan.in_w
    );
    if plan.is_identity() {
        return depth.to_vec();
    }
    let rows = nearest_indices(plan.in_h, plan.content_h);
    let cols = nearest_indices(plan.in_w, plan.content_w);
    let out_len = plan.out_h * plan.out_w;
    let mut out = vec![0f32; frames * out_len];
    for f in 0..frames {
        let src = &depth[f * in_len..][..in_len];
        let canvas = &mut out[f * out_len..][..out_len];
        for (y, &sy) in rows.iter().enumerate() {
            let srow = &src[sy * plan.in_w..][..plan.in_w];
            let drow = &mut canvas[(plan.top + y) * plan.out_w + plan.left..][..plan.content_w];
            for (d, &sx) in drow.iter_mut().zip(&cols) {
                *d = srow[sx];
            }
        }
    }
    out
}

/// Intrinsics `[fx, fy, cx, cy]` of the source resolution -> model resolution:
/// `fx, cx` scaled by `content_w / in_w`, `fy, cy` by `content_h / in_h`, then `cx`
/// offset by `left` and `cy` by `top`.
pub fn resize_intrinsics(k: [f64; 4], plan: &ResizePlan) -> [f64; 4] {
    let sx = plan.content_w as f64 / plan.in_w as f64;
    let sy = plan.content_h as f64 / plan.in_h as f64;
    [
        k[0] * sx,
        k[1] * sy,
        k[2] * sx + plan.left as f64,
        k[3] * sy + plan.top as f64,
    ]
}

/// Pillow bilinear resize of one interleaved `u8` image with `channels` channels, exposed
/// for callers that resize single images (e.g. masks or previews).
///
/// # Panics
/// If `src.len() != in_h * in_w * channels` or a size is zero.
pub fn pil_bilinear_u8(src: &[u8], in_h: usize, in_w: usize, channels: usize, out_h: usize, out_w: usize) -> Vec<u8> {
    assert!(in_h > 0 && in_w > 0 && out_h > 0 && out_w > 0 && channels > 0);
    assert_eq!(src.len(), in_h * in_w * channels);
    let wc = (out_w != in_w).then(|| bilinear_coeffs(in_w, out_w));
    let hc = (out_h != in_h).then(|| bilinear_coeffs(in_h, out_h));
    bilinear_passes(src, (in_h, in_w, channels), (out_h, out_w), wc.as_ref(), hc.as_ref())
}

#[cfg(test)]
mod tests {
    use super::*;

    // 4 x 5 x 3 random image and Pillow 13's `resize(..., BILINEAR)` of it.
    const IN_4X5: [u8; 60] = [
        139, 74, 229, 241, 169, 65, 6, 160, 149, 106, 38, 175, 188, 205, 175, 229, 98, 249, 10, 148, 95, 86, 147, 198,
        66, 39, 106, 213, 171, 45, 167, 57, 69, 81, 55, 14, 153, 178, 215, 76, 52, 39, 250, 72, 215, 50, 161, 223, 112,
        172, 161, 233, 38, 17, 89, 1, 221, 6, 242, 127,
    ];
    const PIL_3X2: [u8; 18] = [
        134, 130, 149, 115, 121, 147, 112, 105, 123, 132, 99, 121, 120, 116, 129, 112, 92, 140,
    ];
    const PIL_2X5: [u8; 30] = [
        182, 82, 215, 119, 144, 71, 61, 157, 179, 85, 40, 126, 208, 171, 125, 126, 107, 161, 84, 118, 89, 178, 114,
        128, 80, 28, 127, 140, 159, 153,
    ];
    const PIL_7X9: [u8; 189] = [
        139, 74, 229, 173, 106, 174, 230, 158, 83, 137, 165, 102, 6, 160, 149, 62, 92, 163, 115, 57, 175, 161, 149,
        175, 188, 205, 175, 171, 83, 236, 167, 109, 183, 160, 152, 93, 104, 159, 116, 35, 155, 167, 67, 90, 157, 103,
        56, 148, 162, 141, 136, 197, 193, 129, 223, 96, 248, 157, 114, 196, 48, 143, 110, 51, 149, 138, 80, 148, 195,
        74, 87, 148, 84, 54, 104, 164, 129, 73, 211, 173, 54, 198, 78, 159, 147, 86, 125, 63, 99, 66, 79, 129, 122,
        120, 163, 207, 93, 98, 132, 89, 54, 79, 178, 96, 111, 232, 122, 130, 159, 64, 80, 133, 64, 62, 92, 63, 31, 117,
        110, 103, 159, 168, 201, 113, 102, 118, 94, 52, 70, 181, 72, 156, 233, 84, 209, 92, 124, 168, 95, 126, 148,
        100, 130, 115, 147, 111, 99, 204, 88, 88, 138, 50, 125, 85, 37, 157, 90, 127, 157, 93, 181, 158, 50, 161, 223,
        71, 165, 202, 105, 171, 168, 166, 112, 97, 233, 38, 17, 153, 17, 130, 80, 28, 211, 34, 162, 158, 6, 242, 127,
    ];

    #[test]
    fn bilinear_matches_pillow_small_cases() {
        for (h, w, want) in [(3, 2, &PIL_3X2[..]), (2, 5, &PIL_2X5[..]), (7, 9, &PIL_7X9[..])] {
            let got = pil_bilinear_u8(&IN_4X5, 4, 5, 3, h, w);
            assert_eq!(got, want, "4x5 -> {h}x{w}");
            let p = plan(4, 5, h, w, ResizeMode::Stretch);
            assert_eq!(resize_rgb(&IN_4X5, 1, &p), want, "resize_rgb 4x5 -> {h}x{w}");
        }
    }

    #[test]
    fn vertical_first_pass_order_matches_pillow() {
        // 5x6 -> 2x5 shrinks the height by 3 > 2 * 1 pixels: Pillow 13 runs the vertical
        // pass first, and horizontal-first would differ by a level somewhere.
        let src: [u8; 90] = [
            96, 57, 11, 246, 137, 44, 153, 70, 251, 217, 25, 47, 159, 87, 31, 40, 236, 3, 218, 184, 202, 12, 250, 111,
            45, 246, 165, 15, 150, 31, 197, 171, 76, 114, 20, 187, 242, 41, 233, 92, 213, 250, 179, 151, 187, 79, 196,
            146, 3, 119, 194, 200, 183, 219, 225, 46, 102, 140, 217, 184, 221, 106, 79, 215, 222, 215, 104, 6, 134,
            108, 73, 231, 43, 216, 148, 42, 194, 71, 209, 134, 191, 138, 121, 169, 88, 251, 81, 60, 242, 181,
        ];
        let want: [u8; 30] = [
            169, 126, 140, 113, 189, 149, 111, 143, 132, 125, 125, 84, 116, 127, 128, 154, 127, 153, 131, 182, 154,
            176, 156, 160, 105, 140, 145, 107, 142, 192,
        ];
        assert!(!horizontal_first(5, 6, 2, 5));
        assert_eq!(pil_bilinear_u8(&src, 5, 6, 3, 2, 5), want);
        let (wc, hc) = (bilinear_coeffs(6, 5), bilinear_coeffs(5, 2));
        let hv = pass_vertical(&pass_horizontal(&src, 5, 6, 3, &wc), 5, 3, &hc);
        assert_ne!(hv, want, "case no longer tells the pass orders apart");
    }

    #[test]
    fn nearest_matches_pillow_indices() {
        // Pillow 13 `Image.resize((out, 1), NEAREST)` of a float ramp 0..in.
        let cases: [(usize, usize, &[usize]); 5] = [
            (7, 16, &[0, 0, 1, 1, 1, 2, 2, 3, 3, 4, 4, 5, 5, 5, 6, 6]),
            (
                60,
                45,
                &[
                    0, 2, 3, 4, 5, 7, 8, 10, 11, 12, 14, 15, 16, 18, 19, 20, 21, 23, 24, 25, 27, 28, 29, 31, 32, 33,
                    35, 36, 38, 39, 40, 42, 43, 44, 46, 47, 48, 50, 51, 52, 54, 55, 56, 58, 59,
                ],
            ),
            (
                97,
                45,
                &[
                    1, 3, 5, 7, 9, 11, 14, 16, 18, 20, 22, 24, 26, 29, 31, 33, 35, 37, 39, 42, 44, 46, 48, 50, 52, 54,
                    57, 59, 61, 63, 65, 67, 70, 72, 74, 76, 78, 80, 82, 85, 87, 89, 91, 93, 95,
                ],
            ),
            (
                100,
                33,
                &[
                    1, 4, 7, 10, 13, 16, 19, 22, 25, 28, 31, 34, 37, 40, 43, 46, 50, 53, 56, 59, 62, 65, 68, 71, 74,
                    77, 80, 83, 86, 89, 92, 95, 98,
                ],
            ),
            (
                5,
                32,
                &[
                    0, 0, 0, 0, 0, 0, 1, 1, 1, 1, 1, 1, 1, 2, 2, 2, 2, 2, 2, 3, 3, 3, 3, 3, 3, 3, 4, 4, 4, 4, 4, 4,
                ],
            ),
        ];
        for (i, o, want) in cases {
            assert_eq!(nearest_indices(i, o), want, "{i} -> {o}");
            // the same through resize_depth on a one-row ramp
            let ramp: Vec<f32> = (0..i).map(|v| v as f32).collect();
            let p = plan(1, i, 1, o, ResizeMode::Stretch);
            let got: Vec<usize> = resize_depth(&ramp, 1, &p).iter().map(|&v| v as usize).collect();
            assert_eq!(got, want, "resize_depth {i} -> {o}");
        }
    }

    #[test]
    fn mode_parse_and_display() {
        for m in [ResizeMode::Stretch, ResizeMode::Pad] {
            assert_eq!(m.to_string().parse::<ResizeMode>().unwrap(), m);
        }
        assert_eq!(" PAD ".parse::<ResizeMode>().unwrap(), ResizeMode::Pad);
        assert!("crop".parse::<ResizeMode>().is_err());
        assert_eq!(ResizeMode::default(), ResizeMode::Stretch);
    }

    #[test]
    fn pad_plans() {
        // golden pad case: 60x128 -> 64x96: s = 0.75, 45x96 at row 9 (floor of 9.5)
        let p = plan(60, 128, 64, 96, ResizeMode::Pad);
        assert_eq!((p.content_h, p.content_w, p.top, p.left), (45, 96, 9, 0));
        // tall input: width limited the other way
        let p = plan(100, 30, 64, 96, ResizeMode::Pad);
        assert_eq!((p.content_h, p.content_w, p.top, p.left), (64, 19, 0, 38));
        // same aspect ratio: no padding
        let p = plan(32, 48, 64, 96, ResizeMode::Pad);
        assert!(p.fills_canvas() && !p.is_identity());
        // extreme aspect ratio never gives an empty content
        let p = plan(1, 10_000, 64, 96, ResizeMode::Pad);
        assert_eq!((p.content_h, p.content_w, p.top), (1, 96, 31));
        let p = plan(80, 120, 64, 96, ResizeMode::Stretch);
        assert_eq!((p.content_h, p.content_w, p.top, p.left), (64, 96, 0, 0));
        assert!(plan(64, 96, 64, 96, ResizeMode::Pad).is_identity());
    }

    #[test]
    fn odd_sizes_and_upscaling_keep_constants() {
        for mode in [ResizeMode::Stretch, ResizeMode::Pad] {
            for (ih, iw, oh, ow) in [
                (7, 5, 16, 32),
                (5, 7, 16, 32),
                (1, 1, 3, 5),
                (13, 17, 5, 3),
                (3, 101, 16, 16),
                (31, 2, 8, 48),
            ] {
                let p = plan(ih, iw, oh, ow, mode);
                let frames = 2;
                let rgb: Vec<u8> = (0..frames * ih * iw)
                    .flat_map(|i| {
                        let f = i / (ih * iw);
                        [10 + f as u8, 200, 255]
                    })
                    .collect();
                let out = resize_rgb(&rgb, frames, &p);
                assert_eq!(out.len(), frames * oh * ow * 3);
                let depth = vec![2.5f32; frames * ih * iw];
                let dout = resize_depth(&depth, frames, &p);
                assert_eq!(dout.len(), frames * oh * ow);
                for f in 0..frames {
                    for y in 0..oh {
                        for x in 0..ow {
                            let inside =
                                y >= p.top && y < p.top + p.content_h && x >= p.left && x < p.left + p.content_w;
                            let px = &out[((f * oh + y) * ow + x) * 3..][..3];
                            let d = dout[(f * oh + y) * ow + x];
                            if inside {
                                assert_eq!(px, [10 + f as u8, 200, 255], "{mode} {ih}x{iw}->{oh}x{ow}");
                                assert_eq!(d, 2.5);
                            } else {
                                assert_eq!(px, [0, 0, 0]);
                                assert_eq!(d, 0.0);
                            }
                        }
                    }
                }
                let k = resize_intrinsics([10.0, 20.0, 3.0, 4.0], &p);
                assert!(k.iter().all(|v| v.is_finite()));
            }
        }
    }

    #[test]
    fn identity_and_intrinsics() {
        let p = plan(4, 5, 4, 5, ResizeMode::Stretch);
        assert_eq!(resize_rgb(&IN_4X5, 1, &p), IN_4X5);
        assert_eq!(resize_intrinsics([1.0, 2.0, 3.0, 4.0], &p), [1.0, 2.0, 3.0, 4.0]);
        let p = plan(60, 128, 64, 96, ResizeMode::Pad);
        let k = resize_intrinsics([115.2, 115.2, 63.5, 30.25], &p);
        assert_eq!(k, [86.4, 86.4, 47.625, 31.6875]);
    }
}
