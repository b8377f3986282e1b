//! Scoring tracks against ground truth: the WorldTrack / TAPVid-3D clip layout and the
//! official protocol, shared by `trackcraft3r eval`, `trackcraft3r batch --score` and the
//! Python/Ray pipeline (`run_job(score=...)`), so the three give the same numbers.
//!
//! A clip NPZ with ground truth holds the clip arrays of [`Clip::from_arrays`] plus
//! `tracks_XYZ` (T, N, 3) in each frame's camera coordinates, `visibility` (T, N) and
//! optionally `extrinsics_w2c_gt` (T, 4, 4; default `extrinsics_w2c`). [`GroundTruth::read`]
//! selects the frames like the official script (every `stride`-th, the first `frames` of
//! them), picks the queries (the GT points visible in frame 0, projected into frame-0 pixels)
//! and moves the ground truth into frame-0 camera coordinates with the GT cameras
//! (`w2c_gt[0] * inverse(w2c_gt[t]) * X_t`), so prediction and ground truth share the frame-0
//! camera. [`score`] reads each query's predicted track at its model pixel (mapped like the
//! intrinsics, `x * content_w / W + left`, then rounded) and runs the metric sweep.

use std::collections::BTreeMap;
use std::path::Path;

use tc3r_io::npy::Array;
use tc3r_track::clip::{check_selection, frame_indices};
use tc3r_track::metrics::{compute_metrics, Alignment, MetricOptions, TrackSet};
use tc3r_track::preprocess::{mat4, DMat4, DVec4};
use tc3r_track::resize::{self, ResizeMode, ResizePlan};

use crate::{Clip, Error, Extrinsics, Tracks};

/// Which protocol to score with.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum Variant {
    /// The released evaluation: the metric sweep after [`ScoreOptions::alignment`].
    #[default]
    Official,
    /// The TAPVid-3D paper's: median scaling, thresholds of 1..16 pixels at each point's
    /// depth with the clip's focal lengths scaled to a 256-pixel short side.
    Tapvid3d,
}

impl Variant {
    /// `"official"` or `"tapvid3d"` (what [`str::parse`] reads).
    pub fn as_str(self) -> &'static str {
        match self {
            Variant::Official => "official",
            Variant::Tapvid3d => "tapvid3d",
        }
    }
}

impl std::str::FromStr for Variant {
    type Err = Error;
    fn from_str(s: &str) -> Result<Variant, Error> {
        match s {
            "official" => Ok(Variant::Official),
            "tapvid3d" => Ok(Variant::Tapvid3d),
            _ => Err(Error::Input(format!("score variant `{s}`: use official or tapvid3d"))),
        }
    }
}

/// RANSAC Sim(3) with the defaults of [`Alignment::ransac`] (1000 iterations, inlier
/// threshold 0.05) and this seed.
pub fn ransac(seed: u64) -> Alignment {
    match Alignment::ransac() {
        Alignment::Sim3Ransac {
            iterations,
            inlier_threshold,
            ..
        } => Alignment::Sim3Ransac {
            iterations,
            inlier_threshold,
            seed,
        },
        other => other,
    }
}

/// How to score.
#[derive(Clone, Debug, PartialEq)]
pub struct ScoreOptions {
    /// The protocol.
    pub variant: Variant,
    /// Alignment of the predictions before the official sweep (ignored by
    /// [`Variant::Tapvid3d`], which median-scales).
    pub alignment: Alignment,
}

impl Default for ScoreOptions {
    fn default() -> Self {
        ScoreOptions {
            variant: Variant::Official,
            alignment: Alignment::Sim3,
        }
    }
}

impl ScoreOptions {
    /// The alignment by name: `sim3`, `ransac` (1000 iterations, threshold 0.05, `seed`) or `none`.
    pub fn alignment_named(name: &str, seed: u64) -> Result<Alignment, Error> {
        match name {
            "sim3" => Ok(Alignment::Sim3),
            "none" => Ok(Alignment::None),
            "ransac" => Ok(ransac(seed)),
            _ => Err(Error::Input(format!("alignment `{name}`: use sim3, ransac or none"))),
        }
    }

    /// The alignment as the per-clip records name it.
    pub fn alignment_name(&self) -> &'static str {
        match (self.variant, &self.alignment) {
            (Variant::Tapvid3d, _) | (_, Alignment::MedianScale) => "median",
            (_, Alignment::Sim3) => "sim3",
            (_, Alignment::Sim3Ransac { .. }) => "ransac",
            (_, Alignment::None) => "none",
        }
    }
}

/// The ground truth of a clip, for the frames selected from it.
#[derive(Clone, Debug)]
pub struct GroundTruth {
    /// The selected frames, as indices into the file's frames.
    pub frame_indices: Vec<usize>,
    /// Frames in the file.
    pub source_frames: usize,
    /// GT points in the file.
    pub points: usize,
    /// (point index, x, y): frame-0 projection of each query in clip pixels (not rounded).
    pub queries: Vec<(usize, f64, f64)>,
    /// (T', Q, 3) ground truth of the queries in GT frame-0 camera coordinates.
    pub tracks: Vec<f64>,
    /// (T', Q) ground-truth visibility of the queries.
    pub visible: Vec<bool>,
    /// What was noticed (points that cannot be queries; the clip's own repairs are in
    /// [`Clip::warnings`]).
    pub warnings: Vec<String>,
}

/// Whether named arrays carry ground truth ([`GroundTruth::from_arrays`] can read them).
pub fn has_ground_truth(arrays: &BTreeMap<String, Array>) -> bool {
    arrays.contains_key("tracks_XYZ") && arrays.contains_key("visibility")
}

fn array<'a>(a: &'a BTreeMap<String, Array>, k: &str) -> Result<&'a Array, Error> {
    a.get(k).ok_or_else(|| {
        Error::Input(format!(
            "missing array `{k}` (found: {:?})",
            a.keys().collect::<Vec<_>>()
        ))
    })
}

fn matrices(e: &Array, t: usize, name: &str) -> Result<Vec<DMat4>, Error> {
    if e.shape != [t, 4, 4] {
        return Err(Error::Input(format!(
            "{name} has shape {:?}, expected ({t}, 4, 4)",
            e.shape
        )));
    }
    let v = e.to_f64()?;
    (0..t)
        .map(|i| {
            let mut m = [[0.0; 4]; 4];
            for (r, row) in m.iter_mut().enumerate() {
                for (c, x) in row.iter_mut().enumerate() {
                    *x = v[i * 16 + r * 4 + c];
                }
            }
            let m = mat4(&m);
            let det = m.determinant();
            if !(det.is_finite() && det.abs() > 1e-9) {
                return Err(Error::Input(format!(
                    "{name} of frame {i} is not invertible (determinant {det})"
                )));
            }
            Ok(m)
        })
        .collect()
}

impl GroundTruth {
    /// Read a clip NPZ with ground truth: the clip with its frames selected, and its ground truth.
    pub fn read(path: &Path, frames: Option<usize>, stride: usize) -> Result<(Clip, GroundTruth), Error> {
        let arrays = tc3r_io::npz::read_npz(path)?;
        let clip = Clip::from_arrays(&arrays, Extrinsics::WorldToCamera)
            .map_err(|e| Error::Input(format!("{}: clip: {e}", path.display())))?;
        let gt = GroundTruth::from_arrays(&arrays, &clip, frames, stride)
            .map_err(|e| Error::Input(format!("{}: {e}", path.display())))?;
        Ok((clip.select_frames(frames, stride)?, gt))
    }

    /// The ground truth in the NPZ at `path` for `clip` (all its frames, read from that NPZ
    /// or its side files), or None when the NPZ has none ([`has_ground_truth`]).
    pub fn read_if_present(
        path: &Path,
        clip: &Clip,
        frames: Option<usize>,
        stride: usize,
    ) -> Result<Option<GroundTruth>, Error> {
        let arrays = tc3r_io::npz::read_npz(path)?;
        if !has_ground_truth(&arrays) {
            return Ok(None);
        }
        let gt = GroundTruth::from_arrays(&arrays, clip, frames, stride)
            .map_err(|e| Error::Input(format!("{}: ground truth: {e}", path.display())))?;
        Ok(Some(gt))
    }

    /// The ground truth in `arrays` for `clip` (read from the same arrays, all its frames),
    /// after selecting every `stride`-th frame, the first `frames` of them. Everything that
    /// makes a clip unusable for scoring fails here, before any model work.
    pub fn from_arrays(
        arrays: &BTreeMap<String, Array>,
        clip: &Clip,
        frames: Option<usize>,
        stride: usize,
    ) -> Result<GroundTruth, Error> {
        check_selection(frames, stride)?;
        let tracks = array(arrays, "tracks_XYZ")?;
        let visibility = array(arrays, "visibility")?;
        let (t, hgt, wid) = (clip.frames, clip.height, clip.width);
        if tracks.shape.len() != 3 || tracks.shape[0] != t || tracks.shape[2] != 3 {
            return Err(Error::Input(format!(
                "tracks_XYZ has shape {:?}, expected ({t}, N, 3) for the clip's {t} frames",
                tracks.shape
            )));
        }
        let n = tracks.shape[1];
        if visibility.shape != [t, n] {
            return Err(Error::Input(format!(
                "visibility has shape {:?}, expected ({t}, {n}) like tracks_XYZ",
                visibility.shape
            )));
        }
        let gt_xyz = tracks.to_f64()?;
        let gt_vis = visibility.to_bool()?;
        let gt_w2c = match arrays.get("extrinsics_w2c_gt") {
            Some(e) => matrices(e, t, "extrinsics_w2c_gt")?,
            None => matrices(array(arrays, "extrinsics_w2c")?, t, "extrinsics_w2c")?,
        };
        let idx = frame_indices(t, frames, stride);

        let mut warnings = Vec::new();
        let [fx, fy, cx, cy] = clip.intrinsics;
        let (mut visible, mut behind, mut outside) = (0usize, 0usize, 0usize);
        let mut queries = Vec::new();
        for p in 0..n {
            if !gt_vis[p] {
                continue;
            }
            visible += 1;
            let [x, y, z] = [gt_xyz[3 * p], gt_xyz[3 * p + 1], gt_xyz[3 * p + 2]];
            if !(x.is_finite() && y.is_finite() && z.is_finite() && z > 1e-9) {
                behind += 1;
                continue;
            }
            let (u, v) = (fx * x / z + cx, fy * y / z + cy);
            let (ur, vr) = (u.round(), v.round());
            if !(ur >= 0.0 && vr >= 0.0 && ur <= (wid - 1) as f64 && vr <= (hgt - 1) as f64) {
                outside += 1;
                continue;
            }
            queries.push((p, u, v));
        }
        if queries.is_empty() {
            return Err(Error::Input(format!(
                "no visible query points: of {n} GT points {visible} are visible in frame 0, {behind} of them behind the camera or not finite, {outside} outside the {wid}x{hgt} image"
            )));
        }
        if behind + outside > 0 {
            warnings.push(format!(
                "{} of the {visible} points visible in frame 0 are not queries: {behind} behind the camera or not finite, {outside} outside the image",
                behind + outside
            ));
        }

        let q = queries.len();
        let to_world0 = gt_w2c[idx[0]];
        let mut gt_tracks = Vec::with_capacity(idx.len() * q * 3);
        let mut gt_visible = Vec::with_capacity(idx.len() * q);
        for &f in &idx {
            let m = to_world0 * gt_w2c[f].inverse();
            for &(p, _, _) in &queries {
                let i = f * n + p;
                let c = m * DVec4::new(gt_xyz[3 * i], gt_xyz[3 * i + 1], gt_xyz[3 * i + 2], 1.0);
                gt_tracks.extend([c.x / c.w, c.y / c.w, c.z / c.w]);
                gt_visible.push(gt_vis[i]);
            }
        }
        Ok(GroundTruth {
            frame_indices: idx,
            source_frames: t,
            points: n,
            queries,
            tracks: gt_tracks,
            visible: gt_visible,
            warnings,
        })
    }
}

/// The scores of one clip.
#[derive(Clone, Debug, PartialEq)]
pub struct Score {
    /// Query points scored.
    pub queries: usize,
    /// Every metric of the sweep by key (`average_jaccard_th05`, ...).
    pub metrics: BTreeMap<String, f64>,
    /// What the metrics noticed (e.g. a degenerate alignment).
    pub warnings: Vec<String>,
}

/// The TAPVid-3D paper's focal lengths: the clip's, scaled to a 256-pixel short side.
fn paper_focal(k: [f64; 4], h: usize, w: usize) -> (f64, f64) {
    let s = 256.0 / h.min(w).max(1) as f64;
    (k[0] * s, k[1] * s)
}

/// Clip pixel (x, y) (sub-pixel, inside the clip image) -> model pixel, mapped like the
/// intrinsics (`x * content_w / in_w + left`), rounded, and kept on the resized content.
fn model_pixel(x: f64, y: f64, p: &ResizePlan) -> (usize, usize) {
    let map = |c: f64, content: usize, input: usize, off: usize| {
        let m = (c * content as f64 / input as f64 + off as f64).round();
        (m.max(off as f64) as usize).min(off + content - 1)
    };
    (map(x, p.content_w, p.in_w, p.left), map(y, p.content_h, p.in_h, p.top))
}

/// Score `tracks` (of `clip`, the clip [`GroundTruth::read`] returned, tracked with resize
/// mode `mode`) against `gt`.
pub fn score(
    gt: &GroundTruth,
    clip: &Clip,
    tracks: &Tracks,
    mode: ResizeMode,
    o: &ScoreOptions,
) -> Result<Score, Error> {
    let n_frames = gt.frame_indices.len();
    let (h, w) = (tracks.height, tracks.width);
    if tracks.frames != n_frames || clip.frames != n_frames {
        return Err(Error::Input(format!(
            "the ground truth has {n_frames} selected frames, the clip {} and its tracks {}",
            clip.frames, tracks.frames
        )));
    }
    let plan = resize::plan(clip.height, clip.width, h, w, mode);
    let pix: Vec<(usize, usize)> = gt.queries.iter().map(|&(_, x, y)| model_pixel(x, y, &plan)).collect();
    let q = pix.len();
    let (mut pred, mut vis) = (Vec::with_capacity(n_frames * q * 3), Vec::with_capacity(n_frames * q));
    for t in 0..n_frames {
        for &(u, v) in &pix {
            let i = (t * h + v) * w + u;
            pred.extend(tracks.track_map[3 * i..3 * i + 3].iter().map(|&x| x as f64));
            vis.push(tracks.visibility[i] as f64);
        }
    }
    let set = TrackSet {
        num_frames: n_frames,
        num_points: q,
        gt_tracks: &gt.tracks,
        pred_tracks: &pred,
        gt_visible: &gt.visible,
        pred_visibility: &vis,
    };
    let mopts = match o.variant {
        Variant::Official => MetricOptions {
            alignment: o.alignment.clone(),
            ..Default::default()
        },
        Variant::Tapvid3d => {
            let (fx, fy) = paper_focal(clip.intrinsics, clip.height, clip.width);
            MetricOptions::tapvid3d_paper(fx, fy)
        }
    };
    let report = compute_metrics(&set, &mopts).map_err(|e| Error::Input(format!("metrics: {e}")))?;
    Ok(Score {
        queries: q,
        metrics: report.metrics,
        warnings: report.warnings,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn model_pixel_follows_the_intrinsics_mapping() {
        // Stretch 80x120 -> 64x96: x * 0.8, y * 0.8.
        let p = resize::plan(80, 120, 64, 96, ResizeMode::Stretch);
        assert_eq!(model_pixel(0.0, 0.0, &p), (0, 0));
        assert_eq!(model_pixel(119.0, 79.0, &p), (95, 63));
        assert_eq!(model_pixel(10.0, 20.0, &p), (8, 16));
        // Pad 60x128 -> 64x96: scale 0.75, content 45x96 at row 9.
        let p = resize::plan(60, 128, 64, 96, ResizeMode::Pad);
        assert_eq!((p.content_h, p.top), (45, 9));
        assert_eq!(model_pixel(0.0, 0.0, &p), (0, 9));
        assert_eq!(model_pixel(127.0, 59.0, &p), (95, 53));
        assert_eq!(model_pixel(64.0, 30.0, &p), (48, 32));
    }

    #[test]
    fn frame_selection_matches_the_official_script() {
        assert_eq!(frame_indices(10, None, 1), (0..10).collect::<Vec<_>>());
        assert_eq!(frame_indices(10, None, 3), vec![0, 3, 6, 9]);
        assert_eq!(frame_indices(10, Some(2), 3), vec![0, 3]);
        assert_eq!(frame_indices(3, Some(8), 1), vec![0, 1, 2]);
    }

    #[test]
    fn names_round_trip() {
        for v in [Variant::Official, Variant::Tapvid3d] {
            assert_eq!(v.as_str().parse::<Variant>().unwrap(), v);
        }
        assert!("paper".parse::<Variant>().is_err());
        for (n, seed) in [("sim3", 0), ("ransac", 7), ("none", 0)] {
            let o = ScoreOptions {
                variant: Variant::Official,
                alignment: ScoreOptions::alignment_named(n, seed).unwrap(),
            };
            assert_eq!(o.alignment_name(), n);
        }
        assert!(matches!(ransac(7), Alignment::Sim3Ransac { seed: 7, .. }));
        assert!(ScoreOptions::alignment_named("umeyama", 0).is_err());
    }
}
