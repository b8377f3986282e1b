//! TAPVid-3D style metrics for 3D tracks, as the official TrackCraft3R
//! evaluation reports them.
//!
//! # The official sweep ([`MetricOptions::default`])
//! 1. **Alignment**: one closed-form Sim(3) (Umeyama) fit of the predicted
//!    tracks onto the ground truth, using every point that is visible in the
//!    ground truth, over all frames (`gt_visible`, not the predicted
//!    visibility), with scale. Points whose prediction is not finite are left
//!    out of the fit. The fit is applied to every predicted point.
//! 2. For each visibility threshold `th` in 0.1, 0.2, ..., 0.9 (key suffix
//!    `_th01` .. `_th09`): a point is **predicted visible iff
//!    `pred_visibility > th`** (occluded otherwise, NaN counts as occluded).
//! 3. For each distance threshold `d` in 0.1, 0.3, 0.5, 1.0 (metres), a point
//!    is **within** iff `|aligned_pred - gt|^2 < d^2` (strict, as TAPVid-3D).
//!    - `occlusion_accuracy`: fraction of all T*N points whose predicted
//!      occlusion equals the ground truth's.
//!    - `pts_within_{d}`: fraction of GT-visible points within `d`, whatever
//!      the predicted visibility.
//!    - `jaccard_{d}`: TP / (TP + FP + FN) with TP = GT-visible, predicted
//!      visible and within; FP = predicted visible and (GT-occluded or not
//!      within); FN = GT-visible and (predicted occluded or not within).
//!      Computed as TAPVid does: TP / (#GT-visible + FP).
//!    - `average_jaccard`, `average_pts_within_thresh`: means over the four `d`.
//!
//! The golden files (`golden/tiny*/metric_expected.json`) fix the alignment
//! convention (GT-visible points of all frames, with scale; fitting on all
//! points or without scale does not match). No value in them lies on a
//! threshold, so strict vs non-strict comparisons are not pinned by the
//! golden; the choices above follow TAPVid-3D (`<` on squared distances) and
//! the usual `visibility > threshold`.
//!
//! # Variants ([`Alignment`], [`DistanceThresholds`])
//! - [`Alignment::Sim3Ransac`]: RANSAC over 3-point samples (seeded, default
//!   1000 iterations, inlier distance 0.05), then a refit on the inliers.
//! - [`Alignment::MedianScale`]: the TAPVid-3D paper's scaling: predictions
//!   are multiplied by median(|gt|) / median(|pred|) over points visible in
//!   both GT and prediction (so it changes with the visibility threshold).
//! - [`DistanceThresholds::DepthAdaptive`]: the TAPVid-3D paper's thresholds
//!   `pixels * z_gt / sqrt(fx * fy)` for pixels 1, 2, 4, 8, 16; keys
//!   `pts_within_1` .. `pts_within_16`.
//!
//! # Degenerate inputs
//! Never panic; every fallback is reported in [`MetricReport::warnings`]:
//! - no usable point for the fit: identity alignment;
//! - fewer than 3 usable points, or all predicted points coincide: translation only;
//! - collinear points: the fit is done but the rotation is not unique;
//! - a ratio whose denominator is zero (no GT-visible points, empty input,
//!   jaccard with nothing visible anywhere) is reported as 0.0;
//! - non-finite predicted positions never count as within; non-finite
//!   visibilities count as occluded.

use std::collections::BTreeMap;

mod align;

use align::median_scale;
pub use align::{fit_sim3, fit_sim3_ransac, svd3, Sim3};

/// Errors: only inconsistent input sizes (degenerate data gives warnings instead).
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum MetricsError {
    #[error("{name} has {got} values, expected {expected} (T={t}, N={n}{per})")]
    BadLength {
        name: &'static str,
        got: usize,
        expected: usize,
        t: usize,
        n: usize,
        per: &'static str,
    },
    #[error("invalid metric option: {0}")]
    BadOption(String),
}

/// Metric inputs, flat row-major arrays: tracks (T, N, 3), masks (T, N).
#[derive(Debug, Clone, Copy)]
pub struct TrackSet<'a> {
    pub num_frames: usize,
    pub num_points: usize,
    pub gt_tracks: &'a [f64],
    pub pred_tracks: &'a [f64],
    pub gt_visible: &'a [bool],
    /// Predicted visibility probabilities.
    pub pred_visibility: &'a [f64],
}

/// How predictions are brought onto the ground truth before measuring.
#[derive(Debug, Clone, PartialEq)]
pub enum Alignment {
    /// Closed-form Sim(3) (Umeyama) on GT-visible points: the official one.
    Sim3,
    /// RANSAC Sim(3): `iterations` random 3-point fits, inliers at distance
    /// `< inlier_threshold`, best count wins (first on ties), refit on its
    /// inliers when there are at least 3. Deterministic for a given `seed`.
    Sim3Ransac {
        iterations: usize,
        inlier_threshold: f64,
        seed: u64,
    },
    /// TAPVid-3D median scaling (no rotation or translation).
    MedianScale,
    /// Use predictions as they are.
    None,
}

impl Alignment {
    /// RANSAC with the defaults (1000 iterations, 0.05 inlier threshold, seed 0).
    pub fn ransac() -> Alignment {
        Alignment::Sim3Ransac {
            iterations: 1000,
            inlier_threshold: 0.05,
            seed: 0,
        }
    }
}

/// Distance thresholds of `pts_within_*` and `jaccard_*`.
#[derive(Debug, Clone, PartialEq)]
pub enum DistanceThresholds {
    /// Fixed metric thresholds (official: 0.1, 0.3, 0.5, 1.0 m); keys use
    /// Python's float formatting (`pts_within_0.1`, `pts_within_1.0`).
    Fixed(Vec<f64>),
    /// TAPVid-3D depth-adaptive thresholds `pixels * z_gt / sqrt(fx * fy)`;
    /// keys `pts_within_{pixels}` (`pts_within_1` .. `pts_within_16`).
    DepthAdaptive { fx: f64, fy: f64, pixels: Vec<f64> },
}

impl DistanceThresholds {
    /// The official fixed thresholds 0.1, 0.3, 0.5, 1.0.
    pub fn official() -> Self {
        DistanceThresholds::Fixed(vec![0.1, 0.3, 0.5, 1.0])
    }
    /// The TAPVid-3D paper's thresholds (1, 2, 4, 8, 16 pixels).
    pub fn tapvid3d(fx: f64, fy: f64) -> Self {
        DistanceThresholds::DepthAdaptive {
            fx,
            fy,
            pixels: vec![1.0, 2.0, 4.0, 8.0, 16.0],
        }
    }
}

/// Options of [`compute_metrics`].
#[derive(Debug, Clone, PartialEq)]
pub struct MetricOptions {
    pub alignment: Alignment,
    pub thresholds: DistanceThresholds,
    /// Visibility thresholds of the sweep (official 0.1 .. 0.9); a point is
    /// predicted visible iff `pred_visibility > th`. Key suffix: `_th` plus the
    /// decimal digits (0.1 -> `_th01`, 0.95 -> `_th095`).
    pub visibility_thresholds: Vec<f64>,
}

impl Default for MetricOptions {
    /// The official sweep.
    fn default() -> Self {
        MetricOptions {
            alignment: Alignment::Sim3,
            thresholds: DistanceThresholds::official(),
            visibility_thresholds: (1..=9).map(|i| i as f64 / 10.0).collect(),
        }
    }
}

impl MetricOptions {
    /// The TAPVid-3D paper's protocol: median scaling, depth-adaptive thresholds.
    pub fn tapvid3d_paper(fx: f64, fy: f64) -> Self {
        MetricOptions {
            alignment: Alignment::MedianScale,
            thresholds: DistanceThresholds::tapvid3d(fx, fy),
            ..Default::default()
        }
    }
}

/// Result of [`compute_metrics`].
#[derive(Debug, Clone, PartialEq)]
pub struct MetricReport {
    /// Official key names -> values (serialize with serde_json, or [`metrics_to_json`]).
    pub metrics: BTreeMap<String, f64>,
    /// What was degenerate and which fallback was used; empty for normal inputs.
    pub warnings: Vec<String>,
    /// The alignment used for each visibility threshold (the same transform
    /// for all but [`Alignment::MedianScale`]).
    pub alignments: Vec<Sim3>,
}

/// Render metrics as a pretty JSON object (keys sorted, floats in shortest round-trip
/// form like Python's `json.dump`; non-finite values as `null`).
pub fn metrics_to_json(m: &BTreeMap<String, f64>) -> String {
    let obj: serde_json::Map<String, serde_json::Value> = m
        .iter()
        .map(|(k, &v)| {
            let v = serde_json::Number::from_f64(v).map_or(serde_json::Value::Null, serde_json::Value::Number);
            (k.clone(), v)
        })
        .collect();
    serde_json::to_string_pretty(&obj).expect("a map of numbers serializes")
}

/// Python `str(float)`-like formatting for key names: 0.1 -> "0.1", 1.0 -> "1.0".
fn py_float(x: f64) -> String {
    format!("{x:?}")
}

/// Visibility-threshold key suffix: 0.1 -> "_th01", 0.95 -> "_th095".
fn th_suffix(th: f64) -> String {
    let s = format!("{th:?}");
    let digits: String = s.chars().filter(|c| c.is_ascii_digit()).collect();
    format!("_th{digits}")
}

/// Compute the metric sweep. Errors only for inconsistent input lengths or
/// unusable options; degenerate data gives defined values plus warnings.
pub fn compute_metrics(input: &TrackSet<'_>, opts: &MetricOptions) -> Result<MetricReport, MetricsError> {
    let (t, n) = (input.num_frames, input.num_points);
    let tn = t
        .checked_mul(n)
        .ok_or_else(|| MetricsError::BadOption("T*N overflows".into()))?;
    let check = |name, got: usize, expected, per| {
        if got == expected {
            Ok(())
        } else {
            Err(MetricsError::BadLength {
                name,
                got,
                expected,
                t,
                n,
                per,
            })
        }
    };
    check("gt_tracks", input.gt_tracks.len(), tn * 3, ", 3 per point")?;
    check("pred_tracks", input.pred_tracks.len(), tn * 3, ", 3 per point")?;
    check("gt_visible", input.gt_visible.len(), tn, "")?;
    check("pred_visibility", input.pred_visibility.len(), tn, "")?;
    validate_options(opts)?;

    let mut warnings = Vec::new();
    let pt = |a: &[f64], i: usize| [a[3 * i], a[3 * i + 1], a[3 * i + 2]];
    let finite3 = |p: [f64; 3]| p.iter().all(|x| x.is_finite());

    let nonfinite_pred = (0..tn).filter(|&i| !finite3(pt(input.pred_tracks, i))).count();
    if nonfinite_pred > 0 {
        warnings.push(format!(
            "{nonfinite_pred} predicted positions are NaN or infinite: left out of the alignment and never within a threshold"
        ));
    }
    let nonfinite_gt = (0..tn)
        .filter(|&i| input.gt_visible[i] && !finite3(pt(input.gt_tracks, i)))
        .count();
    if nonfinite_gt > 0 {
        warnings.push(format!(
            "{nonfinite_gt} GT-visible ground-truth positions are NaN or infinite: left out of the alignment and never within a threshold"
        ));
    }
    let nonfinite_vis = input.pred_visibility.iter().filter(|v| !v.is_finite()).count();
    if nonfinite_vis > 0 {
        warnings.push(format!(
            "{nonfinite_vis} predicted visibilities are NaN or infinite: NaN counts as occluded"
        ));
    }
    let num_gt_visible = input.gt_visible.iter().filter(|&&v| v).count();
    if tn == 0 {
        warnings.push("no points (T*N = 0): every metric is reported as 0".into());
    } else if num_gt_visible == 0 {
        warnings.push("no point is visible in the ground truth: pts_within and jaccard are reported as 0".into());
    }

    // Fit set for global alignments: GT-visible points with finite gt and prediction.
    let fit_idx: Vec<usize> = (0..tn)
        .filter(|&i| input.gt_visible[i] && finite3(pt(input.pred_tracks, i)) && finite3(pt(input.gt_tracks, i)))
        .collect();
    let src: Vec<[f64; 3]> = fit_idx.iter().map(|&i| pt(input.pred_tracks, i)).collect();
    let dst: Vec<[f64; 3]> = fit_idx.iter().map(|&i| pt(input.gt_tracks, i)).collect();

    let global = match &opts.alignment {
        Alignment::Sim3 => Some(fit_sim3(&src, &dst, &mut warnings)),
        Alignment::Sim3Ransac {
            iterations,
            inlier_threshold,
            seed,
        } => Some(fit_sim3_ransac(
            &src,
            &dst,
            *iterations,
            *inlier_threshold,
            *seed,
            &mut warnings,
        )),
        Alignment::None => Some(Sim3::IDENTITY),
        Alignment::MedianScale => None,
    };

    // Per-point distance thresholds (squared), per distance threshold.
    let (labels, thr_sq): (Vec<String>, Vec<Vec<f64>>) = match &opts.thresholds {
        DistanceThresholds::Fixed(ds) => (
            ds.iter().map(|&d| py_float(d)).collect(),
            ds.iter().map(|&d| vec![d * d; tn]).collect(),
        ),
        DistanceThresholds::DepthAdaptive { fx, fy, pixels } => {
            let f = (fx * fy).sqrt();
            (
                pixels.iter().map(|&p| format!("{p}")).collect(),
                pixels
                    .iter()
                    .map(|&p| {
                        (0..tn)
                            .map(|i| {
                                let z = input.gt_tracks[3 * i + 2];
                                let d = p * z / f;
                                d * d
                            })
                            .collect()
                    })
                    .collect(),
            )
        }
    };

    let ratio = |num: f64, den: f64| if den > 0.0 { num / den } else { 0.0 };
    let mut metrics = BTreeMap::new();
    let mut alignments = Vec::new();
    let mut sq_dist = vec![f64::INFINITY; tn];
    let mut jaccard_zero_den_warned = false;
    for &th in &opts.visibility_thresholds {
        let suffix = th_suffix(th);
        // NaN > th is false: NaN visibility counts as occluded.
        let pred_visible: Vec<bool> = input.pred_visibility.iter().map(|&p| p > th).collect();
        let sim = match global {
            Some(s) => s,
            None => median_scale(input, &pred_visible, &suffix, &mut warnings),
        };
        alignments.push(sim);
        for (i, d) in sq_dist.iter_mut().enumerate() {
            let p = pt(input.pred_tracks, i);
            let g = pt(input.gt_tracks, i);
            let a = sim.apply(p);
            let v = (0..3).map(|k| (a[k] - g[k]) * (a[k] - g[k])).sum::<f64>();
            // NaN distances become +inf: never within.
            *d = if v.is_nan() { f64::INFINITY } else { v };
        }

        let occ_correct = (0..tn).filter(|&i| pred_visible[i] == input.gt_visible[i]).count();
        metrics.insert(
            format!("occlusion_accuracy{suffix}"),
            ratio(occ_correct as f64, tn as f64),
        );

        let (mut sum_j, mut sum_p) = (0.0, 0.0);
        for (label, tsq) in labels.iter().zip(&thr_sq) {
            let (mut correct, mut tp, mut fp) = (0usize, 0usize, 0usize);
            for i in 0..tn {
                let within = sq_dist[i] < tsq[i];
                let vis = input.gt_visible[i];
                let is_correct = within && vis;
                correct += is_correct as usize;
                tp += (is_correct && pred_visible[i]) as usize;
                fp += (pred_visible[i] && (!vis || !within)) as usize;
            }
            let frac = ratio(correct as f64, num_gt_visible as f64);
            let den = (num_gt_visible + fp) as f64;
            if den == 0.0 && tn > 0 && !jaccard_zero_den_warned {
                warnings.push("jaccard has nothing visible in GT or prediction (0/0): reported as 0".into());
                jaccard_zero_den_warned = true;
            }
            let jac = ratio(tp as f64, den);
            metrics.insert(format!("pts_within_{label}{suffix}"), frac);
            metrics.insert(format!("jaccard_{label}{suffix}"), jac);
            sum_j += jac;
            sum_p += frac;
        }
        let k = labels.len() as f64;
        metrics.insert(format!("average_jaccard{suffix}"), sum_j / k);
        metrics.insert(format!("average_pts_within_thresh{suffix}"), sum_p / k);
    }
    Ok(MetricReport {
        metrics,
        warnings,
        alignments,
    })
}

fn validate_options(opts: &MetricOptions) -> Result<(), MetricsError> {
    let bad = |m: String| Err(MetricsError::BadOption(m));
    if opts.visibility_thresholds.is_empty() {
        return bad("no visibility thresholds".into());
    }
    if let Some(th) = opts.visibility_thresholds.iter().find(|t| !t.is_finite()) {
        return bad(format!("visibility threshold {th} is not finite"));
    }
    let ds = match &opts.thresholds {
        DistanceThresholds::Fixed(d) => d,
        DistanceThresholds::DepthAdaptive { fx, fy, pixels } => {
            if !(fx.is_finite() && fy.is_finite() && *fx > 0.0 && *fy > 0.0) {
                return bad(format!("focal lengths fx={fx}, fy={fy} must be positive"));
            }
            pixels
        }
    };
    if ds.is_empty() {
        return bad("no distance thresholds".into());
    }
    if let Some(d) = ds.iter().find(|d| !(d.is_finite() && **d > 0.0)) {
        return bad(format!("distance threshold {d} must be positive"));
    }
    if let Alignment::Sim3Ransac {
        iterations,
        inlier_threshold,
        ..
    } = &opts.alignment
    {
        if *iterations == 0 {
            return bad("RANSAC with 0 iterations".into());
        }
        if !(inlier_threshold.is_finite() && *inlier_threshold > 0.0) {
            return bad(format!("RANSAC inlier threshold {inlier_threshold} must be positive"));
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn key_formatting() {
        assert_eq!(th_suffix(0.1), "_th01");
        assert_eq!(th_suffix(0.9), "_th09");
        assert_eq!(th_suffix(0.95), "_th095");
        assert_eq!(py_float(1.0), "1.0");
        assert_eq!(py_float(0.3), "0.3");
        let mut m = BTreeMap::new();
        m.insert("a".to_string(), 0.1);
        m.insert("b".to_string(), f64::NAN);
        m.insert("c \"q\"".to_string(), 1e-7);
        assert_eq!(
            metrics_to_json(&m),
            "{\n  \"a\": 0.1,\n  \"b\": null,\n  \"c \\\"q\\\"\": 1e-7\n}"
        );
    }
}
