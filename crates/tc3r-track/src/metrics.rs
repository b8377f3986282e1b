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

/// A similarity transform `x -> scale * rotation * x + translation`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Sim3 {
    pub scale: f64,
    /// Row-major 3x3.
    pub rotation: [[f64; 3]; 3],
    pub translation: [f64; 3],
}

impl Sim3 {
    pub const IDENTITY: Sim3 = Sim3 {
        scale: 1.0,
        rotation: [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]],
        translation: [0.0; 3],
    };
    pub fn apply(&self, p: [f64; 3]) -> [f64; 3] {
        let r = &self.rotation;
        let mut o = [0.0; 3];
        for (i, oi) in o.iter_mut().enumerate() {
            *oi = self.scale * (r[i][0] * p[0] + r[i][1] * p[1] + r[i][2] * p[2]) + self.translation[i];
        }
        o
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

/// Render metrics as a JSON object (keys sorted, floats in shortest
/// round-trip form like Python's `json.dump`; non-finite values as `null`).
pub fn metrics_to_json(m: &BTreeMap<String, f64>) -> String {
    let mut s = String::from("{\n");
    for (i, (k, v)) in m.iter().enumerate() {
        let key: String = k
            .chars()
            .flat_map(|c| match c {
                '"' => vec!['\\', '"'],
                '\\' => vec!['\\', '\\'],
                c => vec![c],
            })
            .collect();
        let val = if v.is_finite() { format!("{v:?}") } else { "null".into() };
        s.push_str(&format!("  \"{key}\": {val}"));
        s.push_str(if i + 1 < m.len() { ",\n" } else { "\n" });
    }
    s.push('}');
    s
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

/// TAPVid-3D median scaling over points visible in both GT and prediction.
/// Norms are `sqrt(max(x² + y² + z², 1e-12))` with NaN kept NaN (`np.maximum`
/// propagates it) and then skipped, as numpy's `nanmedian` does, each array separately.
/// With no point visible in both (or no finite norm) the scale is undefined: NaN, as the
/// reference's median of nothing, so no prediction is within any threshold
/// (`pts_within` = 0, as in the reference); a warning says so.
fn median_scale(input: &TrackSet<'_>, pred_visible: &[bool], suffix: &str, warnings: &mut Vec<String>) -> Sim3 {
    let norm = |a: &[f64], i: usize| {
        let sq = a[3 * i] * a[3 * i] + a[3 * i + 1] * a[3 * i + 1] + a[3 * i + 2] * a[3 * i + 2];
        // f64::max would turn NaN into 1e-12: keep NaN so that it is skipped below.
        if sq.is_nan() {
            f64::NAN
        } else {
            sq.max(1e-12).sqrt()
        }
    };
    let mut g = Vec::new();
    let mut p = Vec::new();
    for (i, &pv) in pred_visible.iter().enumerate() {
        if input.gt_visible[i] && pv {
            let (gn, pn) = (norm(input.gt_tracks, i), norm(input.pred_tracks, i));
            // nanmedian: NaNs are skipped (each array separately, as numpy does)
            if !gn.is_nan() {
                g.push(gn);
            }
            if !pn.is_nan() {
                p.push(pn);
            }
        }
    }
    let scale = match (median(&mut g), median(&mut p)) {
        (Some(a), Some(b)) if b > 0.0 && (a / b).is_finite() => a / b,
        _ => {
            warnings.push(format!(
                "median scaling{suffix}: no point visible in both GT and prediction; the scale is undefined (NaN), so pts_within and jaccard are 0"
            ));
            f64::NAN
        }
    };
    Sim3 {
        scale,
        ..Sim3::IDENTITY
    }
}

/// numpy's median (mean of the two middle values for an even count).
fn median(v: &mut [f64]) -> Option<f64> {
    if v.is_empty() {
        return None;
    }
    v.sort_by(|a, b| a.total_cmp(b));
    let m = v.len() / 2;
    Some(if v.len() % 2 == 1 {
        v[m]
    } else {
        0.5 * (v[m - 1] + v[m])
    })
}

// ---------------------------------------------------------------- Sim(3)

type M3 = [[f64; 3]; 3];

fn det3(m: &M3) -> f64 {
    m[0][0] * (m[1][1] * m[2][2] - m[1][2] * m[2][1]) - m[0][1] * (m[1][0] * m[2][2] - m[1][2] * m[2][0])
        + m[0][2] * (m[1][0] * m[2][1] - m[1][1] * m[2][0])
}

fn cross(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
    [
        a[1] * b[2] - a[2] * b[1],
        a[2] * b[0] - a[0] * b[2],
        a[0] * b[1] - a[1] * b[0],
    ]
}

fn dot(a: [f64; 3], b: [f64; 3]) -> f64 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}

fn normalize(a: [f64; 3]) -> [f64; 3] {
    let l = dot(a, a).sqrt();
    [a[0] / l, a[1] / l, a[2] / l]
}

/// SVD of a 3x3 matrix by one-sided Jacobi (Hestenes): `a = u * diag(s) * v^T`,
/// singular values descending, `u` and `v` orthogonal (columns stored as
/// `u[row][col]`). Accurate to a few ulps of the largest singular value.
pub fn svd3(a: &M3) -> (M3, [f64; 3], M3) {
    let mut w = *a; // columns get orthogonalized
    let mut v: M3 = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]];
    for _sweep in 0..64 {
        let mut rotated = false;
        for (p, q) in [(0usize, 1usize), (0, 2), (1, 2)] {
            let (mut alpha, mut beta, mut gamma) = (0.0, 0.0, 0.0);
            for row in &w {
                alpha += row[p] * row[p];
                beta += row[q] * row[q];
                gamma += row[p] * row[q];
            }
            if gamma == 0.0 || gamma.abs() <= 1e-15 * (alpha * beta).sqrt() {
                continue;
            }
            rotated = true;
            let zeta = (beta - alpha) / (2.0 * gamma);
            let t = zeta.signum() / (zeta.abs() + (1.0 + zeta * zeta).sqrt());
            let c = 1.0 / (1.0 + t * t).sqrt();
            let s = c * t;
            for m in [&mut w, &mut v] {
                for row in m.iter_mut() {
                    let (x, y) = (row[p], row[q]);
                    row[p] = c * x - s * y;
                    row[q] = s * x + c * y;
                }
            }
        }
        if !rotated {
            break;
        }
    }
    let col = |m: &M3, j: usize| [m[0][j], m[1][j], m[2][j]];
    let mut sv: [f64; 3] = [0, 1, 2].map(|j| dot(col(&w, j), col(&w, j)).sqrt());
    // sort descending, permuting columns of w and v together
    let mut order = [0usize, 1, 2];
    order.sort_by(|&i, &j| sv[j].total_cmp(&sv[i]));
    let perm = |m: &M3| -> M3 {
        let mut o = [[0.0; 3]; 3];
        for (r, row) in o.iter_mut().enumerate() {
            for (k, &j) in order.iter().enumerate() {
                row[k] = m[r][j];
            }
        }
        o
    };
    let (w, v) = (perm(&w), perm(&v));
    sv = order.map(|j| sv[j]);
    // u columns: normalized w columns; complete rank-deficient ones orthonormally
    let tiny = sv[0] * 1e-13;
    let mut u_cols: [[f64; 3]; 3] = [[0.0; 3]; 3];
    let mut have = 0;
    for j in 0..3 {
        if sv[j] > tiny && sv[j] > 0.0 {
            u_cols[j] = normalize(col(&w, j));
            have = j + 1;
        } else {
            break;
        }
    }
    if have == 0 {
        u_cols[0] = [1.0, 0.0, 0.0];
        have = 1;
    }
    if have == 1 {
        // any unit vector orthogonal to u0
        let u0 = u_cols[0];
        let e = if u0[0].abs() < 0.6 {
            [1.0, 0.0, 0.0]
        } else if u0[1].abs() < 0.6 {
            [0.0, 1.0, 0.0]
        } else {
            [0.0, 0.0, 1.0]
        };
        u_cols[1] = normalize(cross(u0, e));
        have = 2;
    }
    if have == 2 {
        u_cols[2] = cross(u_cols[0], u_cols[1]);
    }
    let mut u = [[0.0; 3]; 3];
    for (j, c) in u_cols.iter().enumerate() {
        for r in 0..3 {
            u[r][j] = c[r];
        }
    }
    (u, sv, v)
}

/// Closed-form Sim(3) (Umeyama) mapping `src` onto `dst`, with fallbacks for
/// degenerate sets (see the module docs).
pub fn fit_sim3(src: &[[f64; 3]], dst: &[[f64; 3]], warnings: &mut Vec<String>) -> Sim3 {
    let n = src.len().min(dst.len());
    if n == 0 {
        warnings.push("alignment: no usable point (GT-visible with finite values); identity used".into());
        return Sim3::IDENTITY;
    }
    let mean = |p: &[[f64; 3]]| {
        let mut m = [0.0; 3];
        for q in &p[..n] {
            for k in 0..3 {
                m[k] += q[k];
            }
        }
        m.map(|x| x / n as f64)
    };
    let (ms, md) = (mean(src), mean(dst));
    let translation_only = |warnings: &mut Vec<String>, why: &str| {
        warnings.push(format!("alignment: {why}; translation-only alignment used"));
        Sim3 {
            translation: [md[0] - ms[0], md[1] - ms[1], md[2] - ms[2]],
            ..Sim3::IDENTITY
        }
    };
    if n < 3 {
        return translation_only(warnings, &format!("only {n} usable point(s) (< 3)"));
    }
    // H = sum (s - ms)(d - md)^T, var = sum |s - ms|^2
    let mut h = [[0.0; 3]; 3];
    let mut var = 0.0;
    for (s, d) in src[..n].iter().zip(&dst[..n]) {
        let a = [s[0] - ms[0], s[1] - ms[1], s[2] - ms[2]];
        let b = [d[0] - md[0], d[1] - md[1], d[2] - md[2]];
        for i in 0..3 {
            var += a[i] * a[i];
            for j in 0..3 {
                h[i][j] += a[i] * b[j];
            }
        }
    }
    if var <= 1e-24 * n as f64 {
        return translation_only(warnings, "all predicted points coincide (zero variance)");
    }
    let (u, sv, mut v) = svd3(&h);
    if sv[1] <= 1e-12 * sv[0] {
        warnings.push(
            "alignment: points are collinear (or the GT is a single point); the rotation about their line is arbitrary"
                .into(),
        );
    }
    // R = V U^T; reflection fix: flip V's last column, and the last singular value's sign
    let vut = |v: &M3| {
        let mut r = [[0.0; 3]; 3];
        for i in 0..3 {
            for j in 0..3 {
                r[i][j] = (0..3).map(|k| v[i][k] * u[j][k]).sum();
            }
        }
        r
    };
    let mut r = vut(&v);
    let mut d = 1.0;
    if det3(&r) < 0.0 {
        for row in v.iter_mut() {
            row[2] = -row[2];
        }
        r = vut(&v);
        d = -1.0;
    }
    let scale = (sv[0] + sv[1] + d * sv[2]) / (var + 1e-12);
    let rs = Sim3 {
        scale,
        rotation: r,
        translation: [0.0; 3],
    }
    .apply(ms);
    Sim3 {
        scale,
        rotation: r,
        translation: [md[0] - rs[0], md[1] - rs[1], md[2] - rs[2]],
    }
}

/// SplitMix64: a small, well-mixed, seedable generator.
struct SplitMix64(u64);

impl SplitMix64 {
    fn next(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9e37_79b9_7f4a_7c15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
        z ^ (z >> 31)
    }
    /// Uniform in 0..n (n > 0), by rejection.
    fn below(&mut self, n: usize) -> usize {
        let n = n as u64;
        let zone = u64::MAX - u64::MAX % n;
        loop {
            let x = self.next();
            if x < zone {
                return (x % n) as usize;
            }
        }
    }
}

/// RANSAC Sim(3): random 3-point closed-form fits, most inliers
/// (`distance < inlier_threshold`) wins, then a refit on its inliers (if >= 3).
pub fn fit_sim3_ransac(
    src: &[[f64; 3]],
    dst: &[[f64; 3]],
    iterations: usize,
    inlier_threshold: f64,
    seed: u64,
    warnings: &mut Vec<String>,
) -> Sim3 {
    let n = src.len().min(dst.len());
    if n < 3 {
        return fit_sim3(src, dst, warnings);
    }
    let mut rng = SplitMix64(seed);
    let thr_sq = inlier_threshold * inlier_threshold;
    let mut best: Option<(usize, Sim3, Vec<bool>)> = None;
    let mut scratch = Vec::new();
    for _ in 0..iterations {
        let i = rng.below(n);
        let mut j = rng.below(n - 1);
        if j >= i {
            j += 1;
        }
        let mut k = rng.below(n - 2);
        let (lo, hi) = if i < j { (i, j) } else { (j, i) };
        if k >= lo {
            k += 1;
        }
        if k >= hi {
            k += 1;
        }
        let s = [src[i], src[j], src[k]];
        let d = [dst[i], dst[j], dst[k]];
        scratch.clear();
        let m = fit_sim3(&s, &d, &mut scratch);
        if !scratch.is_empty() || !m.scale.is_finite() {
            continue; // degenerate sample
        }
        let mask: Vec<bool> = src[..n]
            .iter()
            .zip(&dst[..n])
            .map(|(p, q)| {
                let a = m.apply(*p);
                (0..3).map(|c| (a[c] - q[c]) * (a[c] - q[c])).sum::<f64>() < thr_sq
            })
            .collect();
        let count = mask.iter().filter(|&&b| b).count();
        let better = match &best {
            None => true,
            Some((c, _, _)) => count > *c,
        };
        if better {
            best = Some((count, m, mask));
        }
    }
    match best {
        None => {
            warnings.push("RANSAC: every sample was degenerate; closed-form fit on all points used".into());
            fit_sim3(src, dst, warnings)
        }
        Some((count, m, mask)) => {
            if count >= 3 {
                let (s, d): (Vec<_>, Vec<_>) = src[..n]
                    .iter()
                    .zip(&dst[..n])
                    .zip(&mask)
                    .filter(|(_, &b)| b)
                    .map(|((a, b), _)| (*a, *b))
                    .unzip();
                fit_sim3(&s, &d, warnings)
            } else {
                warnings.push(format!("RANSAC: best model has only {count} inlier(s); not refitted"));
                m
            }
        }
    }
}

#[cfg(test)]
#[allow(clippy::needless_range_loop)]
mod tests {
    use super::*;

    fn matmul(a: &M3, b: &M3) -> M3 {
        let mut o = [[0.0; 3]; 3];
        for i in 0..3 {
            for j in 0..3 {
                o[i][j] = (0..3).map(|k| a[i][k] * b[k][j]).sum();
            }
        }
        o
    }

    #[test]
    fn svd_reconstructs() {
        let cases: [M3; 4] = [
            [[1.0, 2.0, 3.0], [4.0, 5.0, 6.0], [7.0, 8.0, 10.0]],
            [[1.0, 2.0, 3.0], [2.0, 4.0, 6.0], [0.0, 0.0, 0.0]], // rank 1
            [[0.0; 3]; 3],
            [[3.0, 0.0, 0.0], [0.0, -2.0, 0.0], [0.0, 0.0, 1e-9]],
        ];
        for a in cases {
            let (u, s, v) = svd3(&a);
            let mut us = u;
            for row in us.iter_mut() {
                for j in 0..3 {
                    row[j] *= s[j];
                }
            }
            let mut vt = [[0.0; 3]; 3];
            for i in 0..3 {
                for j in 0..3 {
                    vt[i][j] = v[j][i];
                }
            }
            let r = matmul(&us, &vt);
            for i in 0..3 {
                for j in 0..3 {
                    assert!((r[i][j] - a[i][j]).abs() < 1e-12, "{a:?} -> {r:?}");
                }
            }
            assert!(s[0] >= s[1] && s[1] >= s[2] && s[2] >= 0.0);
            let utu = matmul(
                &{
                    let mut t = [[0.0; 3]; 3];
                    for i in 0..3 {
                        for j in 0..3 {
                            t[i][j] = u[j][i];
                        }
                    }
                    t
                },
                &u,
            );
            for i in 0..3 {
                for j in 0..3 {
                    let e = if i == j { 1.0 } else { 0.0 };
                    assert!((utu[i][j] - e).abs() < 1e-12);
                }
            }
        }
    }

    #[test]
    fn sim3_recovers_transform_and_handles_reflection() {
        let (c, s) = (0.6f64.cos(), 0.6f64.sin());
        let truth = Sim3 {
            scale: 2.5,
            rotation: [[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]],
            translation: [1.0, -2.0, 0.5],
        };
        let src: Vec<[f64; 3]> = (0..20)
            .map(|i| {
                let x = i as f64;
                [x.sin(), (1.7 * x).cos(), 0.3 * x - 2.0]
            })
            .collect();
        let dst: Vec<[f64; 3]> = src.iter().map(|p| truth.apply(*p)).collect();
        let mut w = Vec::new();
        let fit = fit_sim3(&src, &dst, &mut w);
        assert!(w.is_empty());
        assert!((fit.scale - 2.5).abs() < 1e-9);
        for (p, q) in src.iter().zip(&dst) {
            let a = fit.apply(*p);
            for k in 0..3 {
                assert!((a[k] - q[k]).abs() < 1e-9);
            }
        }
        // mirrored target: result must still be a rotation
        let mirrored: Vec<[f64; 3]> = dst.iter().map(|q| [q[0], q[1], -q[2]]).collect();
        let fit = fit_sim3(&src, &mirrored, &mut w);
        assert!((det3(&fit.rotation) - 1.0).abs() < 1e-9);
    }

    #[test]
    fn ransac_ignores_outliers_and_is_deterministic() {
        let truth = Sim3 {
            scale: 0.7,
            translation: [0.2, 0.0, -1.0],
            ..Sim3::IDENTITY
        };
        let mut src: Vec<[f64; 3]> = (0..50)
            .map(|i| {
                let x = i as f64;
                [(0.3 * x).sin(), (0.7 * x).cos(), 0.05 * x]
            })
            .collect();
        let mut dst: Vec<[f64; 3]> = src.iter().map(|p| truth.apply(*p)).collect();
        for i in 0..10 {
            dst[i * 5] = [10.0 + i as f64, -5.0, 3.0];
        }
        src.push([0.0; 3]);
        dst.push(truth.apply([0.0; 3]));
        let mut w = Vec::new();
        let a = fit_sim3_ransac(&src, &dst, 200, 0.05, 7, &mut w);
        let b = fit_sim3_ransac(&src, &dst, 200, 0.05, 7, &mut w);
        assert_eq!(a, b);
        assert!((a.scale - 0.7).abs() < 1e-9, "{a:?}");
        let plain = fit_sim3(&src, &dst, &mut w);
        assert!((plain.scale - 0.7).abs() > 1e-3);
    }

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
        assert_eq!(metrics_to_json(&m), "{\n  \"a\": 0.1,\n  \"b\": null\n}");
    }
}
