//! The binary as a user runs it: golden reproduction through `track`, `metrics` and
//! `null-context`, and clean failures (non-zero exit, a message, no panic) on bad files.

use crate::common;
use common::{golden, run, s};

use std::path::{Path, PathBuf};

use tc3r_io::npy::ArrayData;
use tc3r_weights::{write_safetensors, RawTensor, TensorFile};

fn track_args<'a>(case: &'a Path, base: &'a Path, ckpt: &'a Path, input: &'a Path, out: &'a Path) -> Vec<String> {
    [
        "track",
        "--base",
        s(base),
        "--checkpoint",
        s(ckpt),
        "--null-context",
        s(&case.join("null_context.safetensors")),
        "--config",
        s(&case.join("config.json")),
        "--input",
        s(input),
        "--output",
        s(out),
    ]
    .iter()
    .map(|x| x.to_string())
    .collect()
}

/// [`track_args`] with the golden case's own model files and its input `input`.
fn case_track_args(case: &Path, input: &str, out: &Path) -> Vec<String> {
    track_args(
        case,
        &case.join("base_dit.safetensors"),
        &case.join("trackcraft3r.safetensors"),
        &case.join(input),
        out,
    )
}

fn expected(case: &str, name: &str) -> Vec<f32> {
    TensorFile::open(golden(case).join("expected.safetensors"))
        .unwrap()
        .tensor(name)
        .unwrap()
        .to_f32_vec()
        .unwrap()
}

fn output_array(path: &Path, name: &str) -> Vec<f32> {
    let a = tc3r_io::npz::read_npz(path).unwrap();
    a[name].to_f32().unwrap()
}

fn rel_err(got: &[f32], want: &[f32]) -> f32 {
    assert_eq!(got.len(), want.len());
    got.iter().zip(want).fold(0f32, |a, (x, y)| a.max((x - y).abs())) / want.iter().fold(0f32, |a, b| a.max(b.abs()))
}

/// `sum((a-b)^2) / sum(b^2)`: every element counts, the small ones included.
fn nmse(got: &[f32], want: &[f32]) -> f64 {
    assert_eq!(got.len(), want.len());
    let (n, d) = got.iter().zip(want).fold((0f64, 0f64), |(n, d), (&x, &y)| {
        let e = (x - y) as f64;
        (n + e * e, d + y as f64 * y as f64)
    });
    n / d.max(1e-300)
}

fn abs_err(got: &[f32], want: &[f32]) -> f32 {
    got.iter().zip(want).fold(0f32, |a, (x, y)| a.max((x - y).abs()))
}

#[test]
fn track_reproduces_golden_tiny() {
    let dir = tempfile::tempdir().unwrap();
    let case = golden("tiny");
    let out = dir.path().join("out.npz");
    let args = case_track_args(&case, "input.npz", &out);
    // A generous memory budget plans the VAE passes and must not change the result.
    let mut args = args;
    args.extend(["--max-memory".to_string(), "1G".to_string()]);
    let r = run(&args.iter().map(String::as_str).collect::<Vec<_>>());
    assert!(r.status.success(), "{}", String::from_utf8_lossy(&r.stderr));
    assert!(rel_err(&output_array(&out, "track_map"), &expected("tiny", "track_map")) <= 1e-5);
    assert!(abs_err(&output_array(&out, "visibility"), &expected("tiny", "visibility")) <= 1e-5);
    for name in ["track_map", "visibility"] {
        let e = nmse(&output_array(&out, name), &expected("tiny", name));
        assert!(e <= 1e-10, "{name}: NMSE {e:e}");
    }
    let a = tc3r_io::npz::read_npz(&out).unwrap();
    for k in ["recon_map", "rgb", "fx_fy_cx_cy", "extrinsics_w2c", "frame_indices"] {
        assert!(a.contains_key(k), "output lacks {k}");
    }
    assert!(matches!(a["rgb"].data, ArrayData::U8(_)));
}

/// The released dtype: golden/tiny with every model tensor stored in bf16 (tests/golden/tiny_bf16).
#[test]
fn track_reproduces_golden_tiny_bf16() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("out.npz");
    let args = case_track_args(&golden("tiny_bf16"), "input.npz", &out);
    let r = run(&args.iter().map(String::as_str).collect::<Vec<_>>());
    assert!(r.status.success(), "{}", String::from_utf8_lossy(&r.stderr));
    let e = rel_err(&output_array(&out, "track_map"), &expected("tiny_bf16", "track_map"));
    let v = abs_err(&output_array(&out, "visibility"), &expected("tiny_bf16", "visibility"));
    assert!(e <= 1e-5 && v <= 1e-5, "track_map {e:e}, visibility {v:e}");
}

/// `--weights streamed` (blocks uploaded one ahead from host memory) writes the resident
/// run's tracks bit for bit; `inspect` shows both modes' planned peaks.
#[test]
fn streamed_weights_write_the_same_tracks() {
    let dir = tempfile::tempdir().unwrap();
    let case = golden("tiny_bf16");
    let mut outs = Vec::new();
    for mode in ["resident", "streamed"] {
        let out = dir.path().join(format!("{mode}.npz"));
        let mut args = case_track_args(&case, "input.npz", &out);
        args.extend(["--weights".to_string(), mode.to_string()]);
        let r = run(&args.iter().map(String::as_str).collect::<Vec<_>>());
        assert!(r.status.success(), "{mode}: {}", String::from_utf8_lossy(&r.stderr));
        outs.push(out);
    }
    for name in ["track_map", "visibility"] {
        let bits = |p: &Path| output_array(p, name).iter().map(|x| x.to_bits()).collect::<Vec<_>>();
        assert!(
            bits(&outs[0]) == bits(&outs[1]),
            "{name} differs between resident and streamed"
        );
    }
    let inspect = |extra: &[&str]| {
        let (base, ckpt, config) = (
            case.join("base_dit.safetensors"),
            case.join("trackcraft3r.safetensors"),
            case.join("config.json"),
        );
        let mut args = vec!["inspect", s(&base), s(&ckpt), "--config", s(&config)];
        args.extend_from_slice(extra);
        run(&args)
    };
    let r = inspect(&["--height", "64", "--width", "96"]);
    let text = String::from_utf8_lossy(&r.stdout);
    assert!(r.status.success(), "{}", String::from_utf8_lossy(&r.stderr));
    assert!(
        [
            "resident weights, f32",
            "streamed weights, f32",
            "resident weights, f16",
            "streamed weights, f16"
        ]
        .iter()
        .all(|m| text.contains(&format!("{m} activations: peak"))),
        "{text}"
    );
    assert!(
        text.contains("\"resize_mode\": \"stretch\""),
        "inspect prints the tracking settings: {text}"
    );
    // A budget nothing fits: inspect fails naming the smallest peak.
    let r = inspect(&["--max-memory", "1K"]);
    let err = String::from_utf8_lossy(&r.stderr);
    assert!(
        !r.status.success() && err.contains("smallest possible peak") && err.contains("streamed"),
        "{err}"
    );
}

#[test]
fn memory_budget_too_small_fails_without_output() {
    let dir = tempfile::tempdir().unwrap();
    let case = golden("tiny");
    let out = dir.path().join("out.npz");
    let mut args = case_track_args(&case, "input.npz", &out);
    args.extend(["--max-memory".to_string(), "2K".to_string()]);
    let r = run(&args.iter().map(String::as_str).collect::<Vec<_>>());
    let err = String::from_utf8_lossy(&r.stderr);
    assert!(!r.status.success());
    assert!(
        err.contains("over the budget") && err.contains("1 frame per pass"),
        "{err}"
    );
    assert!(!out.exists(), "no output may be written");
    let r = run(&["track", "--max-memory", "lots"]);
    assert!(!r.status.success());
    let err = String::from_utf8_lossy(&r.stderr);
    assert!(err.contains("--max-memory") && err.contains("unknown unit"), "{err}");
}

#[test]
fn track_writes_a_viewer_page() {
    let dir = tempfile::tempdir().unwrap();
    let case = golden("tiny");
    let page = dir.path().join("tracks.html");
    let mut args = case_track_args(&case, "input.npz", &dir.path().join("out.npz"));
    args.extend(["--viewer", s(&page), "--viewer-step", "2"].map(String::from));
    let r = run(&args.iter().map(String::as_str).collect::<Vec<_>>());
    assert!(r.status.success(), "{}", String::from_utf8_lossy(&r.stderr));
    let html = std::fs::read_to_string(&page).unwrap();
    // 5 frames of 64 x 96, every 2nd pixel: 32 x 48 points.
    for field in [
        "\"frames\":5",
        "\"step\":2",
        "\"n\":1536",
        "\"title\":\"trackcraft3r: input.npz\"",
    ] {
        assert!(html.contains(field), "no {field} in the page's metadata");
    }
    // A page that cannot be written fails before the model is loaded.
    let mut args = case_track_args(&case, "input.npz", &dir.path().join("out2.npz"));
    args.extend(["--viewer", s(&dir.path().join("no/such/dir/x.html"))].map(String::from));
    let r = run(&args.iter().map(String::as_str).collect::<Vec<_>>());
    assert!(!r.status.success());
    let err = String::from_utf8_lossy(&r.stderr);
    assert!(err.contains("--viewer") && err.contains("does not exist"), "{err}");
    assert!(!dir.path().join("out2.npz").exists());
}

#[test]
fn track_reproduces_golden_tiny_long_interleaved() {
    let dir = tempfile::tempdir().unwrap();
    let case = golden("tiny_long");
    let out = dir.path().join("out.npz");
    let mut args = case_track_args(&case, "input.npz", &out);
    args.extend(["--interleave-stride".to_string(), "2".to_string()]);
    let r = run(&args.iter().map(String::as_str).collect::<Vec<_>>());
    assert!(r.status.success(), "{}", String::from_utf8_lossy(&r.stderr));
    assert!(rel_err(&output_array(&out, "track_map"), &expected("tiny_long", "track_map")) <= 1e-3);
    assert!(abs_err(&output_array(&out, "visibility"), &expected("tiny_long", "visibility")) <= 1e-3);
}

#[test]
fn track_runs_from_the_official_user_npz_with_jpeg_frames() {
    let dir = tempfile::tempdir().unwrap();
    let case = golden("tiny");
    let out = dir.path().join("out.npz");
    let args = case_track_args(&case, "user_input.npz", &out);
    let r = run(&args.iter().map(String::as_str).collect::<Vec<_>>());
    assert!(r.status.success(), "{}", String::from_utf8_lossy(&r.stderr));
    // Our JPEG decoder differs from OpenCV's by a few levels, so the tracks differ a little.
    assert!(rel_err(&output_array(&out, "track_map"), &expected("tiny", "track_map")) <= 0.05);
}

fn metrics_case(case: &str) {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("m.json");
    let r = run(&[
        "metrics",
        "--input",
        s(&golden(case).join("metric_input.npz")),
        "--output",
        s(&out),
    ]);
    assert!(r.status.success(), "{}", String::from_utf8_lossy(&r.stderr));
    let got: std::collections::BTreeMap<String, f64> =
        serde_json::from_str(&std::fs::read_to_string(&out).unwrap()).unwrap();
    let want: std::collections::BTreeMap<String, f64> =
        serde_json::from_str(&std::fs::read_to_string(golden(case).join("metric_expected.json")).unwrap()).unwrap();
    assert_eq!(got.keys().collect::<Vec<_>>(), want.keys().collect::<Vec<_>>());
    for (k, v) in &want {
        assert!((got[k] - v).abs() <= 1e-6, "{k}: {} vs {v}", got[k]);
    }
}

#[test]
fn metrics_reproduce_golden() {
    metrics_case("tiny");
    metrics_case("tiny_long");
}

#[test]
fn null_context_reproduces_t5_golden() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("nc.safetensors");
    let r = run(&[
        "null-context",
        "--t5",
        s(&golden("t5/t5_tiny_bf16.pth")),
        "--output",
        s(&out),
        "--text-len",
        "8",
    ]);
    assert!(r.status.success(), "{}", String::from_utf8_lossy(&r.stderr));
    let got = TensorFile::open(&out)
        .unwrap()
        .tensor("null_context")
        .unwrap()
        .to_f32_vec()
        .unwrap();
    let want = TensorFile::open(golden("t5/t5_tiny_null_context.safetensors"))
        .unwrap()
        .tensor("null_context")
        .unwrap()
        .to_f32_vec()
        .unwrap();
    assert!(rel_err(&got, &want) <= 1e-5);
}

/// Run `track` on a modified checkpoint and return stderr, asserting a clean failure.
fn track_fails_with(ckpt: &Path) -> String {
    let dir = tempfile::tempdir().unwrap();
    let case = golden("tiny");
    let out = dir.path().join("out.npz");
    let args = track_args(
        &case,
        &case.join("base_dit.safetensors"),
        ckpt,
        &case.join("input.npz"),
        &out,
    );
    let r = run(&args.iter().map(String::as_str).collect::<Vec<_>>());
    assert!(!r.status.success());
    assert!(!out.exists(), "a failed run left an output behind");
    String::from_utf8_lossy(&r.stderr).into_owned()
}

fn rewrite_checkpoint(dir: &Path, edit: impl Fn(&mut Vec<RawTensor<'static>>)) -> PathBuf {
    let f = TensorFile::open(golden("tiny/trackcraft3r.safetensors")).unwrap();
    let names: Vec<String> = f.names().map(String::from).collect();
    let mut ts: Vec<RawTensor<'static>> = names.iter().map(|n| f.tensor(n).unwrap().into_owned()).collect();
    edit(&mut ts);
    let p = dir.join("ckpt.safetensors");
    write_safetensors(&p, &ts).unwrap();
    p
}

#[test]
fn missing_tensor_is_named() {
    let dir = tempfile::tempdir().unwrap();
    let p = rewrite_checkpoint(dir.path(), |ts| ts.retain(|t| t.key != "pipe.dit.head.modulation"));
    let err = track_fails_with(&p);
    assert!(err.contains("head.modulation") && err.contains("missing"), "{err}");
}

#[test]
fn wrong_shape_is_named_with_both_shapes() {
    let dir = tempfile::tempdir().unwrap();
    let p = rewrite_checkpoint(dir.path(), |ts| {
        let t = ts
            .iter_mut()
            .find(|t| t.key == "pipe.vae.model.encoder.conv1.bias")
            .unwrap();
        t.shape = vec![4];
        t.bytes = std::borrow::Cow::Owned(t.bytes[..16].to_vec());
    });
    let err = track_fails_with(&p);
    assert!(
        err.contains("encoder.conv1.bias") && err.contains("[8]") && err.contains("[4]"),
        "{err}"
    );
}

#[test]
fn truncated_checkpoint_fails_cleanly() {
    let dir = tempfile::tempdir().unwrap();
    let bytes = std::fs::read(golden("tiny/trackcraft3r.safetensors")).unwrap();
    let p = dir.path().join("truncated.safetensors");
    std::fs::write(&p, &bytes[..bytes.len() / 2]).unwrap();
    let err = track_fails_with(&p);
    assert!(err.contains("truncated") || err.contains("invalid"), "{err}");
}

#[test]
fn pickle_with_unknown_global_is_refused() {
    let dir = tempfile::tempdir().unwrap();
    // data.pkl: GLOBAL os.system, then REDUCE ("echo",): a classic pickle exploit.
    let pkl = b"\x80\x02cos\nsystem\nq\x00X\x04\x00\x00\x00echoq\x01\x85q\x02Rq\x03.";
    let zip = tc3r_weights::zip::write_stored_zip(&[("evil/data.pkl", pkl), ("evil/version", b"3\n")]);
    let p = dir.path().join("evil.pth");
    std::fs::write(&p, zip).unwrap();
    let r = run(&[
        "null-context",
        "--t5",
        s(&p),
        "--output",
        s(&dir.path().join("nc.safetensors")),
    ]);
    assert!(!r.status.success());
    let err = String::from_utf8_lossy(&r.stderr);
    assert!(err.contains("os.system"), "{err}");
    assert!(!dir.path().join("nc.safetensors").exists());
}
