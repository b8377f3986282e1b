//! The TAPVid-3D metric sweep against the golden `metric_expected.json` files,
//! the variants, and degenerate inputs.

use std::collections::BTreeMap;
use std::path::PathBuf;

use tc3r_track::metrics::{compute_metrics, metrics_to_json, Alignment, DistanceThresholds, MetricOptions, TrackSet};

fn golden(rel: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("../../tests/golden")
        .join(rel)
}

struct Case {
    t: usize,
    n: usize,
    gt: Vec<f64>,
    pred: Vec<f64>,
    vis: Vec<bool>,
    pvis: Vec<f64>,
}

impl Case {
    fn load(case: &str) -> Case {
        let m = tc3r_io::read_npz(golden(&format!("{case}/metric_input.npz"))).unwrap();
        let shape = m["gt_tracks"].shape.clone();
        assert_eq!(shape.len(), 3);
        Case {
            t: shape[0],
            n: shape[1],
            gt: m["gt_tracks"].to_f64().unwrap(),
            pred: m["pred_tracks"].to_f64().unwrap(),
            vis: m["gt_visible"].to_bool().unwrap(),
            pvis: m["pred_visibility"].to_f64().unwrap(),
        }
    }
    fn set(&self) -> TrackSet<'_> {
        TrackSet {
            num_frames: self.t,
            num_points: self.n,
            gt_tracks: &self.gt,
            pred_tracks: &self.pred,
            gt_visible: &self.vis,
            pred_visibility: &self.pvis,
        }
    }
}

fn expected(case: &str) -> BTreeMap<String, f64> {
    let s = std::fs::read_to_string(golden(&format!("{case}/metric_expected.json"))).unwrap();
    serde_json::from_str(&s).unwrap()
}

#[test]
fn official_sweep_matches_golden() {
    for case in ["tiny", "tiny_long"] {
        let c = Case::load(case);
        let want = expected(case);
        let rep = compute_metrics(&c.set(), &MetricOptions::default()).unwrap();
        assert!(rep.warnings.is_empty(), "{case}: {:?}", rep.warnings);
        let got_keys: Vec<_> = rep.metrics.keys().collect();
        let want_keys: Vec<_> = want.keys().collect();
        assert_eq!(got_keys, want_keys, "{case}: key sets differ");
        let mut worst = 0.0f64;
        for (k, w) in &want {
            let g = rep.metrics[k];
            worst = worst.max((g - w).abs());
            assert!((g - w).abs() <= 1e-6, "{case}: {k}: got {g}, want {w}");
        }
        eprintln!(
            "{case}: 99 keys, max |diff| = {worst:e}, scale = {}",
            rep.alignments[0].scale
        );
        // JSON output parses back to the same map
        let back: BTreeMap<String, f64> = serde_json::from_str(&metrics_to_json(&rep.metrics)).unwrap();
        // (serde_json's default float parser may be 1 ulp off, so compare loosely)
        assert_eq!(back.len(), rep.metrics.len());
        for (k, v) in &back {
            assert!((v - rep.metrics[k]).abs() <= 1e-15, "{k}");
        }
        assert_eq!(
            serde_json::to_value(&rep.metrics).unwrap().as_object().unwrap().len(),
            99
        );
    }
}

#[test]
fn alignment_conventions_that_do_not_match() {
    // Without alignment the golden is not reproduced (shows the test has teeth).
    let c = Case::load("tiny");
    let want = expected("tiny");
    let opts = MetricOptions {
        alignment: Alignment::None,
        ..Default::default()
    };
    let rep = compute_metrics(&c.set(), &opts).unwrap();
    let worst = want.iter().map(|(k, w)| (rep.metrics[k] - w).abs()).fold(0.0, f64::max);
    assert!(worst > 0.1, "{worst}");
}

#[test]
fn ransac_variant() {
    for case in ["tiny", "tiny_long"] {
        let c = Case::load(case);
        let opts = MetricOptions {
            alignment: Alignment::ransac(),
            ..Default::default()
        };
        let a = compute_metrics(&c.set(), &opts).unwrap();
        let b = compute_metrics(&c.set(), &opts).unwrap();
        assert_eq!(a, b, "seeded RANSAC must be deterministic");
        assert_eq!(a.metrics.len(), 99);
        for (k, v) in &a.metrics {
            assert!((0.0..=1.0).contains(v), "{k} = {v}");
        }
        let s = a.alignments[0].scale;
        assert!(s.is_finite() && s > 0.0, "{s}");
    }
}

#[test]
fn tapvid3d_paper_variant() {
    let c = Case::load("tiny");
    let opts = MetricOptions::tapvid3d_paper(100.0, 110.0);
    let rep = compute_metrics(&c.set(), &opts).unwrap();
    // 9 thresholds x (occ + 5 pts + 5 jaccard + 2 averages)
    assert_eq!(rep.metrics.len(), 9 * 13);
    for key in ["pts_within_1_th05", "jaccard_16_th05", "average_jaccard_th09"] {
        assert!(rep.metrics.contains_key(key), "{key}");
    }
    // occlusion accuracy does not depend on the alignment
    let off = compute_metrics(&c.set(), &MetricOptions::default()).unwrap();
    assert_eq!(
        rep.metrics["occlusion_accuracy_th05"],
        off.metrics["occlusion_accuracy_th05"]
    );
    // median scale changes with the visibility threshold's visible set
    assert_eq!(rep.alignments.len(), 9);
    assert!(rep.alignments.iter().all(|a| a.scale.is_finite() && a.scale > 0.0));
    // monotone in the pixel threshold
    for th in 1..=9 {
        let p: Vec<f64> = [1, 2, 4, 8, 16]
            .iter()
            .map(|px| rep.metrics[&format!("pts_within_{px}_th0{th}")])
            .collect();
        assert!(p.windows(2).all(|w| w[0] <= w[1]), "{p:?}");
    }
    // depth-adaptive thresholds with a tiny focal length make everything "within"
    let opts = MetricOptions {
        alignment: Alignment::None,
        thresholds: DistanceThresholds::tapvid3d(1e-6, 1e-6),
        ..Default::default()
    };
    let rep = compute_metrics(&c.set(), &opts).unwrap();
    assert_eq!(rep.metrics["pts_within_1_th05"], 1.0);
}

fn all_finite(m: &BTreeMap<String, f64>) {
    for (k, v) in m {
        assert!(v.is_finite(), "{k} = {v}");
    }
}

#[test]
fn no_visible_points() {
    let c = Case::load("tiny");
    let vis = vec![false; c.vis.len()];
    let set = TrackSet {
        gt_visible: &vis,
        ..c.set()
    };
    let rep = compute_metrics(&set, &MetricOptions::default()).unwrap();
    all_finite(&rep.metrics);
    assert_eq!(rep.metrics["pts_within_0.5_th05"], 0.0);
    assert_eq!(rep.metrics["jaccard_0.5_th05"], 0.0);
    assert!(
        rep.warnings.iter().any(|w| w.contains("no point is visible")),
        "{:?}",
        rep.warnings
    );
    assert!(
        rep.warnings.iter().any(|w| w.contains("identity")),
        "{:?}",
        rep.warnings
    );
    // occlusion accuracy is still meaningful: fraction predicted occluded
    let occ = c.pvis.iter().filter(|&&p| p <= 0.5).count() as f64 / c.pvis.len() as f64;
    assert!((rep.metrics["occlusion_accuracy_th05"] - occ).abs() < 1e-12);
}

#[test]
fn fewer_than_three_points() {
    for k in [1usize, 2] {
        let gt: Vec<f64> = (0..3 * k).map(|i| i as f64 * 0.1).collect();
        let pred: Vec<f64> = gt.iter().map(|x| x + 0.5).collect();
        let vis = vec![true; k];
        let pv = vec![0.9; k];
        let set = TrackSet {
            num_frames: 1,
            num_points: k,
            gt_tracks: &gt,
            pred_tracks: &pred,
            gt_visible: &vis,
            pred_visibility: &pv,
        };
        let rep = compute_metrics(&set, &MetricOptions::default()).unwrap();
        all_finite(&rep.metrics);
        assert!(
            rep.warnings.iter().any(|w| w.contains("translation-only")),
            "{:?}",
            rep.warnings
        );
        // a pure offset is removed exactly by the translation fallback
        assert_eq!(rep.metrics["pts_within_0.1_th05"], 1.0);
        assert_eq!(rep.metrics["average_jaccard_th05"], 1.0);
        // RANSAC falls back the same way
        let opts = MetricOptions {
            alignment: Alignment::ransac(),
            ..Default::default()
        };
        let r = compute_metrics(&set, &opts).unwrap();
        assert_eq!(r.metrics["pts_within_0.1_th05"], 1.0);
    }
}

#[test]
fn nan_predictions() {
    let c = Case::load("tiny");
    let mut pred = c.pred.clone();
    for i in (0..pred.len()).step_by(7) {
        pred[i] = f64::NAN;
    }
    let mut pvis = c.pvis.clone();
    pvis[0] = f64::NAN;
    let set = TrackSet {
        pred_tracks: &pred,
        pred_visibility: &pvis,
        ..c.set()
    };
    let rep = compute_metrics(&set, &MetricOptions::default()).unwrap();
    all_finite(&rep.metrics);
    assert!(rep.warnings.iter().any(|w| w.contains("NaN")), "{:?}", rep.warnings);
    let base = compute_metrics(&c.set(), &MetricOptions::default()).unwrap();
    assert!(rep.metrics["pts_within_1.0_th05"] < base.metrics["pts_within_1.0_th05"]);
    // all predictions NaN
    let pred = vec![f64::NAN; c.pred.len()];
    let set = TrackSet {
        pred_tracks: &pred,
        ..c.set()
    };
    for opts in [
        MetricOptions::default(),
        MetricOptions {
            alignment: Alignment::ransac(),
            ..Default::default()
        },
        MetricOptions::tapvid3d_paper(50.0, 50.0),
    ] {
        let rep = compute_metrics(&set, &opts).unwrap();
        all_finite(&rep.metrics);
        assert_eq!(rep.metrics["average_pts_within_thresh_th05"], 0.0);
    }
}

#[test]
fn empty_and_coincident_and_bad_lengths() {
    let set = TrackSet {
        num_frames: 0,
        num_points: 0,
        gt_tracks: &[],
        pred_tracks: &[],
        gt_visible: &[],
        pred_visibility: &[],
    };
    let rep = compute_metrics(&set, &MetricOptions::default()).unwrap();
    all_finite(&rep.metrics);
    assert_eq!(rep.metrics.len(), 99);
    assert!(!rep.warnings.is_empty());

    // all predicted points identical: zero variance
    let gt: Vec<f64> = (0..12).map(|i| i as f64).collect();
    let pred = vec![1.0; 12];
    let vis = vec![true; 4];
    let pv = vec![1.0; 4];
    let set = TrackSet {
        num_frames: 2,
        num_points: 2,
        gt_tracks: &gt,
        pred_tracks: &pred,
        gt_visible: &vis,
        pred_visibility: &pv,
    };
    let rep = compute_metrics(&set, &MetricOptions::default()).unwrap();
    all_finite(&rep.metrics);
    assert!(
        rep.warnings.iter().any(|w| w.contains("zero variance")),
        "{:?}",
        rep.warnings
    );

    // inconsistent lengths: a typed error, not a panic
    let set = TrackSet {
        num_frames: 2,
        num_points: 3,
        ..set
    };
    let e = compute_metrics(&set, &MetricOptions::default())
        .unwrap_err()
        .to_string();
    assert!(e.contains("gt_tracks") && e.contains("18"), "{e}");
    // bad options
    let opts = MetricOptions {
        thresholds: DistanceThresholds::Fixed(vec![]),
        ..Default::default()
    };
    let c = Case::load("tiny");
    assert!(compute_metrics(&c.set(), &opts).is_err());
}

#[test]
fn collinear_points_warn_but_work() {
    // points on a line: rotation about the line is arbitrary, distances still fine
    let n = 10;
    let gt: Vec<f64> = (0..n).flat_map(|i| [i as f64 * 0.1, 0.0, 1.0]).collect();
    let pred: Vec<f64> = (0..n).flat_map(|i| [i as f64 * 0.2, 0.0, 2.0]).collect();
    let vis = vec![true; n];
    let pv = vec![0.99; n];
    let set = TrackSet {
        num_frames: 1,
        num_points: n,
        gt_tracks: &gt,
        pred_tracks: &pred,
        gt_visible: &vis,
        pred_visibility: &pv,
    };
    let rep = compute_metrics(&set, &MetricOptions::default()).unwrap();
    all_finite(&rep.metrics);
    assert!(
        rep.warnings.iter().any(|w| w.contains("collinear")),
        "{:?}",
        rep.warnings
    );
    assert_eq!(rep.metrics["pts_within_0.1_th05"], 1.0);
}

/// Issue 19: `max(1e-12)` turned a NaN norm into 1e-6, so NaN predictions entered the
/// median. They are skipped now, as numpy's `nanmedian` skips them.
#[test]
fn median_scale_skips_nan_norms() {
    // two frames, one point each: gt at distance 2, prediction at distance 1 (scale 2)
    let gt = vec![2.0, 0.0, 0.0, 0.0, 2.0, 0.0];
    let pred = vec![1.0, 0.0, 0.0, 0.0, 1.0, 0.0];
    let vis = vec![true, true];
    let pvis = vec![1.0, 1.0];
    let opts = MetricOptions {
        visibility_thresholds: vec![0.5],
        ..MetricOptions::tapvid3d_paper(100.0, 100.0)
    };
    let set = TrackSet {
        num_frames: 2,
        num_points: 1,
        gt_tracks: &gt,
        pred_tracks: &pred,
        gt_visible: &vis,
        pred_visibility: &pvis,
    };
    let clean = compute_metrics(&set, &opts).unwrap();
    assert_eq!(clean.alignments[0].scale, 2.0);
    // add a third point-frame with a NaN prediction: the median of the finite norms stays
    let gt3 = [gt.clone(), vec![0.0, 0.0, 2.0]].concat();
    let pred3 = [pred.clone(), vec![f64::NAN, 0.0, 0.0]].concat();
    let (vis3, pvis3) = (vec![true; 3], vec![1.0; 3]);
    let set3 = TrackSet {
        num_frames: 3,
        num_points: 1,
        gt_tracks: &gt3,
        pred_tracks: &pred3,
        gt_visible: &vis3,
        pred_visibility: &pvis3,
    };
    let rep = compute_metrics(&set3, &opts).unwrap();
    // (one NaN of three cannot tell: [1, 1, 1e-6] has median 1 too)
    assert_eq!(rep.alignments[0].scale, 2.0, "{:?}", rep.alignments[0]);
    let gt5 = [gt.clone(), vec![0.0, 0.0, 2.0, 2.0, 0.0, 0.0, 0.0, 2.0, 0.0]].concat();
    let pred5 = [pred, vec![f64::NAN, 0.0, 0.0, 0.0, f64::NAN, 0.0, 0.0, 0.0, f64::NAN]].concat();
    let (vis5, pvis5) = (vec![true; 5], vec![1.0; 5]);
    let set5 = TrackSet {
        num_frames: 5,
        num_points: 1,
        gt_tracks: &gt5,
        pred_tracks: &pred5,
        gt_visible: &vis5,
        pred_visibility: &pvis5,
    };
    let rep = compute_metrics(&set5, &opts).unwrap();
    // pred norms [1, 1, NaN, NaN, NaN]: median 1 (with NaN as 1e-6 it was 1e-6 -> scale 2e6)
    assert_eq!(rep.alignments[0].scale, 2.0, "{:?}", rep.alignments[0]);
}

/// With no point visible in both GT and prediction the median scale is undefined: no
/// point is within (pts_within = 0, as in the reference), and a warning says so.
#[test]
fn median_scale_without_common_points_gives_zero_within() {
    let gt = vec![1.0, 0.0, 1.0, 1.0, 0.0, 1.0];
    let pred = gt.clone(); // perfect predictions ...
    let vis = vec![true, true];
    let pvis = vec![0.0, 0.0]; // ... but predicted occluded everywhere
    let set = TrackSet {
        num_frames: 2,
        num_points: 1,
        gt_tracks: &gt,
        pred_tracks: &pred,
        gt_visible: &vis,
        pred_visibility: &pvis,
    };
    let opts = MetricOptions {
        visibility_thresholds: vec![0.5],
        ..MetricOptions::tapvid3d_paper(100.0, 100.0)
    };
    let rep = compute_metrics(&set, &opts).unwrap();
    assert!(rep.alignments[0].scale.is_nan());
    for px in [1, 2, 4, 8, 16] {
        assert_eq!(rep.metrics[&format!("pts_within_{px}_th05")], 0.0);
        assert_eq!(rep.metrics[&format!("jaccard_{px}_th05")], 0.0);
    }
    assert!(
        rep.warnings.iter().any(|w| w.contains("no point visible in both")),
        "{:?}",
        rep.warnings
    );
}
