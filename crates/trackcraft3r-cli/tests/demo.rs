//! `trackcraft3r demo`: the embedded trained model tracks the embedded clip, writes the NPZ,
//! a well-formed GIF and the viewer page, prints no driver complaint on a machine without
//! XDG_RUNTIME_DIR, and its output matches the training script's PyTorch forward
//! (`training/model.py`, float32, stored in `crates/trackcraft3r/assets/demo/expected.safetensors`).

use std::path::{Path, PathBuf};
use std::process::Command;
use std::sync::OnceLock;

use tc3r_weights::TensorFile;

struct DemoRun {
    _dir: tempfile::TempDir,
    out: PathBuf,
    stdout: String,
    stderr: String,
}

/// The demo runs once per test binary (lavapipe is slow); every test reads its outputs.
fn demo() -> &'static DemoRun {
    static RUN: OnceLock<DemoRun> = OnceLock::new();
    RUN.get_or_init(|| {
        let dir = tempfile::tempdir().unwrap();
        let out = dir.path().join("demo-out");
        // As on a fresh machine: no runtime dir (the binary makes its own).
        let o = Command::new(env!("CARGO_BIN_EXE_trackcraft3r"))
            .args(["demo", "--output", out.to_str().unwrap()])
            .env_remove("XDG_RUNTIME_DIR")
            .output()
            .expect("run trackcraft3r demo");
        let stderr = String::from_utf8_lossy(&o.stderr).to_string();
        assert!(o.status.success(), "demo failed: {stderr}");
        assert!(!stderr.contains("panicked"), "{stderr}");
        DemoRun {
            _dir: dir,
            out,
            stdout: String::from_utf8_lossy(&o.stdout).to_string(),
            stderr,
        }
    })
}

fn array(path: &Path, name: &str) -> (Vec<usize>, Vec<f32>) {
    let a = tc3r_io::npz::read_npz(path).unwrap();
    let x = &a[name];
    (x.shape.clone(), x.to_f32().unwrap())
}

fn expected(name: &str) -> Vec<f32> {
    let p = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../trackcraft3r/assets/demo/expected.safetensors");
    TensorFile::open(p).unwrap().tensor(name).unwrap().to_f32_vec().unwrap()
}

#[test]
fn demo_writes_tracks_preview_and_metrics() {
    let r = demo();
    let (shape, track) = array(&r.out.join("tracks.npz"), "track_map");
    assert_eq!(shape, vec![8, 64, 96, 3]);
    assert!(track.iter().all(|x| x.is_finite()));
    let (vshape, vis) = array(&r.out.join("tracks.npz"), "visibility");
    assert_eq!(vshape, vec![8, 64, 96]);
    assert!(vis.iter().all(|&v| (0.0..=1.0).contains(&v)));
    for row in ["TrackCraft3R (shipped)", "nothing moves", "copy recon_map[t, v, u]"] {
        assert!(r.stdout.contains(row), "no `{row}` row in:\n{}", r.stdout);
    }
    let gif = std::fs::read(r.out.join("preview.gif")).unwrap();
    assert_eq!(gif_frames(&gif), 8);
}

#[test]
fn demo_is_quiet_without_a_runtime_dir() {
    // lavapipe prints "error: XDG_RUNTIME_DIR is invalid or not set in the environment."
    // (twice) when the variable is missing.
    let r = demo();
    assert!(!r.stderr.contains("XDG_RUNTIME_DIR"), "{}", r.stderr);
}

#[test]
fn demo_writes_the_viewer_page() {
    let r = demo();
    let page = r.out.join("viewer.html");
    assert!(r.stdout.contains(page.to_str().unwrap()), "{}", r.stdout);
    let html = std::fs::read_to_string(&page).unwrap();
    assert!(html.starts_with("<!DOCTYPE html>"));
    // The whole 64 x 96 clip fits the default budget: every pixel, all 8 frames.
    for field in [
        "\"frames\":8",
        "\"height\":64",
        "\"width\":96",
        "\"step\":1",
        "\"n\":6144",
    ] {
        assert!(html.contains(field), "no {field} in the page's metadata");
    }
}

#[test]
fn demo_matches_the_pytorch_forward() {
    let r = demo();
    let (_, track) = array(&r.out.join("tracks.npz"), "track_map");
    let (_, vis) = array(&r.out.join("tracks.npz"), "visibility");
    let (want_t, want_v) = (expected("track_map"), expected("visibility"));
    assert_eq!(track.len(), want_t.len());
    assert_eq!(vis.len(), want_v.len());
    let max = want_t.iter().fold(0f32, |m, x| m.max(x.abs()));
    let err_t = track.iter().zip(&want_t).fold(0f32, |m, (a, b)| m.max((a - b).abs()));
    let err_v = vis.iter().zip(&want_v).fold(0f32, |m, (a, b)| m.max((a - b).abs()));
    assert!(err_t <= 1e-3 * max, "track_map differs by {err_t} (max {max})");
    assert!(err_v <= 1e-3, "visibility differs by {err_v}");
}

/// Walk the GIF's block structure and count its images; panics on a malformed file.
fn gif_frames(b: &[u8]) -> usize {
    assert_eq!(&b[..6], b"GIF89a");
    let flags = b[10];
    let mut i = 13;
    if flags & 0x80 != 0 {
        i += 3 << ((flags & 7) + 1);
    }
    let skip_sub_blocks = |mut i: usize| -> usize {
        loop {
            let n = b[i] as usize;
            i += 1;
            if n == 0 {
                return i;
            }
            i += n;
        }
    };
    let mut frames = 0;
    loop {
        match b[i] {
            0x21 => i = skip_sub_blocks(i + 2),
            0x2C => {
                let (w, h) = (
                    u16::from_le_bytes([b[i + 5], b[i + 6]]),
                    u16::from_le_bytes([b[i + 7], b[i + 8]]),
                );
                assert_eq!((w, h), (96 * 3, 64 * 3));
                assert_eq!(b[i + 9] & 0x80, 0, "no local colour table expected");
                i = skip_sub_blocks(i + 11);
                frames += 1;
            }
            0x3B => {
                assert_eq!(i + 1, b.len(), "bytes after the trailer");
                return frames;
            }
            x => panic!("unexpected GIF block {x:#x} at {i}"),
        }
    }
}
