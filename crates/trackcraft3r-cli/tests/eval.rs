//! `trackcraft3r eval` end to end on a synthetic WorldTrack-layout folder made from the golden
//! tiny clip: per-clip JSONs with the official keys, the summary table with the failed clips,
//! the GT camera transform, resume (a done clip is not re-run) and `--force`; `batch --score`
//! gives the same per-clip metrics and means.

use crate::common;
use common::{golden, run, s};

use std::collections::BTreeMap;
use std::path::Path;
use std::process::Output;

use tc3r_io::npy::{Array, ArrayData};
use trackcraft3r::internals::track::metrics::{compute_metrics, MetricOptions, TrackSet};

fn eval(data: &Path, out: &Path, extra: &[&str]) -> Output {
    with_model("eval", &["--data", s(data), "--output", s(out)], extra)
}

/// `trackcraft3r <cmd>` with the golden tiny model on the CPU device.
fn with_model(cmd: &str, io: &[&str], extra: &[&str]) -> Output {
    let case = golden("tiny");
    let files = [
        case.join("base_dit.safetensors"),
        case.join("trackcraft3r.safetensors"),
        case.join("null_context.safetensors"),
        case.join("config.json"),
    ];
    let mut args = vec![
        cmd,
        "--base",
        s(&files[0]),
        "--checkpoint",
        s(&files[1]),
        "--null-context",
        s(&files[2]),
        "--config",
        s(&files[3]),
        "--device",
        "cpu",
    ];
    args.extend_from_slice(io);
    args.extend_from_slice(extra);
    run(&args)
}

fn mat(v: &[f64], t: usize) -> [[f64; 4]; 4] {
    let mut m = [[0.0; 4]; 4];
    for (r, row) in m.iter_mut().enumerate() {
        for (c, x) in row.iter_mut().enumerate() {
            *x = v[t * 16 + r * 4 + c];
        }
    }
    m
}

fn apply(m: &[[f64; 4]; 4], p: [f64; 3]) -> [f64; 3] {
    let mut o = [0.0; 3];
    for (r, x) in o.iter_mut().enumerate() {
        *x = m[r][0] * p[0] + m[r][1] * p[1] + m[r][2] * p[2] + m[r][3];
    }
    o
}

fn inv_rigid(m: &[[f64; 4]; 4]) -> [[f64; 4]; 4] {
    let mut o = [[0.0; 4]; 4];
    for i in 0..3 {
        for j in 0..3 {
            o[i][j] = m[j][i];
        }
        o[i][3] = -(0..3).map(|k| m[k][i] * m[k][3]).sum::<f64>();
    }
    o[3][3] = 1.0;
    o
}

fn mul(a: &[[f64; 4]; 4], b: &[[f64; 4]; 4]) -> [[f64; 4]; 4] {
    let mut o = [[0.0; 4]; 4];
    for i in 0..4 {
        for j in 0..4 {
            o[i][j] = (0..4).map(|k| a[i][k] * b[k][j]).sum();
        }
    }
    o
}

/// Synthetic ground truth for a clip: frame-0 pixels on a `step`-pixel grid back-projected with
/// frame 0's depth, static in the world, expressed in every frame's camera. The frame-0 grid
/// pixel (u, v) of point i is returned too. Points 0 and 1 are occluded in frames 2.., point 2
/// in frame 0 (so it is no query).
struct Gt {
    xyz: Vec<f64>,
    vis: Vec<bool>,
    uv: Vec<(usize, usize)>,
    frames: usize,
}

fn synth_gt(a: &BTreeMap<String, Array>, step: usize) -> Gt {
    let depth = a["depth_map"].to_f64().unwrap();
    let (t, h, w) = (
        a["depth_map"].shape[0],
        a["depth_map"].shape[1],
        a["depth_map"].shape[2],
    );
    let k = a["fx_fy_cx_cy"].to_f64().unwrap();
    let e = a["extrinsics_w2c"].to_f64().unwrap();
    let c2w0 = inv_rigid(&mat(&e, 0));
    let mut world = Vec::new();
    let mut uv = Vec::new();
    for v in (0..h).step_by(step) {
        for u in (0..w).step_by(step) {
            let z = depth[v * w + u];
            let p = [(u as f64 - k[2]) / k[0] * z, (v as f64 - k[3]) / k[1] * z, z];
            world.push(apply(&c2w0, p));
            uv.push((u, v));
        }
    }
    let n = world.len();
    let mut xyz = Vec::with_capacity(t * n * 3);
    let mut vis = vec![true; t * n];
    for f in 0..t {
        let m = mat(&e, f);
        for p in &world {
            xyz.extend(apply(&m, *p));
        }
        if f >= 2 {
            vis[f * n] = false;
            vis[f * n + 1] = false;
        }
    }
    vis[2] = false;
    Gt {
        xyz,
        vis,
        uv,
        frames: t,
    }
}

fn f64_array(shape: Vec<usize>, v: Vec<f64>) -> Array {
    Array::new(shape, ArrayData::F64(v)).unwrap()
}

fn write_clip(path: &Path, base: &BTreeMap<String, Array>, extra: Vec<(&str, Array)>, drop: &[&str]) {
    let mut all: BTreeMap<String, Array> = base.clone();
    for k in drop {
        all.remove(*k);
    }
    for (k, v) in extra {
        all.insert(k.to_string(), v);
    }
    let refs: Vec<(&str, &Array)> = all.iter().map(|(k, v)| (k.as_str(), v)).collect();
    tc3r_io::npz::write_npz(path, &refs, tc3r_io::npz::NpzCompression::Stored).unwrap();
}

fn read_json(p: &Path) -> serde_json::Value {
    serde_json::from_str(&std::fs::read_to_string(p).unwrap_or_else(|e| panic!("{}: {e}", p.display()))).unwrap()
}

/// The metrics the protocol gives with the golden predictions of a clip (`expected` holds its
/// model-resolution outputs; a clip pixel (u, v) is the model pixel (u, v) * `scale`, rounded).
fn expected_metrics(
    gt: &Gt,
    input: &BTreeMap<String, Array>,
    expected: &str,
    scale: f64,
) -> (BTreeMap<String, f64>, usize) {
    let ex = tc3r_weights::TensorFile::open(golden(expected)).unwrap();
    let tm = ex.tensor("track_map").unwrap().to_f32_vec().unwrap();
    let vm = ex.tensor("visibility").unwrap().to_f32_vec().unwrap();
    let (h, w) = (64, 96);
    let n = gt.uv.len();
    let queries: Vec<usize> = (0..n).filter(|&i| gt.vis[i] && gt.xyz[3 * i + 2] > 0.0).collect();
    let e = input["extrinsics_w2c"].to_f64().unwrap();
    let (mut g, mut gv, mut p, mut pv) = (vec![], vec![], vec![], vec![]);
    for f in 0..gt.frames {
        let to0 = mul(&mat(&e, 0), &inv_rigid(&mat(&e, f)));
        for &i in &queries {
            let j = f * n + i;
            g.extend(apply(&to0, [gt.xyz[3 * j], gt.xyz[3 * j + 1], gt.xyz[3 * j + 2]]));
            gv.push(gt.vis[j]);
            let (u, v) = gt.uv[i];
            let (u, v) = ((u as f64 * scale).round() as usize, (v as f64 * scale).round() as usize);
            let px = (f * h + v) * w + u;
            p.extend(tm[3 * px..3 * px + 3].iter().map(|&x| x as f64));
            pv.push(vm[px] as f64);
        }
    }
    let set = TrackSet {
        num_frames: gt.frames,
        num_points: queries.len(),
        gt_tracks: &g,
        pred_tracks: &p,
        gt_visible: &gv,
        pred_visibility: &pv,
    };
    (
        compute_metrics(&set, &MetricOptions::default()).unwrap().metrics,
        queries.len(),
    )
}

#[test]
fn eval_scores_a_folder_resumes_and_reports_failures() {
    let dir = tempfile::tempdir().unwrap();
    let data = dir.path().join("data");
    let out = dir.path().join("out");
    std::fs::create_dir_all(&data).unwrap();

    // a_good: the golden rgb clip with synthetic GT (GT cameras = estimated cameras).
    let input = tc3r_io::npz::read_npz(golden("tiny/input.npz")).unwrap();
    let gt = synth_gt(&input, 8);
    let (t, n) = (gt.frames, gt.uv.len());
    let gt_arrays = || {
        vec![
            ("tracks_XYZ", f64_array(vec![t, n, 3], gt.xyz.clone())),
            (
                "visibility",
                Array::new(vec![t, n], ArrayData::Bool(gt.vis.clone())).unwrap(),
            ),
        ]
    };
    write_clip(&data.join("a_good.npz"), &input, gt_arrays(), &[]);

    // b_world: the same clip, GT cameras in another world frame (w2c_gt = w2c * G) and GT
    // points expressed through them: the frame-0 ground truth, hence the metrics, are the same.
    let e = input["extrinsics_w2c"].to_f64().unwrap();
    let (c, s_) = (0.6f64, 0.8f64);
    let g = [
        [c, 0.0, s_, 1.5],
        [0.0, 1.0, 0.0, -0.7],
        [-s_, 0.0, c, 2.0],
        [0.0, 0.0, 0.0, 1.0],
    ];
    let w2c_gt: Vec<f64> = (0..t)
        .flat_map(|f| mul(&mat(&e, f), &g).into_iter().flatten())
        .collect();
    let mut b = gt_arrays();
    b.push(("extrinsics_w2c_gt", f64_array(vec![t, 4, 4], w2c_gt)));
    write_clip(&data.join("b_world.npz"), &input, b, &[]);

    // c_jpeg_no_tracks: the official user NPZ without ground truth.
    let user = tc3r_io::npz::read_npz(golden("tiny/user_input.npz")).unwrap();
    write_clip(&data.join("c_jpeg_no_tracks.npz"), &user, vec![], &[]);

    // d_truncated: half a file.
    let bytes = std::fs::read(data.join("a_good.npz")).unwrap();
    std::fs::write(data.join("d_truncated.npz"), &bytes[..bytes.len() / 2]).unwrap();

    // e_nothing_visible: degenerate, no GT point visible in frame 0.
    let mut none = gt_arrays();
    none[1] = (
        "visibility",
        Array::new(vec![t, n], ArrayData::Bool(vec![false; t * n])).unwrap(),
    );
    write_clip(&data.join("e_nothing_visible.npz"), &input, none, &[]);

    // f_bad_shape: visibility with one point too few.
    let mut bad = gt_arrays();
    bad[1] = (
        "visibility",
        Array::new(vec![t, n - 1], ArrayData::Bool(vec![true; t * (n - 1)])).unwrap(),
    );
    write_clip(&data.join("f_bad_shape.npz"), &input, bad, &[]);

    // g_resized: the golden 80x120 clip, stretched to the model's 64x96; queries every 7 clip
    // pixels, i.e. at model pixels 0.8 * (u, v), rounded.
    let resized = tc3r_io::npz::read_npz(golden("tiny/resize_stretch_input.npz")).unwrap();
    let gr = synth_gt(&resized, 7);
    let (tr, nr) = (gr.frames, gr.uv.len());
    let g_arrays = vec![
        ("tracks_XYZ", f64_array(vec![tr, nr, 3], gr.xyz.clone())),
        (
            "visibility",
            Array::new(vec![tr, nr], ArrayData::Bool(gr.vis.clone())).unwrap(),
        ),
    ];
    write_clip(&data.join("g_resized.npz"), &resized, g_arrays, &[]);

    // h_two_points: only two GT points visible (a degenerate alignment): a result and a warning.
    let mut two = gt_arrays();
    let vis2: Vec<bool> = (0..t * n).map(|i| (3..5).contains(&(i % n))).collect();
    two[1] = ("visibility", Array::new(vec![t, n], ArrayData::Bool(vis2)).unwrap());
    write_clip(&data.join("h_two_points.npz"), &input, two, &[]);

    let r = eval(&data, &out, &[]);
    let err = String::from_utf8_lossy(&r.stderr).to_string();
    // Some clips failed: exit status 2 (partial success), as for `batch`.
    assert_eq!(r.status.code(), Some(2), "eval failed: {err}");
    assert!(err.contains("4 of 8 clips failed"), "{err}");
    let failures = std::fs::read_to_string(out.join("failures.jsonl")).unwrap();
    assert_eq!(failures.lines().count(), 4, "{failures}");
    assert!(failures.contains("\"clip\":\"d_truncated\""), "{failures}");

    // Per-clip JSONs of the scored clips, with the official keys and the protocol counts.
    let (want, nq) = expected_metrics(&gt, &input, "tiny/expected.safetensors", 1.0);
    assert_eq!(nq, n - 1);
    let (want_r, nq_r) = expected_metrics(&gr, &resized, "tiny/resize_stretch_expected.safetensors", 0.8);
    let ja = read_json(&out.join("a_good.json"));
    let jb = read_json(&out.join("b_world.json"));
    let jg = read_json(&out.join("g_resized.json"));
    for (j, want, nq, n) in [(&ja, &want, nq, n), (&jb, &want, nq, n), (&jg, &want_r, nq_r, nr)] {
        assert_eq!(j["frames"], t);
        assert_eq!(j["queries"], nq);
        assert_eq!(j["points"], n);
        assert!(j["time_s"].as_f64().unwrap() > 0.0);
        assert!(j["warnings"].is_array());
        let m = j["metrics"].as_object().unwrap();
        for k in [
            "average_jaccard_th05",
            "average_pts_within_thresh_th05",
            "occlusion_accuracy_th05",
            "pts_within_0.1_th05",
            "jaccard_1.0_th09",
        ] {
            assert!(m[k].is_f64(), "{k} missing: {m:?}");
        }
        assert_eq!(m.len(), want.len());
        // One prediction may land on the other side of a threshold (CPU vs golden rounding).
        let tol = 1.5 / (t * nq) as f64;
        for (k, v) in want {
            let got = m[k].as_f64().unwrap();
            assert!((got - v).abs() <= tol, "{}: {k}: eval {got}, expected {v}", j["clip"]);
        }
    }
    let jh = read_json(&out.join("h_two_points.json"));
    assert_eq!(jh["queries"], 2);
    assert!(jh["metrics"].as_object().unwrap().values().all(|v| v.is_f64()), "{jh}");
    let warns = jh["warnings"].as_array().unwrap();
    assert!(
        warns.iter().any(|w| w.as_str().unwrap().contains("alignment")),
        "{warns:?}"
    );
    assert!(err.contains("warning: h_two_points"), "{err}");
    for (k, v) in ja["metrics"].as_object().unwrap() {
        let other = jb["metrics"][k].as_f64().unwrap();
        assert!(
            (v.as_f64().unwrap() - other).abs() < 1e-9,
            "{k}: GT camera frame changed the metric"
        );
    }
    for bad in ["c_jpeg_no_tracks", "d_truncated", "e_nothing_visible", "f_bad_shape"] {
        assert!(!out.join(format!("{bad}.json")).exists(), "{bad} has a result");
        assert!(err.contains(&format!("{bad}: failed")), "{bad} not reported: {err}");
    }

    // The summary: both scored clips with numbers, the mean, the failures with their errors.
    let txt = std::fs::read_to_string(out.join("summary.txt")).unwrap();
    let header = txt.lines().nth(1).unwrap();
    for col in ["clip", "frames", "queries", "AJ", "APD3D", "OA"] {
        assert!(header.contains(col), "header {header:?}");
    }
    let line = |name: &str| {
        txt.lines()
            .find(|l| l.starts_with(name))
            .unwrap_or_else(|| panic!("{name}: {txt}"))
    };
    let aj = format!("{:.4}", want["average_jaccard_th05"]);
    let oa = format!("{:.4}", want["occlusion_accuracy_th05"]);
    assert!(line("g_resized").contains(&format!("{:.4}", want_r["occlusion_accuracy_th05"])));
    for good in ["a_good", "b_world"] {
        let l = line(good);
        assert!(l.contains(&aj) && l.contains(&oa) && !l.contains("FAILED"), "{l}");
    }
    let mean_oa: f64 = [&ja, &jb, &jg, &jh]
        .iter()
        .map(|j| j["metrics"]["occlusion_accuracy_th05"].as_f64().unwrap())
        .sum::<f64>()
        / 4.0;
    assert!(line("mean (4 clips)").contains(&format!("{mean_oa:.4}")), "{txt}");
    assert!(line("c_jpeg_no_tracks").contains("FAILED") && line("c_jpeg_no_tracks").contains("tracks_XYZ"));
    assert!(line("d_truncated").contains("FAILED"));
    assert!(line("e_nothing_visible").contains("no visible query points"));
    assert!(line("f_bad_shape").contains("visibility has shape"));
    let sj = read_json(&out.join("summary.json"));
    assert_eq!(sj["num_scored"], 4);
    assert_eq!(sj["num_failed"], 4);
    let mean = sj["mean"].as_object().unwrap();
    assert_eq!(mean.len(), want.len());
    for k in ["average_jaccard_th05", "occlusion_accuracy_th05", "pts_within_0.5_th03"] {
        let m: f64 = [&ja, &jb, &jg, &jh]
            .iter()
            .map(|j| j["metrics"][k].as_f64().unwrap())
            .sum::<f64>()
            / 4.0;
        assert!((mean[k].as_f64().unwrap() - m).abs() < 1e-12, "{k}");
    }

    // `batch --score` scores with the same machinery: the same metrics per clip, their mean
    // in summary.json; the clip without ground truth is tracked, not scored.
    let bout = dir.path().join("batch");
    let r = with_model(
        "batch",
        &["--input", s(&data), "--output", s(&bout)],
        &["--score", "--quiet"],
    );
    let berr = String::from_utf8_lossy(&r.stderr).to_string();
    assert_eq!(r.status.code(), Some(2), "batch --score: {berr}");
    let bfail = std::fs::read_to_string(bout.join("failures.jsonl")).unwrap();
    assert_eq!(bfail.lines().count(), 3, "{bfail}");
    for bad in ["d_truncated", "e_nothing_visible", "f_bad_shape"] {
        assert!(bfail.contains(&format!("\"clip\":\"{bad}\"")), "{bad}: {bfail}");
    }
    let c = read_json(&bout.join("c_jpeg_no_tracks/done.json"));
    assert_eq!(c["metrics"].as_object().unwrap().len(), 0, "{c}");
    assert!(c["warnings"].to_string().contains("not scored"), "{c}");
    for (name, j) in [
        ("a_good", &ja),
        ("b_world", &jb),
        ("g_resized", &jg),
        ("h_two_points", &jh),
    ] {
        let d = read_json(&bout.join(name).join("done.json"));
        assert_eq!(d["status"], "done", "{d}");
        assert_eq!(d["metrics"], j["metrics"], "{name}: batch --score differs from eval");
    }
    let bs = read_json(&bout.join("summary.json"));
    let bmean = bs["mean_metrics"].as_object().unwrap();
    assert_eq!(bmean.len(), want.len());
    for (k, v) in mean {
        assert!((bmean[k].as_f64().unwrap() - v.as_f64().unwrap()).abs() < 1e-12, "{k}");
    }

    // Rerun: the done clips are skipped (their JSONs untouched), failures are reported again.
    let mtime = |p: &Path| std::fs::metadata(p).unwrap().modified().unwrap();
    let before = mtime(&out.join("a_good.json"));
    let r = eval(&data, &out, &[]);
    let err = String::from_utf8_lossy(&r.stderr).to_string();
    assert_eq!(r.status.code(), Some(2), "{err}");
    assert!(err.contains("a_good: skipping (done"), "{err}");
    assert!(err.contains("b_world: skipping (done"), "{err}");
    assert!(err.contains("d_truncated: failed"), "{err}");
    assert_eq!(mtime(&out.join("a_good.json")), before);
    assert_eq!(std::fs::read_to_string(out.join("summary.txt")).unwrap(), txt);

    // --force re-runs the done clips (only a_good is left, to keep the test short).
    for f in [
        "b_world",
        "c_jpeg_no_tracks",
        "d_truncated",
        "e_nothing_visible",
        "f_bad_shape",
        "g_resized",
        "h_two_points",
    ] {
        std::fs::remove_file(data.join(format!("{f}.npz"))).unwrap();
    }
    let r = eval(&data, &out, &["--force"]);
    let err = String::from_utf8_lossy(&r.stderr).to_string();
    assert!(r.status.success(), "{err}");
    assert!(!err.contains("skipping"), "{err}");
    let again = read_json(&out.join("a_good.json"));
    assert_ne!(again["time_s"], ja["time_s"], "a_good.json was not rewritten");
    assert_eq!(again["metrics"], ja["metrics"]);
    assert_eq!(read_json(&out.join("summary.json"))["num_scored"], 1);
}

#[test]
fn eval_fails_when_no_clip_can_be_scored() {
    let dir = tempfile::tempdir().unwrap();
    let data = dir.path().join("data");
    std::fs::create_dir_all(&data).unwrap();
    std::fs::write(data.join("junk.npz"), b"not a zip").unwrap();
    let user = tc3r_io::npz::read_npz(golden("tiny/user_input.npz")).unwrap();
    write_clip(&data.join("no_gt.npz"), &user, vec![], &[]);
    let out = dir.path().join("out");
    let r = eval(&data, &out, &[]);
    let err = String::from_utf8_lossy(&r.stderr);
    assert!(!r.status.success(), "{err}");
    assert!(err.contains("could be scored"), "{err}");
    let txt = std::fs::read_to_string(out.join("summary.txt")).unwrap();
    assert!(
        txt.contains("junk") && txt.contains("no_gt") && txt.contains("FAILED"),
        "{txt}"
    );

    // An empty folder is an error too.
    let empty = dir.path().join("empty");
    std::fs::create_dir_all(&empty).unwrap();
    let r = eval(&empty, &out, &[]);
    assert!(!r.status.success());
    assert!(String::from_utf8_lossy(&r.stderr).contains("no .npz clips"));
}

#[test]
fn eval_variant_tapvid3d_scores_with_the_paper_protocol() {
    let dir = tempfile::tempdir().unwrap();
    let data = dir.path().join("data");
    std::fs::create_dir_all(&data).unwrap();
    let input = tc3r_io::npz::read_npz(golden("tiny/input.npz")).unwrap();
    let gt = synth_gt(&input, 8);
    let (t, n) = (gt.frames, gt.uv.len());
    write_clip(
        &data.join("a_good.npz"),
        &input,
        vec![
            ("tracks_XYZ", f64_array(vec![t, n, 3], gt.xyz.clone())),
            (
                "visibility",
                Array::new(vec![t, n], ArrayData::Bool(gt.vis.clone())).unwrap(),
            ),
        ],
        &[],
    );
    let out = dir.path().join("out");
    let r = eval(&data, &out, &["--variant", "tapvid3d"]);
    assert!(r.status.success(), "{}", String::from_utf8_lossy(&r.stderr));
    let j = read_json(&out.join("a_good.json"));
    assert_eq!(j["protocol"]["variant"], "tapvid3d");
    assert_eq!(j["protocol"]["align"], "median");
    let m = &j["metrics"];
    for px in ["1", "2", "4", "8", "16"] {
        let v = m[format!("pts_within_{px}_th05")].as_f64().unwrap();
        assert!((0.0..=1.0).contains(&v), "{px}: {v}");
    }
    assert!(m.get("pts_within_0.1_th05").is_none(), "{m}");
    // thresholds grow with the pixel count
    let w = |px: &str| m[format!("pts_within_{px}_th05")].as_f64().unwrap();
    assert!(w("1") <= w("2") && w("2") <= w("4") && w("4") <= w("16"), "{m}");
}
