//! Videos with more frames than one DA3 pass fits: chunks of `K` views that overlap by `O`,
//! each chunk run as its own any-view forward and brought into the first chunk's world by the
//! similarity (scale, rotation, translation: Sim(3)) that best maps its overlap frames' 3D
//! points onto the same pixels' points already placed (the approach DA3's maintainers
//! recommend for long sequences). docs/da3.md section 14 has the details.
//!
//! - [`chunk_ranges`]: the frame windows (the last one ends at the last frame);
//! - [`fit_sim3`]: the weighted least-squares similarity between two point sets (Horn's
//!   closed form: the rotation from the top eigenvector of his 4 x 4 matrix, then the scale and
//!   the translation);
//! - [`merge`]: the chunks' outputs as one prediction over all frames: a chunk's cameras moved
//!   by its Sim(3) and its depth scaled by the Sim(3)'s scale; overlap frames keep the values
//!   already placed.
//!
//! A pass over all frames at once is the official path; chunking is only used when the frames
//! do not fit (or when asked), and its result depends on the chunking.

use std::ops::Range;

use glam::{DMat3, DQuat, DVec3};
use tc3r_model::da3::{Camera, Da3Output};

/// Errors of chunking and merging.
#[derive(Debug, thiserror::Error, PartialEq, Eq)]
pub enum ChunkError {
    /// A chunk of fewer than two views, or an overlap that leaves no new frame per chunk.
    #[error("DA3 chunks of {views} views overlapping by {overlap}: a chunk needs at least 2 views and at least one frame beyond its overlap")]
    Size { views: usize, overlap: usize },
    /// The chunks' outputs do not tile the frames as [`chunk_ranges`] made them.
    #[error("DA3 chunks: {0}")]
    Layout(String),
    /// A chunk's output has no cameras (a mono / metric model): nothing to align.
    #[error("DA3 chunks: chunk {chunk} has no cameras; chunked geometry needs an any-view or the nested model")]
    NoCameras { chunk: usize },
    /// The overlap frames gave no usable points (no finite positive depth in both chunks).
    #[error("DA3 chunks: chunk {chunk} shares no usable points with the frames before it (overlap frames {frames:?})")]
    Degenerate { chunk: usize, frames: Range<usize> },
}

/// The default overlap of chunks of `views` views: a quarter, at least 1, leaving one new frame.
pub fn default_overlap(views: usize) -> usize {
    (views / 4).max(1).min(views.saturating_sub(1))
}

/// Windows of `views` frames over `frames` frames, each starting `views - overlap` after the
/// previous one; the last window ends at the last frame (so it may overlap more). One window
/// when `frames <= views`.
pub fn chunk_ranges(frames: usize, views: usize, overlap: usize) -> Result<Vec<Range<usize>>, ChunkError> {
    if views < 2 || overlap == 0 || overlap >= views {
        return Err(ChunkError::Size { views, overlap });
    }
    if frames <= views {
        return Ok(std::iter::once(0..frames).collect());
    }
    let step = views - overlap;
    let mut out = Vec::new();
    let mut s = 0;
    loop {
        if s + views >= frames {
            out.push(frames - views..frames);
            break;
        }
        out.push(s..s + views);
        s += step;
    }
    Ok(out)
}

/// The most views, `2..=frames`, whose planned peak `peak(views)` fits `budget` (the plan
/// grows with the views: found by bisection); `frames` when all fit one pass; `None` when not
/// even `min(2, frames)` views fit.
pub fn views_within(frames: usize, budget: u64, peak: impl Fn(usize) -> u64) -> Option<usize> {
    if frames == 0 || peak(frames) <= budget {
        return Some(frames);
    }
    if peak(2.min(frames)) > budget {
        return None;
    }
    let (mut lo, mut hi) = (2, frames);
    while hi - lo > 1 {
        let mid = (lo + hi) / 2;
        if peak(mid) <= budget {
            lo = mid;
        } else {
            hi = mid;
        }
    }
    Some(lo)
}

/// A similarity `x -> scale * rotation * x + translation`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Sim3 {
    pub scale: f64,
    pub rotation: DMat3,
    pub translation: DVec3,
}

impl Sim3 {
    pub const IDENTITY: Sim3 = Sim3 {
        scale: 1.0,
        rotation: DMat3::IDENTITY,
        translation: DVec3::ZERO,
    };

    pub fn apply(&self, p: DVec3) -> DVec3 {
        self.scale * (self.rotation * p) + self.translation
    }
}

/// Eigenvalues and eigenvectors (columns) of a symmetric 4 x 4 matrix, by cyclic Jacobi
/// rotations.
fn symmetric_eigen4(mut a: [[f64; 4]; 4]) -> ([f64; 4], [[f64; 4]; 4]) {
    let mut v = [[0f64; 4]; 4];
    for (i, row) in v.iter_mut().enumerate() {
        row[i] = 1.0;
    }
    for _sweep in 0..64 {
        let off: f64 = (0..4)
            .flat_map(|i| (0..4).filter(move |&j| j != i).map(move |j| (i, j)))
            .map(|(i, j)| a[i][j] * a[i][j])
            .sum();
        let scale: f64 = (0..4).map(|i| a[i][i] * a[i][i]).sum::<f64>().max(1e-300);
        if off <= 1e-30 * scale {
            break;
        }
        for p in 0..3 {
            for q in p + 1..4 {
                if a[p][q].abs() < 1e-300 {
                    continue;
                }
                let theta = (a[q][q] - a[p][p]) / (2.0 * a[p][q]);
                let t = theta.signum() / (theta.abs() + (theta * theta + 1.0).sqrt());
                let t = if theta == 0.0 { 1.0 } else { t };
                let c = 1.0 / (t * t + 1.0).sqrt();
                let s = t * c;
                for row in a.iter_mut() {
                    let (akp, akq) = (row[p], row[q]);
                    row[p] = c * akp - s * akq;
                    row[q] = s * akp + c * akq;
                }
                let (rp, rq) = (a[p], a[q]);
                for k in 0..4 {
                    a[p][k] = c * rp[k] - s * rq[k];
                    a[q][k] = s * rp[k] + c * rq[k];
                }
                for row in v.iter_mut() {
                    let (vp, vq) = (row[p], row[q]);
                    row[p] = c * vp - s * vq;
                    row[q] = s * vp + c * vq;
                }
            }
        }
    }
    ([a[0][0], a[1][1], a[2][2], a[3][3]], v)
}

/// The similarity `T` minimizing `sum w_i |T(src_i) - dst_i|^2` (rotation by Horn's quaternion
/// method, then the scale `sum w (dst' . R src') / sum w |src'|^2` on the centred points, then
/// the translation). `None` when the weights sum to zero or the source points coincide.
pub fn fit_sim3(src: &[DVec3], dst: &[DVec3], weights: &[f64]) -> Option<Sim3> {
    let n = src.len().min(dst.len()).min(weights.len());
    let wsum: f64 = weights[..n].iter().filter(|w| **w > 0.0).sum();
    if wsum.is_nan() || wsum <= 0.0 {
        return None;
    }
    let (mut ms, mut md) = (DVec3::ZERO, DVec3::ZERO);
    for i in 0..n {
        let w = weights[i].max(0.0);
        ms += w * src[i];
        md += w * dst[i];
    }
    ms /= wsum;
    md /= wsum;
    let mut s = [[0f64; 3]; 3];
    let mut ss = 0f64;
    for i in 0..n {
        let w = weights[i].max(0.0);
        let (a, b) = (src[i] - ms, dst[i] - md);
        let (a, b) = (a.to_array(), b.to_array());
        for (r, row) in s.iter_mut().enumerate() {
            for (c, v) in row.iter_mut().enumerate() {
                *v += w * a[r] * b[c];
            }
        }
        ss += w * (a[0] * a[0] + a[1] * a[1] + a[2] * a[2]);
    }
    if ss.is_nan() || ss <= 1e-300 {
        return None;
    }
    let [[sxx, sxy, sxz], [syx, syy, syz], [szx, szy, szz]] = s;
    let nm = [
        [sxx + syy + szz, syz - szy, szx - sxz, sxy - syx],
        [syz - szy, sxx - syy - szz, sxy + syx, szx + sxz],
        [szx - sxz, sxy + syx, -sxx + syy - szz, syz + szy],
        [sxy - syx, szx + sxz, syz + szy, -sxx - syy + szz],
    ];
    let (vals, vecs) = symmetric_eigen4(nm);
    let top = (0..4).fold(0, |b, i| if vals[i] > vals[b] { i } else { b });
    let q = DQuat::from_xyzw(vecs[1][top], vecs[2][top], vecs[3][top], vecs[0][top]).normalize();
    let rotation = DMat3::from_quat(q);
    let mut num = 0f64;
    for i in 0..n {
        let w = weights[i].max(0.0);
        num += w * (dst[i] - md).dot(rotation * (src[i] - ms));
    }
    let scale = num / ss;
    if !(scale.is_finite() && scale > 0.0) {
        return None;
    }
    Some(Sim3 {
        scale,
        rotation,
        translation: md - scale * (rotation * ms),
    })
}

/// A camera's world-to-camera rotation and translation in f64.
fn w2c(c: &Camera) -> (DMat3, DVec3) {
    let e = &c.extrinsics;
    let r = DMat3::from_cols(
        DVec3::new(e[0][0] as f64, e[1][0] as f64, e[2][0] as f64),
        DVec3::new(e[0][1] as f64, e[1][1] as f64, e[2][1] as f64),
        DVec3::new(e[0][2] as f64, e[1][2] as f64, e[2][2] as f64),
    );
    (r, DVec3::new(e[0][3] as f64, e[1][3] as f64, e[2][3] as f64))
}

/// `c` seen from the world `T(old world)`, its depths scaled by `T.scale`: `R' = R Tr^T`,
/// `t' = s t - R' Tt` (so `R' T(X) + t' = s (R X + t)`).
pub fn move_camera(c: &Camera, t: &Sim3) -> Camera {
    let (r, tr) = w2c(c);
    let r2 = r * t.rotation.transpose();
    let t2 = t.scale * tr - r2 * t.translation;
    let mut out = *c;
    for row in 0..3 {
        for col in 0..3 {
            out.extrinsics[row][col] = r2.col(col)[row] as f32;
        }
        out.extrinsics[row][3] = t2[row] as f32;
    }
    out
}

/// The world point of pixel `(u, v)` at depth `z` of camera `c`.
fn unproject(c: &Camera, (r, t): &(DMat3, DVec3), u: usize, v: usize, z: f64) -> DVec3 {
    let k = &c.intrinsics;
    let (fx, fy, cx, cy) = (k[0][0] as f64, k[1][1] as f64, k[0][2] as f64, k[1][2] as f64);
    let x = DVec3::new((u as f64 - cx) / fx * z, (v as f64 - cy) / fy * z, z);
    r.transpose() * (x - *t)
}

/// Pixels sampled every `STRIDE` rows and columns of each overlap frame.
const STRIDE: usize = 2;

/// The chunks' outputs (each over its window of [`chunk_ranges`], in order) as one prediction
/// over `frames` frames in the first chunk's world; returns it with each chunk's Sim(3) (the
/// first the identity). Weights of the fit: the smaller of the two confidences of a pixel
/// (1 without confidence).
pub fn merge(parts: Vec<(Range<usize>, Da3Output)>, frames: usize) -> Result<(Da3Output, Vec<Sim3>), ChunkError> {
    let mut it = parts.into_iter().enumerate();
    let Some((_, (r0, first))) = it.next() else {
        return Err(ChunkError::Layout("no chunks".into()));
    };
    if r0.start != 0 || first.views != r0.len() {
        return Err(ChunkError::Layout(format!(
            "the first chunk covers {r0:?} with {} views",
            first.views
        )));
    }
    let (h, w) = (first.height, first.width);
    let plane = h * w;
    let mut out = first;
    let mut cams = out.cameras.take().ok_or(ChunkError::NoCameras { chunk: 0 })?;
    out.rays = None;
    out.nested = None;
    out.stages = Default::default();
    let mut sims = vec![Sim3::IDENTITY];
    let mut end = r0.end;
    for (ci, (r, o)) in it {
        if o.views != r.len() || (o.height, o.width) != (h, w) || r.start >= end || r.end <= end {
            return Err(ChunkError::Layout(format!(
                "chunk {ci} covers {r:?} with {} views of {}x{} after frames 0..{end} of {}x{}",
                o.views, o.height, o.width, h, w
            )));
        }
        let cc = o.cameras.as_ref().ok_or(ChunkError::NoCameras { chunk: ci })?;
        let ov = end - r.start;
        let (mut src, mut dst, mut wts) = (Vec::new(), Vec::new(), Vec::new());
        for (j, cb) in cc.iter().enumerate().take(ov) {
            let g = r.start + j;
            let ca = &cams[g];
            let (pa, pb) = (w2c(ca), w2c(cb));
            for v in (0..h).step_by(STRIDE) {
                for u in (0..w).step_by(STRIDE) {
                    let (ia, ib) = (g * plane + v * w + u, j * plane + v * w + u);
                    let (za, zb) = (out.depth[ia] as f64, o.depth[ib] as f64);
                    if !(za.is_finite() && zb.is_finite() && za > 0.0 && zb > 0.0) {
                        continue;
                    }
                    let wt = match (&out.depth_conf, &o.depth_conf) {
                        (Some(a), Some(b)) => (a[ia].min(b[ib]) as f64).max(0.0),
                        _ => 1.0,
                    };
                    src.push(unproject(cb, &pb, u, v, zb));
                    dst.push(unproject(ca, &pa, u, v, za));
                    wts.push(wt);
                }
            }
        }
        let sim = fit_sim3(&src, &dst, &wts).ok_or(ChunkError::Degenerate {
            chunk: ci,
            frames: r.start..end,
        })?;
        let s = sim.scale as f32;
        out.depth.extend(o.depth[ov * plane..].iter().map(|d| d * s));
        out.depth_conf = match (out.depth_conf.take(), &o.depth_conf) {
            (Some(mut a), Some(b)) => {
                a.extend_from_slice(&b[ov * plane..]);
                Some(a)
            }
            _ => None,
        };
        out.sky = match (out.sky.take(), &o.sky) {
            (Some(mut a), Some(b)) => {
                a.extend_from_slice(&b[ov * plane..]);
                Some(a)
            }
            _ => None,
        };
        cams.extend(cc[ov..].iter().map(|c| move_camera(c, &sim)));
        sims.push(sim);
        end = r.end;
    }
    if end != frames {
        return Err(ChunkError::Layout(format!("the chunks end at frame {end} of {frames}")));
    }
    out.views = frames;
    out.cameras = Some(cams);
    Ok((out, sims))
}
