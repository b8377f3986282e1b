//! `trackcraft3r track` pointed at a user's own files: a frame folder with depth, intrinsics
//! and extrinsics files (made here from the golden tiny clip), every input check with its
//! message (a clean failure or a warning, never a panic), and every export read back.

use crate::common;
use common::{golden, run, stderr};

use std::path::{Path, PathBuf};

use tc3r_io::npy::{Array, ArrayData};
use tc3r_weights::TensorFile;

/// The golden tiny clip as separate files: PNG frames, depth .npy, intrinsics .json,
/// extrinsics .npy.
struct UserFiles {
    dir: tempfile::TempDir,
    t: usize,
    h: usize,
    w: usize,
    depth: Vec<f32>,
    k: Vec<f64>,
    w2c: Vec<f64>,
}

impl UserFiles {
    fn new() -> UserFiles {
        let a = tc3r_io::npz::read_npz(golden("tiny/input.npz")).unwrap();
        let rgb = &a["rgb"];
        let (t, h, w) = (rgb.shape[0], rgb.shape[1], rgb.shape[2]);
        let ArrayData::U8(px) = &rgb.data else {
            panic!("rgb is not u8")
        };
        let dir = tempfile::tempdir().unwrap();
        let frames = dir.path().join("frames");
        std::fs::create_dir(&frames).unwrap();
        for f in 0..t {
            let hw3 = h * w * 3;
            tc3r_io::image::write_png(
                frames.join(format!("{f}.png")),
                w as u32,
                h as u32,
                3,
                &px[f * hw3..(f + 1) * hw3],
            )
            .unwrap();
        }
        let u = UserFiles {
            dir,
            t,
            h,
            w,
            depth: a["depth_map"].to_f32().unwrap(),
            k: a["fx_fy_cx_cy"].to_f64().unwrap(),
            w2c: a["extrinsics_w2c"].to_f64().unwrap(),
        };
        u.write_depth("depth.npy", &u.depth, [t, h, w]);
        u.write_intrinsics("intrinsics.json", &u.k, None);
        u.write_extrinsics("extrinsics.npy", &u.w2c);
        u
    }
    fn p(&self, name: &str) -> PathBuf {
        self.dir.path().join(name)
    }
    /// The golden clip's frames as an H.264 MP4 named `name` (10 frames per second).
    fn video(&self, name: &str) -> PathBuf {
        let a = tc3r_io::npz::read_npz(golden("tiny/input.npz")).unwrap();
        let ArrayData::U8(px) = &a["rgb"].data else {
            panic!("rgb is not u8")
        };
        let video = self.p(name);
        tc3r_io::video::write_h264_mp4(&video, px, [self.t, self.h, self.w, 3], 10.0).unwrap();
        video
    }
    fn write_depth(&self, name: &str, d: &[f32], shape: [usize; 3]) {
        tc3r_io::write_npy(
            self.p(name),
            &Array::new(shape.to_vec(), ArrayData::F32(d.to_vec())).unwrap(),
        )
        .unwrap();
    }
    fn write_intrinsics(&self, name: &str, k: &[f64], res: Option<(usize, usize)>) {
        let mut s = format!(r#"{{"fx": {}, "fy": {}, "cx": {}, "cy": {}"#, k[0], k[1], k[2], k[3]);
        if let Some((w, h)) = res {
            s += &format!(r#", "width": {w}, "height": {h}"#);
        }
        s += "}";
        std::fs::write(self.p(name), s).unwrap();
    }
    fn write_extrinsics(&self, name: &str, m: &[f64]) {
        tc3r_io::write_npy(
            self.p(name),
            &Array::new(vec![m.len() / 16, 4, 4], ArrayData::F64(m.to_vec())).unwrap(),
        )
        .unwrap();
    }
    /// `track` on the frame folder with the given depth / intrinsics / extrinsics files.
    fn args(&self, depth: &str, k: &str, ext: &str, device_cpu: bool) -> Vec<String> {
        let case = golden("tiny");
        let mut v: Vec<String> = vec![
            "track".into(),
            "--base".into(),
            s(&case.join("base_dit.safetensors")),
            "--checkpoint".into(),
            s(&case.join("trackcraft3r.safetensors")),
            "--null-context".into(),
            s(&case.join("null_context.safetensors")),
            "--config".into(),
            s(&case.join("config.json")),
            "--frames-dir".into(),
            s(&self.p("frames")),
            "--depth".into(),
            s(&self.p(depth)),
            "--intrinsics".into(),
            s(&self.p(k)),
            "--extrinsics-file".into(),
            s(&self.p(ext)),
        ];
        if device_cpu {
            v.extend(["--device".into(), "cpu".into()]);
        }
        v
    }
    fn default_args(&self, out: &str) -> Vec<String> {
        let mut a = self.args("depth.npy", "intrinsics.json", "extrinsics.npy", true);
        a.extend(["--output".into(), s(&self.p(out))]);
        a
    }
}

fn s(p: &Path) -> String {
    p.to_str().unwrap().to_string()
}

fn expected(name: &str) -> Vec<f32> {
    TensorFile::open(golden("tiny/expected.safetensors"))
        .unwrap()
        .tensor(name)
        .unwrap()
        .to_f32_vec()
        .unwrap()
}

fn rel_err(got: &[f32], want: &[f32]) -> f32 {
    assert_eq!(got.len(), want.len());
    got.iter().zip(want).fold(0f32, |a, (x, y)| a.max((x - y).abs())) / want.iter().fold(0f32, |a, b| a.max(b.abs()))
}

fn abs_err(got: &[f32], want: &[f32]) -> f32 {
    got.iter().zip(want).fold(0f32, |a, (x, y)| a.max((x - y).abs()))
}

fn assert_golden(out: &Path) {
    let a = tc3r_io::npz::read_npz(out).unwrap();
    let e = rel_err(&a["track_map"].to_f32().unwrap(), &expected("track_map"));
    assert!(e <= 1e-3, "track_map relative error {e}");
    let v = abs_err(&a["visibility"].to_f32().unwrap(), &expected("visibility"));
    assert!(v <= 1e-3, "visibility error {v}");
}

fn invert_rigid(m: &[f64]) -> Vec<f64> {
    let mut o = vec![0.0; 16];
    for i in 0..3 {
        for j in 0..3 {
            o[i * 4 + j] = m[j * 4 + i];
        }
        o[i * 4 + 3] = -(0..3).map(|k| m[k * 4 + i] * m[k * 4 + 3]).sum::<f64>();
    }
    o[15] = 1.0;
    o
}

#[test]
fn frame_folder_reproduces_golden_on_the_gpu() {
    let u = UserFiles::new();
    let mut a = u.args("depth.npy", "intrinsics.json", "extrinsics.npy", false);
    let out = u.p("out.npz");
    a.extend(["--output".into(), s(&out)]);
    let r = run(&a);
    assert!(r.status.success(), "{}", stderr(&r));
    assert_golden(&out);
    // The summary names the stages and the memory.
    let e = stderr(&r);
    assert!(
        e.contains("preprocess+track") && e.contains("peak device memory"),
        "{e}"
    );
}

#[test]
fn exr_depth_folder_and_input_dir_reproduce_golden() {
    let u = UserFiles::new();
    let dd = u.p("depth_exr");
    std::fs::create_dir(&dd).unwrap();
    let hw = u.h * u.w;
    for f in 0..u.t {
        tc3r_io::exr::write_exr_f32(
            dd.join(format!("d{f:03}.exr")),
            u.w,
            u.h,
            &[("Z", &u.depth[f * hw..(f + 1) * hw])],
        )
        .unwrap();
    }
    let mut a = u.args("depth_exr", "intrinsics.json", "extrinsics.npy", true);
    // `--input DIR` is the same as `--frames-dir DIR`.
    let i = a.iter().position(|x| x == "--frames-dir").unwrap();
    a[i] = "--input".into();
    a.extend(["--output".into(), s(&u.p("out.npz")), "--quiet".into()]);
    let r = run(&a);
    assert!(r.status.success(), "{}", stderr(&r));
    assert!(stderr(&r).is_empty(), "--quiet printed: {}", stderr(&r));
    assert_golden(&u.p("out.npz"));
}

fn fails_with(a: &[String], want: &str) {
    let r = run(a);
    assert!(!r.status.success(), "expected a failure with `{want}`");
    let e = stderr(&r);
    assert!(e.contains(want), "expected `{want}` in: {e}");
}

#[test]
fn frame_count_mismatch_is_refused() {
    let u = UserFiles::new();
    std::fs::remove_file(u.p("frames/4.png")).unwrap();
    let a = u.default_args("out.npz");
    fails_with(&a, "4 images but 5 depth maps");
    assert!(!u.p("out.npz").exists());
}

#[test]
fn depth_resolution_mismatch_is_refused_or_resized() {
    let u = UserFiles::new();
    // Another aspect ratio (cropped columns): refused.
    let cw = u.w - 16;
    let crop: Vec<f32> = (0..u.t * u.h)
        .flat_map(|r| u.depth[r * u.w..r * u.w + cw].iter().copied())
        .collect();
    u.write_depth("crop.npy", &crop, [u.t, u.h, cw]);
    let mut a = u.args("crop.npy", "intrinsics.json", "extrinsics.npy", true);
    a.extend(["--output".into(), s(&u.p("out.npz"))]);
    fails_with(&a, "the aspect ratios differ");
    // The same aspect ratio at half resolution: resized with a warning.
    let (hh, hw) = (u.h / 2, u.w / 2);
    let half: Vec<f32> = (0..u.t)
        .flat_map(|f| (0..hh).flat_map(move |y| (0..hw).map(move |x| (f, y, x))))
        .map(|(f, y, x)| u.depth[(f * u.h + 2 * y) * u.w + 2 * x])
        .collect();
    u.write_depth("half.npy", &half, [u.t, hh, hw]);
    let mut a = u.args("half.npy", "intrinsics.json", "extrinsics.npy", true);
    a.extend(["--output".into(), s(&u.p("out.npz"))]);
    let r = run(&a);
    assert!(r.status.success(), "{}", stderr(&r));
    assert!(
        stderr(&r).contains("depth resized from 48x32 to the images' 96x64"),
        "{}",
        stderr(&r)
    );
}

#[test]
fn nan_depth_is_counted_and_masked() {
    let u = UserFiles::new();
    let mut d = u.depth.clone();
    for i in (0..d.len()).step_by(97).take(25) {
        d[i] = f32::NAN;
    }
    d[1] = f32::INFINITY;
    u.write_depth("nan.npy", &d, [u.t, u.h, u.w]);
    let mut a = u.args("nan.npy", "intrinsics.json", "extrinsics.npy", true);
    a.extend(["--output".into(), s(&u.p("out.npz"))]);
    let r = run(&a);
    assert!(r.status.success(), "{}", stderr(&r));
    assert!(
        stderr(&r).contains("warning: 26 depth pixels are NaN or infinite; masked"),
        "{}",
        stderr(&r)
    );
}

#[test]
fn non_rigid_extrinsics_are_refused() {
    let u = UserFiles::new();
    let mut m = u.w2c.clone();
    m[2 * 16] *= 1.5; // scale the first row of frame 2's rotation
    u.write_extrinsics("bad.npy", &m);
    let mut a = u.args("depth.npy", "intrinsics.json", "bad.npy", true);
    a.extend(["--output".into(), s(&u.p("out.npz"))]);
    fails_with(&a, "extrinsics of frame 2 are not a rigid transform");
}

/// z-depth of the tilted plane z = 3 + 0.3 x (world coordinates) seen by each golden camera:
/// depth that agrees with the cameras (the golden clip's depth is random and agrees with
/// neither convention, so a mix-up cannot be told from it).
fn plane_depth(u: &UserFiles) -> Vec<f32> {
    let [fx, fy, cx, cy] = [u.k[0], u.k[1], u.k[2], u.k[3]];
    let mut d = Vec::with_capacity(u.t * u.h * u.w);
    for f in 0..u.t {
        let c2w = invert_rigid(&u.w2c[f * 16..(f + 1) * 16]);
        let (n, c) = ([-0.3, 0.0, 1.0], 3.0);
        let centre = [c2w[3], c2w[7], c2w[11]];
        let nc: f64 = (0..3).map(|i| n[i] * centre[i]).sum();
        for v in 0..u.h {
            for x in 0..u.w {
                let ray = [(x as f64 - cx) / fx, (v as f64 - cy) / fy, 1.0];
                let dw: Vec<f64> = (0..3).map(|r| (0..3).map(|k| c2w[r * 4 + k] * ray[k]).sum()).collect();
                let nd: f64 = (0..3).map(|i| n[i] * dw[i]).sum();
                d.push(((c - nc) / nd) as f32);
            }
        }
    }
    d
}

#[test]
fn camera_to_world_given_as_w2c_is_reported_and_c2w_flag_fixes_it() {
    let u = UserFiles::new();
    u.write_depth("plane.npy", &plane_depth(&u), [u.t, u.h, u.w]);
    // The right convention: no warning.
    let mut a = u.args("plane.npy", "intrinsics.json", "extrinsics.npy", true);
    a.extend(["--output".into(), s(&u.p("out.npz"))]);
    let r = run(&a);
    assert!(r.status.success(), "{}", stderr(&r));
    assert!(!stderr(&r).contains("camera-to-world"), "{}", stderr(&r));
    // Camera-to-world matrices passed as w2c: reported.
    let c2w: Vec<f64> = u.w2c.chunks(16).flat_map(invert_rigid).collect();
    u.write_extrinsics("c2w.npy", &c2w);
    let mut a = u.args("plane.npy", "intrinsics.json", "c2w.npy", true);
    a.extend(["--output".into(), s(&u.p("out.npz"))]);
    let r = run(&a);
    assert!(r.status.success(), "{}", stderr(&r));
    assert!(
        stderr(&r).contains("they are probably camera-to-world"),
        "{}",
        stderr(&r)
    );
    // With the convention stated, the warning goes.
    a.extend(["--extrinsics".into(), "c2w".into()]);
    let r = run(&a);
    assert!(r.status.success(), "{}", stderr(&r));
    assert!(!stderr(&r).contains("camera-to-world"), "{}", stderr(&r));
    // ... and on the golden clip the c2w matrices with `--extrinsics c2w` give the golden tracks.
    let mut a = u.args("depth.npy", "intrinsics.json", "c2w.npy", true);
    a.extend([
        "--output".into(),
        s(&u.p("out.npz")),
        "--extrinsics".into(),
        "c2w".into(),
    ]);
    let r = run(&a);
    assert!(r.status.success(), "{}", stderr(&r));
    assert_golden(&u.p("out.npz"));
}

#[test]
fn implausible_intrinsics_are_reported() {
    let u = UserFiles::new();
    // A principal point outside the image is an error.
    u.write_intrinsics("off.json", &[u.k[0], u.k[1], 500.0, u.k[3]], None);
    let mut a = u.args("depth.npy", "off.json", "extrinsics.npy", true);
    a.extend(["--output".into(), s(&u.p("out.npz"))]);
    fails_with(&a, "principal point (500, 32.25) lies outside the 96x64 image");
    // A focal length of 200 image widths is a warning.
    u.write_intrinsics("long.json", &[96.0 * 200.0, 96.0 * 200.0, u.k[2], u.k[3]], None);
    let mut a = u.args("depth.npy", "long.json", "extrinsics.npy", true);
    a.extend(["--output".into(), s(&u.p("out.npz"))]);
    let r = run(&a);
    assert!(r.status.success(), "{}", stderr(&r));
    assert!(
        stderr(&r).contains("focal length fx=19200 is implausible"),
        "{}",
        stderr(&r)
    );
    // Malformed JSON names what it expects.
    std::fs::write(u.p("bad.json"), r#"{"f": 3}"#).unwrap();
    let mut a = u.args("depth.npy", "bad.json", "extrinsics.npy", true);
    a.extend(["--output".into(), s(&u.p("out.npz"))]);
    fails_with(&a, "expected {\"fx\", \"fy\", \"cx\", \"cy\"}");
}

#[test]
fn intrinsics_for_another_resolution_are_scaled() {
    let u = UserFiles::new();
    // Intrinsics of the same camera at twice the resolution, with their resolution stated.
    let k2: Vec<f64> = u.k.iter().map(|v| v * 2.0).collect();
    u.write_intrinsics("k2.json", &k2, Some((2 * u.w, 2 * u.h)));
    let mut a = u.args("depth.npy", "k2.json", "extrinsics.npy", true);
    a.extend(["--output".into(), s(&u.p("out.npz"))]);
    let r = run(&a);
    assert!(r.status.success(), "{}", stderr(&r));
    assert!(
        stderr(&r).contains("intrinsics scaled from 192x128 to 96x64"),
        "{}",
        stderr(&r)
    );
    assert_golden(&u.p("out.npz"));
}

#[test]
fn missing_files_and_outputs_are_refused_before_any_work() {
    let u = UserFiles::new();
    let mut a = u.args("nope.npy", "intrinsics.json", "extrinsics.npy", true);
    a.extend(["--output".into(), s(&u.p("out.npz"))]);
    fails_with(&a, &format!("depth {} does not exist", u.p("nope.npy").display()));
    let mut a = u.args("depth.npy", "intrinsics.json", "extrinsics.npy", true);
    a.extend(["--output".into(), s(&u.p("no/such/folder/out.npz"))]);
    fails_with(&a, "does not exist; create it first");
    let a = u.args("depth.npy", "intrinsics.json", "extrinsics.npy", true);
    fails_with(&a, "nothing to write");
    let mut a = u.default_args("out.npz");
    a.extend(["--csv".into(), s(&u.p("q.csv"))]);
    fails_with(&a, "--csv needs query points");
    std::fs::write(u.p("q.txt"), "10 20\n500 3\n").unwrap();
    a.extend(["--queries".into(), s(&u.p("q.txt"))]);
    fails_with(&a, "query 1 (u 500, v 3) lies outside the 96x64 input frames");
    let empty = u.p("empty");
    std::fs::create_dir(&empty).unwrap();
    let mut a = u.default_args("out.npz");
    let i = a.iter().position(|x| x == "--frames-dir").unwrap();
    a[i + 1] = s(&empty);
    fails_with(&a, "no PNG or JPEG frames in");
}

#[test]
fn exports_are_written_and_read_back() {
    let u = UserFiles::new();
    let mut a = u.default_args("out.npz");
    a.extend(
        [
            "--tapip3d",
            &s(&u.p("tapip3d.npz")),
            "--exr-dir",
            &s(&u.p("exr")),
            "--ply-dir",
            &s(&u.p("ply")),
            "--csv",
            &s(&u.p("tracks.csv")),
            "--grid",
            "16",
            "--preview",
            &s(&u.p("preview.gif")),
        ]
        .map(String::from),
    );
    let r = run(&a);
    assert!(r.status.success(), "{}", stderr(&r));
    let (t, h, w) = (u.t, u.h, u.w);
    let hw = h * w;
    let out = tc3r_io::npz::read_npz(u.p("out.npz")).unwrap();
    let tm = out["track_map"].to_f32().unwrap();
    let vis = out["visibility"].to_f32().unwrap();

    // TAPIP3D: world coordinates = c2w of frame 0 applied to the frame-0-camera tracks.
    let tp = tc3r_io::npz::read_npz(u.p("tapip3d.npz")).unwrap();
    let n = tp["coords"].shape[1];
    assert_eq!(tp["coords"].shape, [t, n, 3]);
    assert_eq!(tp["visibs"].shape, [t, n]);
    assert_eq!(tp["extrinsics"].shape, [t, 4, 4]);
    assert_eq!(tp["intrinsics"].shape, [t, 3, 3]);
    assert_eq!(tp["depths"].shape, [t, h, w]);
    assert_eq!(tp["video"].shape, [t, 3, h, w]);
    assert_eq!(n, tp["query_uv"].shape[0]);
    let coords = tp["coords"].to_f32().unwrap();
    let quv = tp["query_uv"].to_f64().unwrap();
    let c2w0 = invert_rigid(&u.w2c[..16]);
    let ext = tp["extrinsics"].to_f64().unwrap();
    assert!(
        ext.iter().zip(&u.w2c).all(|(a, b)| (a - b).abs() < 1e-5),
        "extrinsics are not the w2c input"
    );
    for (i, q) in quv.chunks(2).enumerate().step_by(3) {
        let (qu, qv) = (q[0] as usize, q[1] as usize);
        for f in 0..t {
            let p = &tm[((f * h + qv) * w + qu) * 3..][..3];
            for r in 0..3 {
                let want = (0..3).map(|c| c2w0[r * 4 + c] * p[c] as f64).sum::<f64>() + c2w0[r * 4 + 3];
                let got = coords[(f * n + i) * 3 + r] as f64;
                assert!(
                    (got - want).abs() < 1e-4 * want.abs().max(1.0),
                    "coords[{f},{i},{r}] {got} vs {want}"
                );
            }
        }
    }
    let video = tp["video"].to_f32().unwrap();
    assert!(video.iter().all(|v| (0.0..=1.0).contains(v)));
    let depths = tp["depths"].to_f32().unwrap();
    assert!(depths
        .iter()
        .zip(&u.depth)
        .all(|(a, b)| a == b || (!b.is_finite() || *b <= 0.0)));

    // EXR: R, G, B = track x, y, z; A = visibility.
    for f in [0, t - 1] {
        let ch = tc3r_io::exr::read_exr_channels(u.p("exr").join(format!("frame_{f:05}.exr"))).unwrap();
        let names: Vec<&str> = ch.iter().map(|c| c.name.as_str()).collect();
        assert_eq!(names, ["A", "B", "G", "R"]);
        assert_eq!((ch[0].width, ch[0].height), (w, h));
        for (c, ax) in [(3, 0), (2, 1), (1, 2)] {
            assert!(ch[c]
                .data
                .iter()
                .enumerate()
                .all(|(i, &x)| x == tm[(f * hw + i) * 3 + ax]));
        }
        assert_eq!(ch[0].data, vis[f * hw..(f + 1) * hw]);
    }
    assert_eq!(std::fs::read_dir(u.p("exr")).unwrap().count(), t);

    // PLY: one per frame, the visible points at their tracked positions.
    for f in 0..t {
        let bytes = std::fs::read(u.p("ply").join(format!("frame_{f:05}.ply"))).unwrap();
        let head =
            String::from_utf8_lossy(&bytes[..bytes.windows(10).position(|x| x == b"end_header").unwrap()]).to_string();
        assert!(head.starts_with("ply\nformat binary_little_endian 1.0\n"), "{head}");
        let nvis = vis[f * hw..(f + 1) * hw].iter().filter(|&&v| v > 0.5).count();
        assert!(head.contains(&format!("element vertex {nvis}\n")), "{head}");
        for p in [
            "float x",
            "float y",
            "float z",
            "uchar red",
            "uchar green",
            "uchar blue",
        ] {
            assert!(head.contains(&format!("property {p}\n")), "{head}");
        }
        let (_, cloud) = tc3r_io::ply::decode_ply(&bytes).unwrap();
        let first = (0..hw).find(|&i| vis[f * hw + i] > 0.5);
        if let Some(i) = first {
            assert_eq!(
                cloud.points[0],
                [tm[(f * hw + i) * 3], tm[(f * hw + i) * 3 + 1], tm[(f * hw + i) * 3 + 2]]
            );
        }
    }

    // CSV: a 16-pixel grid of queries, one row per query and frame.
    let csv = std::fs::read_to_string(u.p("tracks.csv")).unwrap();
    let mut lines = csv.lines();
    assert_eq!(lines.next(), Some("query,u,v,frame,x,y,z,visibility"));
    let rows: Vec<Vec<f64>> = lines
        .map(|l| l.split(',').map(|x| x.parse().unwrap()).collect())
        .collect();
    let grid = (w / 16) * (h / 16);
    assert_eq!(rows.len(), grid * t);
    for r in rows.iter().step_by(7) {
        let (qu, qv, f) = (r[1] as usize, r[2] as usize, r[3] as usize);
        let i = (f * h + qv) * w + qu;
        assert_eq!(
            [r[4] as f32, r[5] as f32, r[6] as f32],
            [tm[i * 3], tm[i * 3 + 1], tm[i * 3 + 2]]
        );
        assert_eq!(r[7] as f32, vis[i]);
    }

    // Preview GIF: one frame per video frame, enlarged, with trails drawn on it.
    let gif = tc3r_io::preview::decode_gif(&std::fs::read(u.p("preview.gif")).unwrap()).unwrap();
    assert_eq!(gif.len(), t);
    let k = (640 / w).clamp(1, 8);
    assert!(gif
        .iter()
        .all(|g| (g.width as usize, g.height as usize) == (w * k, h * k)));
    // No temporary files or folders are left next to the outputs.
    for e in std::fs::read_dir(u.dir.path()).unwrap() {
        let name = e.unwrap().file_name().to_string_lossy().to_string();
        assert!(!name.starts_with('.'), "left behind: {name}");
    }
}

#[test]
fn preview_frames_show_trails_over_the_video() {
    let u = UserFiles::new();
    let mut a = u.default_args("out.npz");
    std::fs::write(u.p("q.txt"), "# u v\n10 20\n50.4, 33\n").unwrap();
    a.extend(
        [
            "--preview",
            &s(&u.p("preview")),
            "--preview-scale",
            "4",
            "--csv",
            &s(&u.p("q.csv")),
            "--queries",
            &s(&u.p("q.txt")),
            "--ply-dir",
            &s(&u.p("ply")),
            "--ply-ascii",
        ]
        .map(String::from),
    );
    let r = run(&a);
    assert!(r.status.success(), "{}", stderr(&r));
    let out = tc3r_io::npz::read_npz(u.p("out.npz")).unwrap();
    let (t, h, w) = (u.t, u.h, u.w);
    let tm = out["track_map"].to_f32().unwrap();
    let vis = out["visibility"].to_f32().unwrap();
    let k = out["fx_fy_cx_cy"].to_f64().unwrap();
    let e = out["extrinsics_w2c"].to_f64().unwrap();
    // Where each grid point's track projects in frame f (scaled preview pixels), if visible.
    let c2w0 = invert_rigid(&e[..16]);
    let project = |u0: usize, v0: usize, f: usize| -> Option<[f64; 2]> {
        let i = (f * h + v0) * w + u0;
        if vis[i] < 0.5 {
            return None;
        }
        let p = [tm[i * 3] as f64, tm[i * 3 + 1] as f64, tm[i * 3 + 2] as f64];
        let wp: Vec<f64> = (0..3)
            .map(|r| (0..3).map(|c| c2w0[r * 4 + c] * p[c]).sum::<f64>() + c2w0[r * 4 + 3])
            .collect();
        let m = &e[f * 16..];
        let q: Vec<f64> = (0..3)
            .map(|r| (0..3).map(|c| m[r * 4 + c] * wp[c]).sum::<f64>() + m[r * 4 + 3])
            .collect();
        (q[2] > 1e-9).then(|| {
            [
                (k[0] * q[0] / q[2] + k[2] + 0.5) * 4.0,
                (k[1] * q[1] / q[2] + k[3] + 0.5) * 4.0,
            ]
        })
    };
    let grid = trackcraft3r::export::grid_pixels(w, h, w / 16);
    let (mut heads, mut heads_hit, mut trails, mut trails_hit) = (0, 0, 0, 0);
    for f in 0..t {
        let img = tc3r_io::image::read_rgb8(u.p("preview").join(format!("frame_{f:05}.png"))).unwrap();
        assert_eq!((img.width as usize, img.height as usize), (w * 4, h * 4));
        // Drawn colors are fully bright (a channel at 255); the dimmed video never is.
        let px = |p: [f64; 2]| -> Option<u8> {
            let (x, y) = (p[0].floor(), p[1].floor());
            (x >= 0.0 && y >= 0.0 && x < (w * 4) as f64 && y < (h * 4) as f64).then(|| {
                *img.data[(y as usize * w * 4 + x as usize) * 3..][..3]
                    .iter()
                    .max()
                    .unwrap()
            })
        };
        let bright = img.data.chunks(3).filter(|p| p.contains(&255)).count();
        assert!(
            bright > 0 && bright < w * h * 16 / 3,
            "frame {f}: {bright} bright pixels"
        );
        for &(u0, v0) in &grid {
            if let Some(hp) = project(u0, v0, f) {
                if let Some(m) = px(hp) {
                    heads += 1;
                    heads_hit += (m == 255) as usize;
                }
            }
            // The newest trail segment, checked at its middle when it is long enough to
            // leave the head discs.
            if f > 0 {
                if let (Some(a), Some(b)) = (project(u0, v0, f - 1), project(u0, v0, f)) {
                    if ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2)).sqrt() > 16.0 {
                        if let Some(m) = px([(a[0] + b[0]) / 2.0, (a[1] + b[1]) / 2.0]) {
                            trails += 1;
                            trails_hit += (m >= 250) as usize;
                        }
                    }
                }
            }
        }
    }
    assert!(heads > 10, "too few visible points to check ({heads})");
    assert_eq!(heads_hit, heads, "heads not drawn where the tracks project");
    assert!(trails > 5, "too few trail segments to check ({trails})");
    assert!(
        trails_hit * 10 >= trails * 8,
        "trails: {trails_hit} of {trails} midpoints drawn"
    );
    // The queries file: u, v as given, two queries x 5 frames.
    let csv = std::fs::read_to_string(u.p("q.csv")).unwrap();
    assert_eq!(csv.lines().count(), 1 + 2 * t);
    assert!(csv.lines().nth(1).unwrap().starts_with("0,10,20,0,"));
    assert!(csv.lines().nth(1 + t).unwrap().starts_with("1,50.4,33,0,"));
    // ASCII PLY.
    let (fmt, _) = tc3r_io::ply::read_ply(u.p("ply").join("frame_00000.ply")).unwrap();
    assert_eq!(fmt, tc3r_io::ply::PlyFormat::Ascii);
}

#[test]
fn video_input_equals_its_frames_folder() {
    // The golden clip's frames as an H.264 MP4: `track --input clip.mp4` must give exactly
    // what `frames` + `track --frames-dir` give on the same depth and cameras.
    let u = UserFiles::new();
    let video = u.video("clip.mp4");
    let r = run(&[
        "frames",
        "--input",
        &s(&video),
        "--output",
        &s(&u.p("decoded")),
        "--quiet",
    ]);
    assert!(r.status.success(), "{}", stderr(&r));

    let mut from_video = u.args("depth.npy", "intrinsics.json", "extrinsics.npy", true);
    let i = from_video.iter().position(|x| x == "--frames-dir").unwrap();
    from_video[i] = "--input".into();
    from_video[i + 1] = s(&video);
    from_video.extend(["--output".into(), s(&u.p("video.npz")), "--quiet".into()]);
    let r = run(&from_video);
    assert!(r.status.success(), "{}", stderr(&r));

    let mut from_dir = u.args("depth.npy", "intrinsics.json", "extrinsics.npy", true);
    let i = from_dir.iter().position(|x| x == "--frames-dir").unwrap();
    from_dir[i + 1] = s(&u.p("decoded"));
    from_dir.extend(["--output".into(), s(&u.p("dir.npz")), "--quiet".into()]);
    let r = run(&from_dir);
    assert!(r.status.success(), "{}", stderr(&r));

    let (v, d) = (
        tc3r_io::npz::read_npz(u.p("video.npz")).unwrap(),
        tc3r_io::npz::read_npz(u.p("dir.npz")).unwrap(),
    );
    assert_eq!(v.keys().collect::<Vec<_>>(), d.keys().collect::<Vec<_>>());
    for (k, x) in &v {
        assert!(x == &d[k], "{k} differs between the video and its frames");
    }
}

/// `track`'s model arguments for the golden tiny model, on the CPU reference.
fn tiny_model_args() -> Vec<String> {
    let case = golden("tiny");
    let mut v = vec!["track".to_string()];
    for (flag, file) in [
        ("--base", "base_dit.safetensors"),
        ("--checkpoint", "trackcraft3r.safetensors"),
        ("--null-context", "null_context.safetensors"),
        ("--config", "config.json"),
    ] {
        v.extend([flag.to_string(), s(&case.join(file))]);
    }
    v.extend(["--device".into(), "cpu".into()]);
    v
}

#[test]
fn a_video_without_depth_gets_da3_and_equals_the_three_step_path() {
    // One command (decode -> DA3 -> build_user_npz -> track) against the official path's
    // three steps (`frames`, `geometry --clip-npz`, `track --input user.npz`): the same bits,
    // the golden DA3 model (random weights, the Hub's folder layout) giving the geometry.
    let u = UserFiles::new();
    let video = u.video("clip.mp4");
    let da3 = golden("da3/anyview");
    let da3_flags = |v: &mut Vec<String>| {
        v.extend(["--da3".into(), s(&da3), "--process-res".into(), "84".into()]);
    };

    let mut one = tiny_model_args();
    one.extend(["--input".into(), s(&video), "--output".into(), s(&u.p("one.npz"))]);
    one.extend(["--save-geometry".into(), s(&u.p("geo1")), "--quiet".into()]);
    da3_flags(&mut one);
    let r = run(&one);
    assert!(r.status.success(), "{}", stderr(&r));
    assert!(stderr(&r).is_empty(), "--quiet printed: {}", stderr(&r));

    let r = run(&[
        "frames",
        "--input",
        &s(&video),
        "--output",
        &s(&u.p("decoded")),
        "--quiet",
    ]);
    assert!(r.status.success(), "{}", stderr(&r));
    let mut geo = vec!["geometry".to_string(), "--input".into(), s(&u.p("decoded"))];
    geo.extend([
        "--output".into(),
        s(&u.p("geo3")),
        "--clip-npz".into(),
        s(&u.p("user.npz")),
    ]);
    geo.extend(["--device".into(), "cpu".into(), "--quiet".into()]);
    da3_flags(&mut geo);
    let r = run(&geo);
    assert!(r.status.success(), "{}", stderr(&r));
    let mut three = tiny_model_args();
    three.extend([
        "--input".into(),
        s(&u.p("user.npz")),
        "--output".into(),
        s(&u.p("three.npz")),
        "--quiet".into(),
    ]);
    let r = run(&three);
    assert!(r.status.success(), "{}", stderr(&r));

    let (x, y) = (
        tc3r_io::npz::read_npz(u.p("one.npz")).unwrap(),
        tc3r_io::npz::read_npz(u.p("three.npz")).unwrap(),
    );
    assert_eq!(x.keys().collect::<Vec<_>>(), y.keys().collect::<Vec<_>>());
    for (k, v) in &x {
        assert!(v == &y[k], "{k} differs between the one command and the three steps");
    }
    assert_eq!(x["track_map"].shape[0], u.t);
    for f in ["depth.npy", "extrinsics.npy", "intrinsics.npy", "conf.npy"] {
        let (g1, g3) = (
            tc3r_io::read_npy(u.p("geo1").join(f)).unwrap(),
            tc3r_io::read_npy(u.p("geo3").join(f)).unwrap(),
        );
        assert!(g1 == g3, "--save-geometry's {f} differs from `geometry --output`'s");
    }
    // The clip the tracker saw is the user NPZ: frame 0's camera is the world.
    let user = tc3r_io::npz::read_npz(u.p("user.npz")).unwrap();
    let e = user["extrinsics_w2c"].to_f64().unwrap();
    for (i, v) in e[..16].iter().enumerate() {
        let id = if i % 5 == 0 { 1.0 } else { 0.0 };
        assert!(
            (v - id).abs() < 1e-6,
            "frame 0's w2c is not the identity: {:?}",
            &e[..16]
        );
    }

    // Frames chosen before DA3 sees them: --stride 2 --frames 2 takes frames 0 and 2.
    let mut strided = tiny_model_args();
    strided.extend(["--input".into(), s(&video), "--output".into(), s(&u.p("strided.npz"))]);
    strided.extend([
        "--stride".into(),
        "2".into(),
        "--frames".into(),
        "2".into(),
        "--quiet".into(),
    ]);
    da3_flags(&mut strided);
    let r = run(&strided);
    assert!(r.status.success(), "{}", stderr(&r));
    let st = tc3r_io::npz::read_npz(u.p("strided.npz")).unwrap();
    assert_eq!(st["track_map"].shape[0], 2);
}

#[test]
fn da3_flags_with_given_geometry_or_an_npz_are_refused() {
    let u = UserFiles::new();
    let da3 = golden("da3/anyview");
    // depth and cameras given: --da3 would be ignored, so it is refused
    let mut a = u.default_args("out.npz");
    a.extend(["--da3".into(), s(&da3)]);
    let r = run(&a);
    assert!(!r.status.success());
    assert!(stderr(&r).contains("--da3/--save-geometry"), "{}", stderr(&r));
    // an NPZ carries its own geometry
    let mut b = tiny_model_args();
    b.extend([
        "--input".into(),
        s(&golden("tiny/input.npz")),
        "--output".into(),
        s(&u.p("o.npz")),
    ]);
    b.extend(["--save-geometry".into(), s(&u.p("geo"))]);
    let r = run(&b);
    assert!(!r.status.success());
    assert!(stderr(&r).contains("need a video or a frame folder"), "{}", stderr(&r));
    assert!(
        !u.p("o.npz").exists() && !u.p("geo").exists(),
        "nothing is written on refusal"
    );
}
