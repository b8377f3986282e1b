//! `trackcraft3r batch` end to end with the demo model (crates/trackcraft3r/assets/demo) on eight clips made from
//! the demo clip at run time (frame subsets and small perturbations) plus one corrupt file:
//! outputs identical to single-clip `track`, the corrupt clip recorded as failed with exit
//! status 2; a run killed (deterministically, by the test hook) while writing its fourth clip
//! leaves no partial output, and its rerun does the missing clips without redoing any;
//! a manifest with per-clip options and `--force`.

use crate::common;
use common::{run_env as run, stderr};

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::Output;

use tc3r_io::npy::{Array, ArrayData};

fn demo_file(name: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("../trackcraft3r/assets/demo")
        .join(name)
}

fn model_args() -> Vec<String> {
    let mut v = Vec::new();
    for (flag, f) in [
        ("--base", "base_dit.safetensors"),
        ("--checkpoint", "trackcraft3r.safetensors"),
        ("--null-context", "null_context.safetensors"),
        ("--config", "config.json"),
    ] {
        v.push(flag.to_string());
        v.push(demo_file(f).display().to_string());
    }
    v
}

fn batch(input: &Path, out: &Path, extra: &[&str], env: &[(&str, &str)]) -> Output {
    let mut a = vec!["batch".to_string()];
    a.extend(model_args());
    a.extend(["--input", input.to_str().unwrap(), "--output", out.to_str().unwrap()].map(String::from));
    a.extend(extra.iter().map(|s| s.to_string()));
    run(&a, env)
}

fn track(input: &Path, out: &Path, extra: &[&str]) {
    let mut a = vec!["track".to_string()];
    a.extend(model_args());
    a.extend(
        [
            "--input",
            input.to_str().unwrap(),
            "--output",
            out.to_str().unwrap(),
            "--quiet",
        ]
        .map(String::from),
    );
    a.extend(extra.iter().map(|s| s.to_string()));
    let o = run(&a, &[]);
    assert!(
        o.status.success(),
        "track failed: {}",
        String::from_utf8_lossy(&o.stderr)
    );
}

const GOOD: [&str; 7] = [
    "a_full",
    "b_first6",
    "c_even_frames",
    "d_brighter",
    "e_deeper",
    "f_first5",
    "g_noisy",
];
const CORRUPT: &str = "h_corrupt";

/// Seven clips from the demo clip and one corrupt NPZ in `dir`.
fn make_clips(dir: &Path) {
    std::fs::create_dir_all(dir).unwrap();
    let src = tc3r_io::npz::read_npz(demo_file("clip.npz")).unwrap();
    let (t, h, w) = (src["rgb"].shape[0], src["rgb"].shape[1], src["rgb"].shape[2]);
    let ArrayData::U8(rgb) = &src["rgb"].data else {
        panic!("rgb is not uint8")
    };
    let depth = src["depth_map"].to_f32().unwrap();
    let ext = src["extrinsics_w2c"].to_f64().unwrap();
    let k = src["fx_fy_cx_cy"].to_f64().unwrap();
    let hw = h * w;
    for name in GOOD {
        let frames: Vec<usize> = match name {
            "b_first6" => (0..6).collect(),
            "c_even_frames" => (0..t).step_by(2).collect(),
            "f_first5" => (0..5).collect(),
            _ => (0..t).collect(),
        };
        let mut r: Vec<u8> = frames
            .iter()
            .flat_map(|&f| rgb[f * hw * 3..(f + 1) * hw * 3].to_vec())
            .collect();
        let mut d: Vec<f32> = frames
            .iter()
            .flat_map(|&f| depth[f * hw..(f + 1) * hw].to_vec())
            .collect();
        let e: Vec<f64> = frames
            .iter()
            .flat_map(|&f| ext[f * 16..(f + 1) * 16].to_vec())
            .collect();
        match name {
            "d_brighter" => r.iter_mut().for_each(|x| *x = x.saturating_add(20)),
            "e_deeper" => d.iter_mut().for_each(|x| *x *= 1.1),
            "g_noisy" => {
                let mut s = 0x2545_f491u32;
                for x in r.iter_mut() {
                    s ^= s << 13;
                    s ^= s >> 17;
                    s ^= s << 5;
                    *x = x.saturating_add((s % 7) as u8).saturating_sub(3);
                }
            }
            _ => {}
        }
        let n = frames.len();
        let arrays = [
            ("rgb", Array::new(vec![n, h, w, 3], ArrayData::U8(r)).unwrap()),
            ("depth_map", Array::new(vec![n, h, w], ArrayData::F32(d)).unwrap()),
            ("fx_fy_cx_cy", Array::new(vec![4], ArrayData::F64(k.clone())).unwrap()),
            ("extrinsics_w2c", Array::new(vec![n, 4, 4], ArrayData::F64(e)).unwrap()),
        ];
        let refs: Vec<(&str, &Array)> = arrays.iter().map(|(k, a)| (*k, a)).collect();
        tc3r_io::npz::write_npz(
            dir.join(format!("{name}.npz")),
            &refs,
            tc3r_io::npz::NpzCompression::Stored,
        )
        .unwrap();
    }
    // A truncated copy of a good clip: a zip without its central directory.
    let good = std::fs::read(dir.join("a_full.npz")).unwrap();
    std::fs::write(dir.join(format!("{CORRUPT}.npz")), &good[..good.len() / 2]).unwrap();
}

fn json(p: &Path) -> serde_json::Value {
    serde_json::from_str(&std::fs::read_to_string(p).unwrap_or_else(|e| panic!("{}: {e}", p.display()))).unwrap()
}

/// Every entry of the output folder; panics on anything partial: a clip folder must hold
/// its done.json and tracks.npz, and no hidden temporary may be left when `clean`.
fn clip_folders(out: &Path, clean: bool) -> Vec<String> {
    let mut names = Vec::new();
    for e in std::fs::read_dir(out).unwrap() {
        let e = e.unwrap();
        let n = e.file_name().to_string_lossy().to_string();
        if n.starts_with('.') {
            assert!(!clean, "temporary {n} left in {}", out.display());
            continue;
        }
        if e.path().is_dir() {
            let d = e.path();
            assert!(d.join("done.json").is_file(), "{n} has no done.json");
            assert!(d.join("tracks.npz").is_file(), "{n} has no tracks.npz");
            let mut inner: Vec<String> = std::fs::read_dir(&d)
                .unwrap()
                .map(|e| e.unwrap().file_name().to_string_lossy().to_string())
                .collect();
            inner.sort();
            assert_eq!(inner, ["done.json", "tracks.npz"], "{n}");
            names.push(n);
        }
    }
    names.sort();
    names
}

#[test]
fn batch_matches_track_records_failures_and_resumes_after_a_kill() {
    let tmp = tempfile::tempdir().unwrap();
    let data = tmp.path().join("clips");
    make_clips(&data);

    // 1. The whole folder in one process: 7 done, 1 failed, exit status 2.
    let out_a = tmp.path().join("out_a");
    let o = batch(&data, &out_a, &[], &[]);
    let err = stderr(&o);
    assert_eq!(o.status.code(), Some(2), "{err}");
    assert!(err.contains("1 of 8 clips failed"), "{err}");
    assert!(err.contains("clips/s, ETA"), "{err}");
    assert_eq!(clip_folders(&out_a, true), GOOD);
    let failures = std::fs::read_to_string(out_a.join("failures.jsonl")).unwrap();
    let lines: Vec<serde_json::Value> = failures.lines().map(|l| serde_json::from_str(l).unwrap()).collect();
    assert_eq!(lines.len(), 1, "{failures}");
    assert_eq!(lines[0]["clip"], CORRUPT);
    assert!(!lines[0]["error"].as_str().unwrap().is_empty());
    let s = json(&out_a.join("summary.json"));
    assert_eq!(
        (s["done"].as_u64(), s["skipped"].as_u64(), s["failed"].as_u64()),
        (Some(7), Some(0), Some(1))
    );
    assert!(s["seconds_per_clip"].as_f64().unwrap() > 0.0);
    let rec = json(&out_a.join("a_full/done.json"));
    assert_eq!(rec["status"], "done");
    assert_eq!(rec["frames"], 8);
    assert_eq!(json(&out_a.join("f_first5/done.json"))["frames"], 5);

    // Each output is byte for byte what single-clip `track` writes.
    let refs = tmp.path().join("refs");
    std::fs::create_dir_all(&refs).unwrap();
    for name in GOOD {
        let r = refs.join(format!("{name}.npz"));
        track(&data.join(format!("{name}.npz")), &r, &[]);
        assert!(
            std::fs::read(&r).unwrap() == std::fs::read(out_a.join(name).join("tracks.npz")).unwrap(),
            "{name}: batch output differs from track's"
        );
    }

    // 2. Killed while writing its 4th clip: 3 complete clip folders, the 4th only as a hidden
    //    temporary; the rerun does the other 4 good clips and fails the corrupt one again.
    let out_b = tmp.path().join("out_b");
    let o = batch(&data, &out_b, &[], &[("TRACKCRAFT3R_TEST_ABORT_AFTER", "3")]);
    assert!(
        !o.status.success() && o.status.code() != Some(2),
        "not killed: {}",
        stderr(&o)
    );
    assert_eq!(clip_folders(&out_b, false), GOOD[..3]);
    let hidden: Vec<String> = std::fs::read_dir(&out_b)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().to_string())
        .filter(|n| n.starts_with('.'))
        .collect();
    assert!(
        hidden.len() == 1 && hidden[0].starts_with(&format!(".{}.tmp-", GOOD[3])),
        "{hidden:?}"
    );
    let before: BTreeMap<&str, (Vec<u8>, std::time::SystemTime)> = GOOD[..3]
        .iter()
        .map(|n| {
            let p = out_b.join(n).join("done.json");
            (
                *n,
                (
                    std::fs::read(&p).unwrap(),
                    std::fs::metadata(&p).unwrap().modified().unwrap(),
                ),
            )
        })
        .collect();
    let o = batch(&data, &out_b, &[], &[]);
    let err = stderr(&o);
    assert_eq!(o.status.code(), Some(2), "{err}");
    let s = json(&out_b.join("summary.json"));
    assert_eq!(
        (s["done"].as_u64(), s["skipped"].as_u64(), s["failed"].as_u64()),
        (Some(4), Some(3), Some(1))
    );
    for (n, (bytes, mtime)) in &before {
        let p = out_b.join(n).join("done.json");
        assert_eq!(&std::fs::read(&p).unwrap(), bytes, "{n} was redone");
        assert_eq!(
            &std::fs::metadata(&p).unwrap().modified().unwrap(),
            mtime,
            "{n} was rewritten"
        );
        assert!(err.contains(&format!("{n}: skipping (done)")), "{err}");
    }
    assert_eq!(clip_folders(&out_b, true), GOOD);
    for name in GOOD {
        assert!(
            std::fs::read(out_b.join(name).join("tracks.npz")).unwrap()
                == std::fs::read(out_a.join(name).join("tracks.npz")).unwrap(),
            "{name}: resumed output differs"
        );
    }

    // 3. A rerun of the finished folder loads nothing and redoes nothing.
    let o = batch(&data, &out_a, &["--quiet"], &[]);
    assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
    let s = json(&out_a.join("summary.json"));
    assert_eq!((s["done"].as_u64(), s["skipped"].as_u64()), (Some(0), Some(7)));
}

#[test]
fn manifest_options_force_and_bad_input() {
    let tmp = tempfile::tempdir().unwrap();
    let data = tmp.path().join("clips");
    make_clips(&data);
    let manifest = tmp.path().join("clips.jsonl");
    std::fs::write(
        &manifest,
        "# two clips, one with its own frame selection\n\
         {\"input\": \"clips/a_full.npz\", \"name\": \"four\", \"frames\": 4}\n\
         \n\
         {\"input\": \"clips/b_first6.npz\"}\n",
    )
    .unwrap();
    let out = tmp.path().join("out");
    let o = batch(&manifest, &out, &["--stride", "2", "--preview", "--viewer"], &[]);
    assert!(o.status.success(), "{}", stderr(&o));
    let page = std::fs::read_to_string(out.join("four/viewer.html")).unwrap();
    assert!(
        page.contains("<html") && page.contains("viewerState"),
        "viewer.html is not the viewer page"
    );
    // `four`: its own --frames 4 with the batch's --stride 2; `b_first6`: --stride 2.
    assert_eq!(json(&out.join("four/done.json"))["frames"], 4);
    assert_eq!(json(&out.join("b_first6/done.json"))["frames"], 3);
    assert!(out.join("four/preview.gif").is_file());
    let r = tmp.path().join("ref.npz");
    track(&data.join("a_full.npz"), &r, &["--frames", "4", "--stride", "2"]);
    assert!(std::fs::read(&r).unwrap() == std::fs::read(out.join("four/tracks.npz")).unwrap());
    let first = json(&out.join("four/done.json"));

    let o = batch(&manifest, &out, &["--stride", "2", "--preview", "--force"], &[]);
    let err = stderr(&o);
    assert!(o.status.success(), "{err}");
    assert!(!err.contains("skipping"), "{err}");
    assert_ne!(
        json(&out.join("four/done.json"))["seconds"],
        first["seconds"],
        "not redone"
    );
    assert_eq!(json(&out.join("summary.json"))["done"], 2);

    // A typo in the manifest, a duplicate name and a missing input stop the batch (status 1).
    std::fs::write(&manifest, "{\"input\": \"clips/a_full.npz\", \"frame\": 4}\n").unwrap();
    let o = batch(&manifest, &out, &[], &[]);
    assert_eq!(o.status.code(), Some(1));
    assert!(stderr(&o).contains("line 1: unknown key `frame`"), "{}", stderr(&o));
    std::fs::write(
        &manifest,
        "{\"input\": \"clips/a_full.npz\"}\n{\"input\": \"clips/a_full.npz\"}\n",
    )
    .unwrap();
    let o = batch(&manifest, &out, &[], &[]);
    assert_eq!(o.status.code(), Some(1));
    assert!(stderr(&o).contains("two clips are named `a_full`"), "{}", stderr(&o));
    let o = batch(&tmp.path().join("nope"), &out, &[], &[]);
    assert_eq!(o.status.code(), Some(1));
    assert!(stderr(&o).contains("does not exist"));
}

#[test]
fn videos_without_depth_get_da3_once_and_equal_track() {
    // A folder with a video (no depth files): batch loads the DA3 model once and gives the
    // clip what `track --input clip.mp4 --da3` gives; without a DA3 model that loads, the
    // batch stops before any clip with the loader's error.
    let tmp = tempfile::tempdir().unwrap();
    let clips = tmp.path().join("clips");
    std::fs::create_dir_all(&clips).unwrap();
    let src = tc3r_io::npz::read_npz(demo_file("clip.npz")).unwrap();
    let rgb = &src["rgb"];
    let ArrayData::U8(px) = &rgb.data else {
        panic!("rgb is not u8")
    };
    let s = &rgb.shape;
    let video = clips.join("walk.mp4");
    tc3r_io::video::write_h264_mp4(&video, px, [s[0], s[1], s[2], 3], 10.0).unwrap();
    let da3 = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../tests/golden/da3/anyview");
    let da3 = da3.to_str().unwrap();
    let geo = ["--da3", da3, "--process-res", "84", "--device", "cpu"];
    let out = tmp.path().join("out");
    let mut extra = geo.to_vec();
    extra.push("--quiet");
    let o = batch(&clips, &out, &extra, &[]);
    assert!(o.status.success(), "{}", stderr(&o));
    let single = tmp.path().join("single.npz");
    track(&video, &single, &geo);
    let (b, t) = (
        tc3r_io::npz::read_npz(out.join("walk").join("tracks.npz")).unwrap(),
        tc3r_io::npz::read_npz(&single).unwrap(),
    );
    for (k, v) in &t {
        assert!(v == &b[k], "{k} differs between batch and track");
    }
    // A DA3 folder that is not one: refused up front, naming the missing file.
    let o = batch(
        &clips,
        &tmp.path().join("out2"),
        &["--da3", tmp.path().to_str().unwrap(), "--device", "cpu", "--quiet"],
        &[],
    );
    assert!(!o.status.success());
    assert!(stderr(&o).contains("config.json"), "{}", stderr(&o));
}
