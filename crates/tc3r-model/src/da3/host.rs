//! The host-side pieces of DA3 (docs/da3.md sections 3-8): small computations that depend
//! only on sizes or on a handful of values, done in plain Rust with the package's f32
//! arithmetic where it matters (position-grid resample, UV embedding, RoPE positions,
//! reference-view scores, quaternion -> cameras, quantiles, the nested alignment).

/// The reference-view strategies of the package (`ref_view_strategy`).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum RefViewStrategy {
    /// Always view 0.
    First,
    /// View `S / 2`.
    Middle,
    /// The view closest to the middle of the range of three cls-token measures (the default).
    #[default]
    SaddleBalanced,
    /// The view whose cosine-similarity row spans the widest range.
    SaddleSimRange,
}

impl RefViewStrategy {
    /// The package's name of the strategy.
    pub fn name(self) -> &'static str {
        match self {
            RefViewStrategy::First => "first",
            RefViewStrategy::Middle => "middle",
            RefViewStrategy::SaddleBalanced => "saddle_balanced",
            RefViewStrategy::SaddleSimRange => "saddle_sim_range",
        }
    }

    /// The strategy of a package name.
    pub fn from_name(name: &str) -> Option<Self> {
        [Self::First, Self::Middle, Self::SaddleBalanced, Self::SaddleSimRange]
            .into_iter()
            .find(|s| s.name() == name)
    }
}

/// PyTorch's bicubic convolution coefficients (`A = -0.75`) for the fraction `t`, in f32 as
/// `get_cubic_upsample_coefficients` computes them.
fn cubic_coeffs(t: f32) -> [f32; 4] {
    const A: f32 = -0.75;
    let c1 = |x: f32| ((A + 2.0) * x - (A + 3.0)) * x * x + 1.0;
    let c2 = |x: f32| ((A * x - 5.0 * A) * x + 8.0 * A) * x - 4.0 * A;
    let x2 = 1.0 - t;
    [c2(t + 1.0), c1(t), c1(x2), c2(x2 + 1.0)]
}

/// Taps and weights of one axis of `F.interpolate(mode="bicubic", align_corners=False,
/// scale_factor=s)` from `n_in` to `n_out` samples: the source coordinate uses the given scale
/// (`(f32)(1 / s)`), as PyTorch does when a scale factor is passed.
fn cubic_axis(n_in: usize, n_out: usize, s: f64) -> Vec<([usize; 4], [f32; 4])> {
    let scale = (1.0 / s) as f32;
    (0..n_out)
        .map(|d| {
            let real = scale * (d as f32 + 0.5) - 0.5;
            let idx = (real.floor() as i64).min(n_in as i64 - 1);
            let t = (real - idx as f32).clamp(0.0, 1.0);
            let taps = std::array::from_fn(|k| (idx - 1 + k as i64).clamp(0, n_in as i64 - 1) as usize);
            (taps, cubic_coeffs(t))
        })
        .collect()
}

/// The position embedding for a `ph x pw` patch grid (`interpolate_pos_encoding`):
/// `pos_embed` is `[1 + g*g, d]` (cls row, then the `g x g` grid row-major); the result is
/// `[1 + ph*pw, d]`, the cls row unchanged and the grid resampled bicubically with scale factors
/// `((ph + offset) / g, (pw + offset) / g)`. A `g x g` grid of a square image is used as is.
pub fn interpolate_pos_embed(pos_embed: &[f32], g: usize, d: usize, ph: usize, pw: usize, offset: f64) -> Vec<f32> {
    debug_assert_eq!(pos_embed.len(), (1 + g * g) * d);
    if ph == g && pw == g {
        return pos_embed.to_vec();
    }
    let rows = cubic_axis(g, ph, (ph as f64 + offset) / g as f64);
    let cols = cubic_axis(g, pw, (pw as f64 + offset) / g as f64);
    let grid = &pos_embed[d..];
    let mut out = Vec::with_capacity((1 + ph * pw) * d);
    out.extend_from_slice(&pos_embed[..d]);
    for (ry, wy) in &rows {
        for (cx, wx) in &cols {
            for c in 0..d {
                // rows outer, columns inner, accumulated in f32 in tap order (PyTorch's order)
                let mut acc = 0f32;
                for k in 0..4 {
                    let row = &grid[ry[k] * g * d..];
                    let mut t = row[cx[0] * d + c] * wx[0];
                    for j in 1..4 {
                        t += row[cx[j] * d + c] * wx[j];
                    }
                    if k == 0 {
                        acc = t * wy[0];
                    } else {
                        acc += t * wy[k];
                    }
                }
                out.push(acc);
            }
        }
    }
    out
}

/// `torch.linspace(start, end, steps)` in f32 (its kernel: the first half counts up from the
/// start, the second half down from the end).
fn linspace_f32(start: f64, end: f64, steps: usize) -> Vec<f32> {
    let (s, e) = (start as f32, end as f32);
    if steps == 1 {
        return vec![s];
    }
    let step = (e - s) / (steps - 1) as f32;
    let half = steps / 2;
    (0..steps)
        .map(|i| {
            if i < half {
                s + step * i as f32
            } else {
                e - step * (steps - i - 1) as f32
            }
        })
        .collect()
}

/// The DPT heads' UV position embedding (`_add_pos_embed`, ratio 0.1) of a `c`-channel
/// `h x w` map of an image of aspect `width / height`, laid out `[h, w, c]` (channel fastest).
pub fn uv_embed_hwc(c: usize, h: usize, w: usize, image_w: usize, image_h: usize) -> Vec<f32> {
    let aspect = image_w as f64 / image_h as f64;
    let diag = (aspect * aspect + 1.0).sqrt();
    let (span_x, span_y) = (aspect / diag, 1.0 / diag);
    let xs = linspace_f32(
        -span_x * (w - 1) as f64 / w as f64,
        span_x * (w - 1) as f64 / w as f64,
        w,
    );
    let ys = linspace_f32(
        -span_y * (h - 1) as f64 / h as f64,
        span_y * (h - 1) as f64 / h as f64,
        h,
    );
    let q = c / 4;
    let omega: Vec<f32> = (0..q)
        .map(|i| {
            let e = i as f32 / q as f32;
            1.0 / (100f64.powf(e as f64) as f32)
        })
        .collect();
    let mut out = Vec::with_capacity(h * w * c);
    for &v in &ys {
        for &u in &xs {
            for (pos, _) in [(u, 0), (v, 1)] {
                for &o in &omega {
                    out.push((pos * o).sin() * 0.1);
                }
                for &o in &omega {
                    out.push((pos * o).cos() * 0.1);
                }
            }
        }
    }
    out
}

/// [`uv_embed_hwc`] laid out `[c, h, w]` (NCHW, one image).
pub fn uv_embed_chw(c: usize, h: usize, w: usize, image_w: usize, image_h: usize) -> Vec<f32> {
    let hwc = uv_embed_hwc(c, h, w, image_w, image_h);
    let mut out = vec![0f32; hwc.len()];
    for p in 0..h * w {
        for ch in 0..c {
            out[ch * h * w + p] = hwc[p * c + ch];
        }
    }
    out
}

/// RoPE positions `[views * (1 + ph*pw), 2]` (row, column): the cls / camera token at (0, 0);
/// patch `(r, c)` at `(r + 1, c + 1)` (`local`), or every patch at (1, 1) (global blocks).
pub fn rope_positions(views: usize, ph: usize, pw: usize, local: bool) -> Vec<f32> {
    let mut out = Vec::with_capacity(views * (1 + ph * pw) * 2);
    for _ in 0..views {
        out.extend([0.0, 0.0]);
        for r in 0..ph {
            for c in 0..pw {
                if local {
                    out.extend([(r + 1) as f32, (c + 1) as f32]);
                } else {
                    out.extend([1.0, 1.0]);
                }
            }
        }
    }
    out
}

/// The reference view chosen from the views' cls tokens `cls` (`[S, D]`, the input of block
/// `alt_start - 1`), as `select_reference_view` does (the first index on ties).
pub fn select_reference_view(cls: &[f32], views: usize, strategy: RefViewStrategy) -> usize {
    if views <= 1 {
        return 0;
    }
    let d = cls.len() / views;
    match strategy {
        RefViewStrategy::First => return 0,
        RefViewStrategy::Middle => return views / 2,
        _ => {}
    }
    let norms: Vec<f64> = (0..views)
        .map(|s| {
            cls[s * d..(s + 1) * d]
                .iter()
                .map(|&v| (v as f64).powi(2))
                .sum::<f64>()
                .sqrt()
        })
        .collect();
    let unit: Vec<Vec<f64>> = (0..views)
        .map(|s| cls[s * d..(s + 1) * d].iter().map(|&v| v as f64 / norms[s]).collect())
        .collect();
    // the similarity row with 1 subtracted on the diagonal, as the package forms it
    let sim = |s: usize, t: usize| {
        let dot: f64 = unit[s].iter().zip(&unit[t]).map(|(a, b)| a * b).sum();
        if s == t {
            dot - 1.0
        } else {
            dot
        }
    };
    if strategy == RefViewStrategy::SaddleSimRange {
        let range: Vec<f64> = (0..views)
            .map(|s| {
                let row: Vec<f64> = (0..views).map(|t| sim(s, t)).collect();
                row.iter().cloned().fold(f64::MIN, f64::max) - row.iter().cloned().fold(f64::MAX, f64::min)
            })
            .collect();
        return argbest(&range, |a, b| a > b);
    }
    let sim_score: Vec<f64> = (0..views)
        .map(|s| (0..views).map(|t| sim(s, t)).sum::<f64>() / (views - 1) as f64)
        .collect();
    let var: Vec<f64> = unit
        .iter()
        .map(|u| {
            let mean = u.iter().sum::<f64>() / d as f64;
            u.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / (d as f64 - 1.0)
        })
        .collect();
    let norm01 = |m: &[f64]| -> Vec<f64> {
        let lo = m.iter().cloned().fold(f64::MAX, f64::min);
        let hi = m.iter().cloned().fold(f64::MIN, f64::max);
        m.iter().map(|x| (x - lo) / (hi - lo + 1e-8)).collect()
    };
    let (a, b, c) = (norm01(&sim_score), norm01(&norms), norm01(&var));
    let score: Vec<f64> = (0..views)
        .map(|s| (a[s] - 0.5).abs() + (b[s] - 0.5).abs() + (c[s] - 0.5).abs())
        .collect();
    argbest(&score, |a, b| a < b)
}

/// Index of the best value by `better` (strict, so the first on ties).
fn argbest(v: &[f64], better: impl Fn(f64, f64) -> bool) -> usize {
    let mut best = 0;
    for i in 1..v.len() {
        if better(v[i], v[best]) {
            best = i;
        }
    }
    best
}

/// The processing order with reference view `b` first: `[b, 0, 1, .., b-1, b+1, ..]`.
pub fn reference_order(views: usize, b: usize) -> Vec<usize> {
    std::iter::once(b).chain((0..views).filter(|&v| v != b)).collect()
}

/// A camera: world-to-camera `[R | t]` rows and the pinhole intrinsics, at the processing size.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Camera {
    /// World-to-camera extrinsics, 3 x 4, row-major.
    pub extrinsics: [[f32; 4]; 3],
    /// Intrinsics `[[fx, 0, cx], [0, fy, cy], [0, 0, 1]]`.
    pub intrinsics: [[f32; 3]; 3],
}

/// The camera of one pose encoding `[T (3), quaternion xyzw (4), fov_h, fov_w]` for an
/// `h x w` image (`pose_encoding_to_extri_intri` and `affine_inverse`, in f32 as the package).
pub fn camera_from_pose(pose: &[f32; 9], h: usize, w: usize) -> Camera {
    let t = [pose[0], pose[1], pose[2]];
    let (i, j, k, r) = (pose[3], pose[4], pose[5], pose[6]);
    let two_s = 2.0 / (i * i + j * j + k * k + r * r);
    let rot = [
        [
            1.0 - two_s * (j * j + k * k),
            two_s * (i * j - k * r),
            two_s * (i * k + j * r),
        ],
        [
            two_s * (i * j + k * r),
            1.0 - two_s * (i * i + k * k),
            two_s * (j * k - i * r),
        ],
        [
            two_s * (i * k - j * r),
            two_s * (j * k + i * r),
            1.0 - two_s * (i * i + j * j),
        ],
    ];
    // camera-to-world [R | T] -> world-to-camera [R^T | -R^T T]
    let mut e = [[0f32; 4]; 3];
    for a in 0..3 {
        for b in 0..3 {
            e[a][b] = rot[b][a];
        }
        e[a][3] = -(rot[0][a] * t[0] + rot[1][a] * t[1] + rot[2][a] * t[2]);
    }
    let (fov_h, fov_w) = (pose[7], pose[8]);
    let fy = (h as f64 / 2.0) as f32 / (fov_h / 2.0).tan().max(1e-6);
    let fx = (w as f64 / 2.0) as f32 / (fov_w / 2.0).tan().max(1e-6);
    Camera {
        extrinsics: e,
        intrinsics: [
            [fx, 0.0, (w as f64 / 2.0) as f32],
            [0.0, fy, (h as f64 / 2.0) as f32],
            [0.0, 0.0, 1.0],
        ],
    }
}

/// `torch.quantile(v, q)` (linear interpolation) over all values, computed exactly (the
/// package samples 100 000 values above that count; docs/da3.md section 8). `None` if empty.
pub fn quantile(values: &[f32], q: f32) -> Option<f32> {
    if values.is_empty() {
        return None;
    }
    let mut v = values.to_vec();
    v.sort_by(f32::total_cmp);
    // the rank of the f32 `q` in f64, its fraction rounded to f32 (what torch computes)
    let rank = q as f64 * (v.len() - 1) as f64;
    let lo = (rank.floor() as usize).min(v.len() - 1);
    let hi = (lo + 1).min(v.len() - 1);
    let wgt = (rank - lo as f64) as f32;
    let (a, b) = (v[lo], v[hi]);
    // torch.lerp's two-sided form
    Some(if wgt < 0.5 {
        a + wgt * (b - a)
    } else {
        b - (b - a) * (1.0 - wgt)
    })
}

/// The sky threshold of DA3's heads: a pixel with `sky < 0.3` is not sky.
pub const SKY_THRESHOLD: f32 = 0.3;

/// The mono / metric sky post-processing (`_process_mono_sky_estimation`): with more than 10
/// non-sky and more than 10 sky pixels, the sky pixels get the 0.99 quantile of the non-sky
/// depth (returned); otherwise nothing changes.
pub fn fill_mono_sky(depth: &mut [f32], sky: &[f32]) -> Option<f32> {
    let non_sky: Vec<f32> = depth
        .iter()
        .zip(sky)
        .filter(|(_, &s)| s < SKY_THRESHOLD)
        .map(|(&d, _)| d)
        .collect();
    if non_sky.len() <= 10 || depth.len() - non_sky.len() <= 10 {
        return None;
    }
    let m = quantile(&non_sky, 0.99)?;
    for (d, &s) in depth.iter_mut().zip(sky) {
        if s >= SKY_THRESHOLD || s.is_nan() {
            *d = m;
        }
    }
    Some(m)
}

/// What the nested alignment computed (docs/da3.md section 7), for traces and tests.
#[derive(Clone, Debug, PartialEq)]
pub struct NestedAlignment {
    /// The metric branch's depth times `((fx + fy) / 2) / 300`, per view.
    pub metric_depth_scaled: Vec<f32>,
    /// `sky < 0.3` of the metric branch.
    pub non_sky: Vec<bool>,
    /// The median of the any-view confidence over the non-sky pixels.
    pub median_conf: f32,
    /// The pixels the least-squares scale is fitted on.
    pub align_mask: Vec<bool>,
    /// The least-squares scale applied to depth and translations.
    pub scale: f32,
    /// The depth written into the sky pixels.
    pub sky_depth: f32,
}

/// The nested model's combination, in place on the any-view outputs: metric scaling of the
/// metric depth by the any-view focal lengths, the least-squares scale of the any-view depth
/// (and of the W2C translations) onto it over the confident non-sky pixels, and the sky
/// pixels set to `min(q99(non-sky depth), 200)` with confidence 1. `plane` is `H * W`.
/// `None` if there are 10 or fewer non-sky pixels (the package asserts there).
pub fn nested_align(
    depth: &mut [f32],
    conf: &mut [f32],
    cameras: &mut [Camera],
    metric_depth: &[f32],
    metric_sky: &[f32],
    plane: usize,
) -> Option<NestedAlignment> {
    let metric_depth_scaled: Vec<f32> = metric_depth
        .iter()
        .enumerate()
        .map(|(i, &m)| {
            let k = &cameras[i / plane].intrinsics;
            let focal = (k[0][0] + k[1][1]) / 2.0;
            m * (focal / 300.0)
        })
        .collect();
    let non_sky: Vec<bool> = metric_sky.iter().map(|&s| s < SKY_THRESHOLD).collect();
    let conf_ns: Vec<f32> = conf.iter().zip(&non_sky).filter(|(_, &n)| n).map(|(&c, _)| c).collect();
    if conf_ns.len() <= 10 {
        return None;
    }
    let median_conf = quantile(&conf_ns, 0.5)?;
    let align_mask: Vec<bool> = (0..depth.len())
        .map(|i| conf[i] >= median_conf && non_sky[i] && metric_depth_scaled[i] > 1e-2 && depth[i] > 1e-3)
        .collect();
    let (mut num, mut den) = (0f64, 0f64);
    for i in (0..depth.len()).filter(|&i| align_mask[i]) {
        num += metric_depth_scaled[i] as f64 * depth[i] as f64;
        den += depth[i] as f64 * depth[i] as f64;
    }
    let scale = (num as f32) / (den as f32).max(1e-12);
    for d in depth.iter_mut() {
        *d *= scale;
    }
    for c in cameras.iter_mut() {
        for row in c.extrinsics.iter_mut() {
            row[3] *= scale;
        }
    }
    let non_sky_depth: Vec<f32> = depth
        .iter()
        .zip(&non_sky)
        .filter(|(_, &n)| n)
        .map(|(&d, _)| d)
        .collect();
    let sky_depth = quantile(&non_sky_depth, 0.99)?.min(200.0);
    for i in 0..depth.len() {
        if !non_sky[i] {
            depth[i] = sky_depth;
            conf[i] = 1.0;
        }
    }
    Some(NestedAlignment {
        metric_depth_scaled,
        non_sky,
        median_conf,
        align_mask,
        scale,
        sky_depth,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn quantile_is_torch_linear() {
        assert_eq!(quantile(&[3.0, 1.0, 2.0], 0.5), Some(2.0));
        assert_eq!(quantile(&[1.0, 2.0, 3.0, 4.0], 0.5), Some(2.5));
        assert_eq!(quantile(&[5.0], 0.99), Some(5.0));
        assert_eq!(quantile(&[], 0.5), None);
        let v: Vec<f32> = (0..101).map(|i| i as f32).collect();
        assert_eq!(quantile(&v, 0.99), Some(99.0));
    }

    #[test]
    fn reference_order_and_inverse() {
        assert_eq!(reference_order(4, 2), vec![2, 0, 1, 3]);
        assert_eq!(reference_order(3, 0), vec![0, 1, 2]);
    }

    #[test]
    fn linspace_matches_endpoints() {
        let v = linspace_f32(-1.0, 1.0, 5);
        assert_eq!(v, vec![-1.0, -0.5, 0.0, 0.5, 1.0]);
        assert_eq!(linspace_f32(0.25, 3.0, 1), vec![0.25]);
    }

    #[test]
    fn identity_pose_is_identity_camera() {
        let c = camera_from_pose(&[0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0, 1.0, 1.0], 28, 42);
        for a in 0..3 {
            for b in 0..4 {
                assert_eq!(c.extrinsics[a][b], if a == b { 1.0 } else { 0.0 });
            }
        }
        assert_eq!(c.intrinsics[0][2], 21.0);
        assert_eq!(c.intrinsics[1][2], 14.0);
        assert!((c.intrinsics[1][1] - 14.0 / 0.5f32.tan()).abs() < 1e-4);
    }
}
