//! `metrics`: the TAPVid-3D metric sweep of numpy tracks.

use std::collections::BTreeMap;

use pyo3::prelude::*;
use trackcraft3r::eval::ScoreOptions;
use trackcraft3r::internals::track::metrics as tm;

use crate::convert::{input, shape_str};
use crate::{to_py, value_err, warn};

/// TAPVid-3D metrics of predicted tracks against ground truth (the official sweep over
/// visibility thresholds 0.1..0.9), the numbers of ``trackcraft3r metrics``.
///
/// Args:
///     gt_tracks, pred_tracks: (T, N, 3) points.
///     gt_visible: (T, N) ground-truth visibility (bool, or numbers: non-zero is visible).
///     pred_visibility: (T, N) predicted visibility probabilities.
///     align: ``"sim3"`` (closed-form Sim(3) on visible points, official), ``"ransac"``
///         (1000 iterations, 0.05 inlier threshold, refit on inliers) or ``"none"``.
///     seed: seed of the RANSAC alignment.
///     variant: ``"official"`` (the sweep above) or ``"tapvid3d"``: the TAPVid-3D paper's
///         protocol (median scaling instead of ``align``, thresholds of 1..16 pixels at each
///         point's depth; keys ``pts_within_1_th05`` .. ``pts_within_16_th05``).
///     focal: ``(fx, fy)`` for ``"tapvid3d"``, in pixels of the evaluation resolution (the
///         paper scales intrinsics to a 256-pixel short side: ``fx * 256 / min(H, W)``).
///
/// Returns:
///     dict of metric name (``average_jaccard_th05``, ``occlusion_accuracy_th05``, ...) to float.
#[pyfunction]
#[pyo3(signature = (gt_tracks, pred_tracks, gt_visible, pred_visibility, align="sim3", seed=0, variant="official", focal=None))]
#[allow(clippy::too_many_arguments)]
pub(crate) fn metrics<'py>(
    py: Python<'py>,
    gt_tracks: &Bound<'py, PyAny>,
    pred_tracks: &Bound<'py, PyAny>,
    gt_visible: &Bound<'py, PyAny>,
    pred_visibility: &Bound<'py, PyAny>,
    align: &str,
    seed: u64,
    variant: &str,
    focal: Option<(f64, f64)>,
) -> PyResult<BTreeMap<String, f64>> {
    let paper_focal = match (variant.to_ascii_lowercase().as_str(), focal) {
        ("official", None) => None,
        ("official", Some(_)) => return Err(value_err("focal is for variant=\"tapvid3d\"".to_string())),
        ("tapvid3d", Some((fx, fy))) if fx.is_finite() && fy.is_finite() && fx > 0.0 && fy > 0.0 => Some((fx, fy)),
        ("tapvid3d", Some((fx, fy))) => return Err(value_err(format!("focal ({fx}, {fy}): both must be positive"))),
        ("tapvid3d", None) => {
            return Err(value_err(
                "variant=\"tapvid3d\" needs focal=(fx, fy) (pixels at a 256-pixel short side)".to_string(),
            ))
        }
        _ => {
            return Err(value_err(format!(
                "variant `{variant}`: use \"official\" or \"tapvid3d\""
            )))
        }
    };
    let alignment = ScoreOptions::alignment_named(&align.to_ascii_lowercase(), seed).map_err(to_py)?;
    let num = b"fiub";
    let g = input::<f64>(py, gt_tracks, "gt_tracks", num, "(T, N, 3) numbers")?;
    let p = input::<f64>(py, pred_tracks, "pred_tracks", num, "(T, N, 3) numbers")?;
    if g.shape.len() != 3 || g.shape[2] != 3 || p.shape != g.shape {
        return Err(value_err(format!(
            "gt_tracks {} and pred_tracks {} must both be (T, N, 3)",
            shape_str(&g.shape),
            shape_str(&p.shape)
        )));
    }
    let (t, n) = (g.shape[0], g.shape[1]);
    let v = input::<f64>(py, gt_visible, "gt_visible", num, "(T, N) bool")?;
    let q = input::<f64>(py, pred_visibility, "pred_visibility", num, "(T, N) probabilities")?;
    if v.shape != [t, n] || q.shape != [t, n] {
        return Err(value_err(format!(
            "gt_visible {} and pred_visibility {} must be ({t}, {n})",
            shape_str(&v.shape),
            shape_str(&q.shape)
        )));
    }
    let vis: Vec<bool> = v.data.iter().map(|&x| x != 0.0).collect();
    let set = tm::TrackSet {
        num_frames: t,
        num_points: n,
        gt_tracks: &g.data,
        pred_tracks: &p.data,
        gt_visible: &vis,
        pred_visibility: &q.data,
    };
    let opts = match paper_focal {
        Some((fx, fy)) => tm::MetricOptions::tapvid3d_paper(fx, fy),
        None => tm::MetricOptions {
            alignment,
            ..Default::default()
        },
    };
    let report = py
        .detach(|| tm::compute_metrics(&set, &opts))
        .map_err(|e| value_err(e.to_string()))?;
    for w in &report.warnings {
        warn(py, w)?;
    }
    Ok(report.metrics)
}
