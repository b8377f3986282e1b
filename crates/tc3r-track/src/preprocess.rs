//! Clip preprocessing on the host: RGB to model range and the reconstruction pointmap with
//! its percentile-inlier normalization (docs/model.md §1-§2). Computed in f64.

pub use glam::{DMat4, DVec4};

pub use crate::clip::camera::mat4;
use crate::clip::Clip;
use crate::{Result, TrackError};

/// Preprocessing constants (the official ones by default).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PreprocessConfig {
    pub max_depth: f64,
    pub percentile_lo: f64,
    pub percentile_hi: f64,
}

impl Default for PreprocessConfig {
    fn default() -> Self {
        PreprocessConfig {
            max_depth: 80.0,
            percentile_lo: 2.0,
            percentile_hi: 98.0,
        }
    }
}

/// The reconstruction pointmap and its normalization.
#[derive(Clone, Debug)]
pub struct Pointmap {
    /// (T, H, W, 3) in frame-0 camera space, z clipped.
    pub recon: Vec<f32>,
    /// (T, H, W, 3) normalized: (p - mean) / (scale + 1e-6).
    pub normalized: Vec<f32>,
    pub mean: [f64; 3],
    pub scale: f64,
}

/// RGB (T, H, W, 3) u8 -> model range, channel-first (T, 3, H, W).
pub fn rgb_to_model(rgb: &[u8], frames: usize, h: usize, w: usize) -> Vec<f32> {
    let mut out = vec![0f32; frames * 3 * h * w];
    for t in 0..frames {
        for p in 0..h * w {
            for c in 0..3 {
                out[(t * 3 + c) * h * w + p] = rgb[(t * h * w + p) * 3 + c] as f32 * (2.0 / 255.0) - 1.0;
            }
        }
    }
    out
}

/// (T, H, W, 3) -> (T, 3, H, W).
pub fn hwc_to_chw(x: &[f32], frames: usize, h: usize, w: usize) -> Vec<f32> {
    let mut out = vec![0f32; x.len()];
    for t in 0..frames {
        for p in 0..h * w {
            for c in 0..3 {
                out[(t * 3 + c) * h * w + p] = x[(t * h * w + p) * 3 + c];
            }
        }
    }
    out
}

/// numpy's default percentile (linear interpolation) of `v`, which is reordered.
pub fn percentile(v: &mut [f64], p: f64) -> f64 {
    let n = v.len();
    if n == 0 {
        return f64::NAN;
    }
    let pos = (n - 1) as f64 * p / 100.0;
    let lo = pos.floor() as usize;
    let frac = pos - lo as f64;
    let (_, a, rest) = v.select_nth_unstable_by(lo, f64::total_cmp);
    let a = *a;
    if frac == 0.0 || lo + 1 >= n {
        return a;
    }
    let b = rest.iter().copied().fold(f64::INFINITY, f64::min);
    a + (b - a) * frac
}

/// Back-project every pixel with its depth into frame-0 camera space, clip z, normalize.
pub fn pointmap(clip: &Clip, cfg: &PreprocessConfig) -> Result<Pointmap> {
    clip.validate()?;
    pointmap_of_valid(clip, cfg)
}

/// [`pointmap`] of a clip that passed [`Clip::validate`] (rigid, hence invertible,
/// extrinsics and positive focal lengths).
pub(crate) fn pointmap_of_valid(clip: &Clip, cfg: &PreprocessConfig) -> Result<Pointmap> {
    let (t, h, w) = (clip.frames, clip.height, clip.width);
    let [fx, fy, cx, cy] = clip.intrinsics;
    let w0 = mat4(&clip.w2c[0]);
    let mut pts = vec![0f64; t * h * w * 3];
    for j in 0..t {
        let m = w0 * mat4(&clip.w2c[j]).inverse();
        for v in 0..h {
            for u in 0..w {
                let i = (j * h + v) * w + u;
                let z = clip.depth[i] as f64;
                let p = m * DVec4::new((u as f64 - cx) / fx * z, (v as f64 - cy) / fy * z, z, 1.0);
                pts[i * 3] = p.x;
                pts[i * 3 + 1] = p.y;
                pts[i * 3 + 2] = p.z.clamp(1e-6, cfg.max_depth);
            }
        }
    }
    let mut zs: Vec<f64> = pts.chunks_exact(3).map(|p| p[2]).collect();
    if zs.iter().any(|z| !z.is_finite()) {
        return Err(TrackError::Input(
            "pointmap has non-finite values: check depth and extrinsics for NaN/inf".into(),
        ));
    }
    let zlo = percentile(&mut zs, cfg.percentile_lo);
    let zhi = percentile(&mut zs, cfg.percentile_hi);
    let inlier = |p: &[f64]| p[2] >= zlo && p[2] <= zhi;
    let mut sum = [0f64; 3];
    let mut count = 0usize;
    for p in pts.chunks_exact(3).filter(|p| inlier(p)) {
        for c in 0..3 {
            sum[c] += p[c];
        }
        count += 1;
    }
    let mean = sum.map(|s| s / count.max(1) as f64);
    let scale = pts
        .chunks_exact(3)
        .filter(|p| inlier(p))
        .map(|p| ((p[0] - mean[0]).powi(2) + (p[1] - mean[1]).powi(2) + (p[2] - mean[2]).powi(2)).sqrt())
        .fold(0.0, f64::max);
    let denom = scale + 1e-6;
    let normalized = pts
        .iter()
        .enumerate()
        .map(|(i, &p)| ((p - mean[i % 3]) / denom) as f32)
        .collect();
    Ok(Pointmap {
        recon: pts.iter().map(|&p| p as f32).collect(),
        normalized,
        mean,
        scale,
    })
}
