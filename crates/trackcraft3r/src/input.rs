//! A clip as the user gives it: frames, depth, intrinsics and extrinsics, validated on
//! construction so that nothing reaches the GPU before its inputs make sense.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use tc3r_io::npy::{Array, ArrayData};

use crate::Error;

/// Which way the given extrinsics map.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
pub enum Extrinsics {
    /// World to camera (what DA3 writes and the model expects).
    #[default]
    WorldToCamera,
    /// Camera to world (what ViPE writes); inverted on construction.
    CameraToWorld,
}

impl std::str::FromStr for Extrinsics {
    type Err = Error;
    fn from_str(s: &str) -> Result<Self, Error> {
        match s.to_ascii_lowercase().as_str() {
            "w2c" | "world-to-camera" => Ok(Extrinsics::WorldToCamera),
            "c2w" | "camera-to-world" => Ok(Extrinsics::CameraToWorld),
            _ => Err(Error::Input(format!("extrinsics convention `{s}`: use w2c or c2w"))),
        }
    }
}

/// A validated input clip at its own resolution.
#[derive(Clone, Debug)]
pub struct Clip {
    /// (T, H, W, 3) RGB, uint8.
    pub rgb: Vec<u8>,
    /// (T, H, W) z-depth in metres; invalid pixels (NaN, inf, <= 0) are set to 0.
    pub depth: Vec<f32>,
    /// fx, fy, cx, cy at this resolution.
    pub intrinsics: [f64; 4],
    /// World-to-camera, row-major, one per frame.
    pub w2c: Vec<[[f64; 4]; 4]>,
    /// Number of frames T.
    pub frames: usize,
    /// Image height H in pixels.
    pub height: usize,
    /// Image width W in pixels.
    pub width: usize,
    /// What validation noticed but could repair (e.g. masked depth pixels).
    pub warnings: Vec<String>,
}

fn rigid_error(m: &[[f64; 4]; 4]) -> Option<String> {
    if m.iter().flatten().any(|v| !v.is_finite()) {
        return Some("has non-finite entries".into());
    }
    let last = m[3];
    if (last[0].abs() + last[1].abs() + last[2].abs() + (last[3] - 1.0).abs()) > 1e-6 {
        return Some(format!("last row is {last:?}, expected [0, 0, 0, 1]"));
    }
    let mut worst: f64 = 0.0;
    for i in 0..3 {
        for j in 0..3 {
            let dot: f64 = (0..3).map(|k| m[i][k] * m[j][k]).sum();
            worst = worst.max((dot - if i == j { 1.0 } else { 0.0 }).abs());
        }
    }
    let det = m[0][0] * (m[1][1] * m[2][2] - m[1][2] * m[2][1]) - m[0][1] * (m[1][0] * m[2][2] - m[1][2] * m[2][0])
        + m[0][2] * (m[1][0] * m[2][1] - m[1][1] * m[2][0]);
    if worst > 1e-3 || det < 0.0 {
        return Some(format!(
            "rotation is not orthonormal (R R^T deviates by {worst:.2e}, det {det:.3})"
        ));
    }
    None
}

fn invert_rigid(m: &[[f64; 4]; 4]) -> [[f64; 4]; 4] {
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

/// Median relative depth error of frame `j`'s points re-projected into frame 0 when mapped
/// with `m` (frame-j camera to frame-0 camera), over a pixel grid; `None` if too few land.
fn reprojection_error(depth: &[f32], m: &[[f64; 4]; 4], j: usize, k: [f64; 4], h: usize, w: usize) -> Option<f64> {
    let [fx, fy, cx, cy] = k;
    let step = (h.min(w) / 16).max(1);
    let mut errs = Vec::new();
    for v in (0..h).step_by(step) {
        for u in (0..w).step_by(step) {
            let z = depth[(j * h + v) * w + u] as f64;
            if !(z.is_finite() && z > 0.0) {
                continue;
            }
            let p = [(u as f64 - cx) / fx * z, (v as f64 - cy) / fy * z, z];
            let q: Vec<f64> = (0..3)
                .map(|r| m[r][0] * p[0] + m[r][1] * p[1] + m[r][2] * p[2] + m[r][3])
                .collect();
            if q[2] <= 1e-6 {
                continue;
            }
            let (pu, pv) = (fx * q[0] / q[2] + cx, fy * q[1] / q[2] + cy);
            if pu < 0.0 || pv < 0.0 || pu >= w as f64 || pv >= h as f64 {
                continue;
            }
            let z0 = depth[pv as usize * w + pu as usize] as f64;
            if z0.is_finite() && z0 > 0.0 {
                errs.push((q[2] - z0).abs() / z0);
            }
        }
    }
    if errs.len() < 8 {
        return None;
    }
    errs.sort_by(f64::total_cmp);
    Some(errs[errs.len() / 2])
}

/// Detect a likely w2c/c2w mix-up: with the right convention the depth of a later frame,
/// moved into frame 0's camera, agrees with frame 0's depth (static parts of the scene).
fn convention_check(depth: &[f32], w2c: &[[[f64; 4]; 4]], k: [f64; 4], t: usize, h: usize, w: usize) -> Option<String> {
    if t < 2 {
        return None;
    }
    let j = (t / 2).max(1);
    let as_given = mul(&w2c[0], &invert_rigid(&w2c[j]));
    let flipped = mul(&invert_rigid(&w2c[0]), &w2c[j]);
    let (a, b) = (
        reprojection_error(depth, &as_given, j, k, h, w)?,
        reprojection_error(depth, &flipped, j, k, h, w)?,
    );
    (b < 0.5 * a && a > 0.02).then(|| {
        format!(
            "frame {j}'s depth agrees with frame 0 far better with the extrinsics inverted (median depth error {:.1}% vs {:.1}%): they are probably camera-to-world; pass the c2w convention",
            100.0 * b,
            100.0 * a
        )
    })
}

impl Clip {
    /// Build and validate a clip. `intrinsics` holds fx, fy, cx, cy at this resolution.
    /// `shape` is (frames, height, width) of `rgb` (T, H, W, 3); `depth` is (T, H, W).
    pub fn new(
        rgb: Vec<u8>,
        shape: [usize; 3],
        depth: Vec<f32>,
        intrinsics: [f64; 4],
        extrinsics: Vec<[[f64; 4]; 4]>,
        convention: Extrinsics,
    ) -> Result<Clip, Error> {
        let [frames, height, width] = shape;
        let bad = |m: String| Err(Error::Input(m));
        if frames == 0 || height == 0 || width == 0 {
            return bad(format!("empty clip: {frames} frames of {height}x{width}"));
        }
        if rgb.len() != frames * height * width * 3 {
            return bad(format!(
                "rgb holds {} values, expected {frames} x {height} x {width} x 3 (frames, height, width, RGB)",
                rgb.len()
            ));
        }
        if !depth.len().is_multiple_of(frames) || depth.len() / frames != height * width {
            return bad(format!(
                "depth holds {} values, expected {frames} frames of {height}x{width} like the images; resize depth to the image resolution first",
                depth.len()
            ));
        }
        if extrinsics.len() != frames {
            return bad(format!(
                "{} extrinsics for {frames} frames: give one 4x4 matrix per frame",
                extrinsics.len()
            ));
        }
        let [fx, fy, cx, cy] = intrinsics;
        if !(fx > 0.0 && fy > 0.0 && fx.is_finite() && fy.is_finite()) {
            return bad(format!(
                "intrinsics fx={fx}, fy={fy} must be positive focal lengths in pixels"
            ));
        }
        if !(cx >= 0.0 && cx <= width as f64 && cy >= 0.0 && cy <= height as f64) {
            return bad(format!(
                "principal point ({cx}, {cy}) lies outside the {width}x{height} image: are the intrinsics for another resolution? scale them to the images"
            ));
        }
        let mut warnings = Vec::new();
        if fx > 20.0 * width as f64 || fx < 0.05 * width as f64 {
            warnings.push(format!(
                "focal length fx={fx} is implausible for a {width}-pixel-wide image"
            ));
        }
        for (i, m) in extrinsics.iter().enumerate() {
            if let Some(e) = rigid_error(m) {
                return bad(format!("extrinsics of frame {i} are not a rigid transform: {e}"));
            }
        }
        let w2c: Vec<_> = match convention {
            Extrinsics::WorldToCamera => extrinsics,
            Extrinsics::CameraToWorld => extrinsics.iter().map(invert_rigid).collect(),
        };
        if let Some(msg) = convention_check(&depth, &w2c, intrinsics, frames, height, width) {
            warnings.push(msg);
        }
        let mut depth = depth;
        let (mut nan, mut nonpos) = (0usize, 0usize);
        for d in depth.iter_mut() {
            if !d.is_finite() {
                nan += 1;
                *d = 0.0;
            } else if *d <= 0.0 {
                nonpos += 1;
                *d = 0.0;
            }
        }
        if nan > 0 {
            warnings.push(format!(
                "{nan} depth pixels are NaN or infinite; masked (treated as invalid)"
            ));
        }
        if nonpos > 0 {
            warnings.push(format!(
                "{nonpos} depth pixels are zero or negative; treated as invalid"
            ));
        }
        if nan + nonpos == depth.len() {
            return bad("no valid depth pixel in the clip".into());
        }
        Ok(Clip {
            rgb,
            depth,
            intrinsics,
            w2c,
            frames,
            height,
            width,
            warnings,
        })
    }

    /// Read the official input NPZ layouts: `rgb` (T,H,W,3) uint8 or `images_jpeg_bytes`
    /// (object array of JPEG bytes), with `depth_map` (T,H,W), `fx_fy_cx_cy` (4,) or
    /// intrinsics (3,3)/(T,3,3), `extrinsics_w2c` (T,4,4).
    pub fn from_npz(path: impl AsRef<Path>) -> Result<Clip, Error> {
        let path = path.as_ref();
        let arrays = tc3r_io::npz::read_npz(path)?;
        Self::from_arrays(&arrays, Extrinsics::WorldToCamera).map_err(|e| match e {
            Error::Input(m) => Error::Input(format!("{}: {m}", path.display())),
            e => e,
        })
    }

    /// Build from named arrays (the NPZ layouts of [`Clip::from_npz`]).
    pub fn from_arrays(a: &BTreeMap<String, Array>, convention: Extrinsics) -> Result<Clip, Error> {
        let need = |k: &str| {
            a.get(k).ok_or_else(|| {
                Error::Input(format!(
                    "missing array `{k}` (found: {:?})",
                    a.keys().collect::<Vec<_>>()
                ))
            })
        };
        let (rgb, t, h, w) = if let Some(r) = a.get("rgb") {
            frames_from_rgb(r)?
        } else if let Some(j) = a.get("images_jpeg_bytes") {
            frames_from_jpegs(j)?
        } else {
            return Err(Error::Input(
                "needs `rgb` (T,H,W,3) uint8 or `images_jpeg_bytes`".into(),
            ));
        };
        let depth = need("depth_map")?;
        if depth.shape.len() != 3 || depth.shape[0] != t {
            return Err(Error::Input(format!(
                "depth_map has shape {:?}, expected ({t}, H, W)",
                depth.shape
            )));
        }
        let k = if let Some(k) = a.get("fx_fy_cx_cy") {
            intrinsics_from(k, t)?
        } else {
            intrinsics_from(need("intrinsics")?, t)?
        };
        let e = need("extrinsics_w2c")?;
        let ext = matrices(e, t)?;
        Clip::new(rgb, [t, h, w], depth.to_f32()?, k, ext, convention)
    }
}

fn frames_from_rgb(r: &Array) -> Result<(Vec<u8>, usize, usize, usize), Error> {
    if r.shape.len() != 4 || r.shape[3] != 3 {
        return Err(Error::Input(format!(
            "rgb has shape {:?}, expected (T, H, W, 3)",
            r.shape
        )));
    }
    let data = match &r.data {
        ArrayData::U8(v) => v.clone(),
        _ => {
            let f = r.to_f32()?;
            let mx = f.iter().fold(0f32, |a, &b| a.max(b));
            let s = if mx <= 1.0 { 255.0 } else { 1.0 };
            f.iter().map(|&v| (v * s).round().clamp(0.0, 255.0) as u8).collect()
        }
    };
    Ok((data, r.shape[0], r.shape[1], r.shape[2]))
}

fn frames_from_jpegs(j: &Array) -> Result<(Vec<u8>, usize, usize, usize), Error> {
    let ArrayData::Bytes(imgs) = &j.data else {
        return Err(Error::Input(
            "images_jpeg_bytes must be an object array of JPEG bytes".into(),
        ));
    };
    let mut out = Vec::new();
    let (mut h, mut w) = (0, 0);
    for (i, b) in imgs.iter().enumerate() {
        let img = tc3r_io::image::decode_rgb8(b)?;
        if i == 0 {
            (h, w) = (img.height as usize, img.width as usize);
        } else if (img.height as usize, img.width as usize) != (h, w) {
            return Err(Error::Input(format!(
                "frame {i} is {}x{}, frame 0 is {w}x{h}",
                img.width, img.height
            )));
        }
        out.extend_from_slice(&img.data);
    }
    Ok((out, imgs.len(), h, w))
}

fn intrinsics_from(k: &Array, t: usize) -> Result<[f64; 4], Error> {
    let v = k.to_f64()?;
    let one = |m: &[f64]| [m[0], m[4], m[2], m[5]];
    let res = match k.shape.as_slice() {
        [4] => [v[0], v[1], v[2], v[3]],
        [3, 3] => one(&v),
        [n, 4] if *n == t => {
            let first = [v[0], v[1], v[2], v[3]];
            if let Some(f) = (1..t).find(|f| {
                v[f * 4..f * 4 + 4]
                    .iter()
                    .zip(first)
                    .any(|(a, b)| (a - b).abs() > 1e-6 * b.abs().max(1.0))
            }) {
                return Err(Error::Input(format!(
                    "intrinsics change at frame {f} ({:?} vs {first:?}); per-frame intrinsics that vary are not supported",
                    &v[f * 4..f * 4 + 4]
                )));
            }
            first
        }
        [n, 3, 3] if *n == t => {
            let first = one(&v[..9]);
            for f in 1..t {
                let kf = one(&v[f * 9..f * 9 + 9]);
                if kf
                    .iter()
                    .zip(first)
                    .any(|(a, b)| (a - b).abs() > 1e-6 * b.abs().max(1.0))
                {
                    return Err(Error::Input(format!(
                        "intrinsics change at frame {f} ({kf:?} vs {first:?}); per-frame intrinsics that vary are not supported"
                    )));
                }
            }
            first
        }
        s => {
            return Err(Error::Input(format!(
                "intrinsics have shape {s:?}, expected (4,) fx fy cx cy, ({t},4), (3,3) or ({t},3,3)"
            )))
        }
    };
    Ok(res)
}

fn matrices(e: &Array, t: usize) -> Result<Vec<[[f64; 4]; 4]>, Error> {
    // (T, 3, 4) [R | t] rows (what DA3 writes) get the [0, 0, 0, 1] row appended.
    let rows = match e.shape.as_slice() {
        [n, 4, 4] if *n == t => 4,
        [n, 3, 4] if *n == t => 3,
        s => {
            return Err(Error::Input(format!(
                "extrinsics have shape {s:?}, expected ({t}, 4, 4) or ({t}, 3, 4): one matrix per frame"
            )))
        }
    };
    let v = e.to_f64()?;
    Ok((0..t)
        .map(|i| {
            let mut m = [[0.0, 0.0, 0.0, 0.0], [0.0; 4], [0.0; 4], [0.0, 0.0, 0.0, 1.0]];
            for (r, row) in m.iter_mut().enumerate().take(rows) {
                for (c, x) in row.iter_mut().enumerate() {
                    *x = v[(i * rows + r) * 4 + c];
                }
            }
            m
        })
        .collect())
}

/// What the depth values measure.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
pub enum DepthConvention {
    /// Distance along the optical axis (z-depth; what the model expects, DA3 and ViPE write).
    #[default]
    Z,
    /// Distance from the camera centre along each pixel's ray; converted to z with the
    /// intrinsics: `z = d / sqrt(((u-cx)/fx)^2 + ((v-cy)/fy)^2 + 1)`.
    Euclidean,
}

impl std::str::FromStr for DepthConvention {
    type Err = Error;
    fn from_str(s: &str) -> Result<Self, Error> {
        match s.to_ascii_lowercase().as_str() {
            "z" | "z-depth" | "zdepth" | "planar" => Ok(DepthConvention::Z),
            "euclidean" | "ray" | "distance" | "range" => Ok(DepthConvention::Euclidean),
            _ => Err(Error::Input(format!("depth convention `{s}`: use z or euclidean"))),
        }
    }
}

/// Where a clip's depth and cameras come from when they are not in an NPZ, and how to read
/// them (see [`Clip::from_frames_dir`], [`Clip::from_npz_with`]).
#[derive(Clone, Debug)]
pub struct ClipFiles {
    /// Depth: `.npy`/`.npz` (T, H, W), or a folder of per-frame `.exr` (channel `Z`, else
    /// `Y`, else the first) or 16-bit `.png` (times [`ClipFiles::depth_scale`]), sorted by name.
    pub depth: Option<PathBuf>,
    /// Intrinsics: `.npy`/`.npz` (4,) fx fy cx cy, (T, 4), (3, 3) or (T, 3, 3); or `.json`
    /// `{"fx", "fy", "cx", "cy"}` or a 3x3 list (also under `"K"`), optionally with the
    /// `"width"`/`"height"` they refer to (then scaled to the images).
    pub intrinsics: Option<PathBuf>,
    /// Extrinsics: `.npy`/`.npz` (T, 4, 4) or (T, 3, 4), in [`ClipFiles::convention`].
    /// Without them the camera is taken as static (identity), with a warning.
    pub extrinsics: Option<PathBuf>,
    /// Which way the extrinsics map (DA3: w2c, ViPE: c2w).
    pub convention: Extrinsics,
    /// z-depth or distance along the ray.
    pub depth_convention: DepthConvention,
    /// Metres per unit of 16-bit PNG depth (default 0.001: millimetres).
    pub depth_scale: f64,
}

impl Default for ClipFiles {
    fn default() -> Self {
        ClipFiles {
            depth: None,
            intrinsics: None,
            extrinsics: None,
            convention: Extrinsics::WorldToCamera,
            depth_convention: DepthConvention::Z,
            depth_scale: 0.001,
        }
    }
}

/// Intrinsics with the resolution they refer to, when known.
struct Intrinsics {
    k: [f64; 4],
    res: Option<(usize, usize)>,
    source: String,
}

/// Depth with its own resolution (before any resize to the images).
struct Depth {
    data: Vec<f32>,
    frames: usize,
    height: usize,
    width: usize,
    source: String,
}

const IMAGE_EXTS: [&str; 3] = ["png", "jpg", "jpeg"];

/// Compare file names with digit runs as numbers (`f2` before `f10`), then as text.
fn natural_cmp(a: &str, b: &str) -> std::cmp::Ordering {
    fn chunks(s: &str) -> Vec<(bool, &str)> {
        let mut out = Vec::new();
        let mut start = 0;
        let b = s.as_bytes();
        for i in 1..=b.len() {
            if i == b.len() || b[i].is_ascii_digit() != b[start].is_ascii_digit() {
                out.push((b[start].is_ascii_digit(), &s[start..i]));
                start = i;
            }
        }
        out
    }
    let (ca, cb) = (chunks(a), chunks(b));
    for (x, y) in ca.iter().zip(&cb) {
        let o = match (x, y) {
            ((true, p), (true, q)) => {
                let (p, q) = (p.trim_start_matches('0'), q.trim_start_matches('0'));
                p.len().cmp(&q.len()).then_with(|| p.cmp(q))
            }
            ((_, p), (_, q)) => p.cmp(q),
        };
        if o.is_ne() {
            return o;
        }
    }
    ca.len().cmp(&cb.len()).then_with(|| a.cmp(b))
}

/// The files of `dir` with one of `exts` (case-insensitive), sorted by name (numbers
/// compared as numbers).
fn list_files(dir: &Path, exts: &[&str]) -> Result<Vec<PathBuf>, Error> {
    let rd = std::fs::read_dir(dir).map_err(|e| Error::Input(format!("cannot read folder {}: {e}", dir.display())))?;
    let mut files: Vec<PathBuf> = rd
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| {
            p.is_file()
                && p.extension()
                    .is_some_and(|x| exts.contains(&x.to_string_lossy().to_ascii_lowercase().as_str()))
        })
        .collect();
    files.sort_by(|a, b| {
        natural_cmp(
            &a.file_name().unwrap_or_default().to_string_lossy(),
            &b.file_name().unwrap_or_default().to_string_lossy(),
        )
    });
    Ok(files)
}

fn check_exists(p: &Path, what: &str) -> Result<(), Error> {
    if p.exists() {
        Ok(())
    } else {
        Err(Error::Input(format!("{what} {} does not exist", p.display())))
    }
}

/// Read a frame folder: PNG/JPEG files sorted by name, all the same size.
fn frames_from_dir(dir: &Path) -> Result<(Vec<u8>, usize, usize, usize), Error> {
    check_exists(dir, "frame folder")?;
    let files = list_files(dir, &IMAGE_EXTS)?;
    if files.is_empty() {
        return Err(Error::Input(format!(
            "no PNG or JPEG frames in {}: put the video's frames there as images (e.g. ffmpeg -i video.mp4 {}/%05d.png)",
            dir.display(),
            dir.display()
        )));
    }
    let mut rgb = Vec::new();
    let (mut h, mut w) = (0, 0);
    for (i, f) in files.iter().enumerate() {
        let img = tc3r_io::image::read_rgb8(f)?;
        let (ih, iw) = (img.height as usize, img.width as usize);
        if i == 0 {
            (h, w) = (ih, iw);
            rgb.reserve(files.len() * h * w * 3);
        } else if (ih, iw) != (h, w) {
            return Err(Error::Input(format!(
                "frame {} is {iw}x{ih} but {} is {w}x{h}: all frames must have the same size",
                f.display(),
                files[0].display()
            )));
        }
        rgb.extend_from_slice(&img.data);
    }
    Ok((rgb, files.len(), h, w))
}

/// Read an array from `.npy`, or from `.npz` (the first of `keys` present, else its only array).
fn read_array(path: &Path, keys: &[&str], what: &str) -> Result<Array, Error> {
    check_exists(path, what)?;
    let ext = path
        .extension()
        .map(|e| e.to_string_lossy().to_ascii_lowercase())
        .unwrap_or_default();
    match ext.as_str() {
        "npy" => Ok(tc3r_io::read_npy(path)?),
        "npz" => {
            let mut a = tc3r_io::read_npz(path)?;
            if let Some(k) = keys.iter().find(|k| a.contains_key(**k)) {
                return Ok(a.remove(*k).expect("key present"));
            }
            if a.len() == 1 {
                return Ok(a.into_values().next().expect("one array"));
            }
            Err(Error::Input(format!(
                "{}: no array named {keys:?} for the {what} (found: {:?})",
                path.display(),
                a.keys().collect::<Vec<_>>()
            )))
        }
        _ => Err(Error::Input(format!(
            "{what} {}: expected a .npy or .npz file",
            path.display()
        ))),
    }
}

fn depth_from_file(path: &Path, scale: f64) -> Result<Depth, Error> {
    check_exists(path, "depth")?;
    let source = path.display().to_string();
    if path.is_dir() {
        let files = list_files(path, &["exr", "png"])?;
        if files.is_empty() {
            return Err(Error::Input(format!(
                "no .exr or .png depth maps in {}: give one depth image per frame, or a (T, H, W) .npy",
                path.display()
            )));
        }
        let mut data = Vec::new();
        let (mut h, mut w) = (0, 0);
        for (i, f) in files.iter().enumerate() {
            let d = tc3r_io::depth::read_depth_image(f, scale)?;
            if i == 0 {
                (h, w) = (d.height, d.width);
            } else if (d.height, d.width) != (h, w) {
                return Err(Error::Input(format!(
                    "depth map {} is {}x{} but {} is {w}x{h}: all depth maps must have the same size",
                    f.display(),
                    d.width,
                    d.height,
                    files[0].display()
                )));
            }
            data.extend_from_slice(&d.data);
        }
        return Ok(Depth {
            data,
            frames: files.len(),
            height: h,
            width: w,
            source,
        });
    }
    let a = read_array(path, &["depth_map", "depth", "depths", "data"], "depth")?;
    depth_from_array(&a, source)
}

fn depth_from_array(a: &Array, source: String) -> Result<Depth, Error> {
    let (frames, height, width) = match a.shape.as_slice() {
        [t, h, w] | [t, h, w, 1] | [t, 1, h, w] => (*t, *h, *w),
        s => {
            return Err(Error::Input(format!(
                "depth {source} has shape {s:?}, expected (T, H, W): one depth map per frame"
            )))
        }
    };
    Ok(Depth {
        data: a.to_f32()?,
        frames,
        height,
        width,
        source,
    })
}

fn intrinsics_from_json(path: &Path) -> Result<Intrinsics, Error> {
    let text = std::fs::read_to_string(path)
        .map_err(|e| Error::Input(format!("cannot read intrinsics {}: {e}", path.display())))?;
    let j = tc3r_io::camera::parse_intrinsics_json(&text)
        .map_err(|e| Error::Input(format!("intrinsics {}: {e}", path.display())))?;
    Ok(Intrinsics {
        k: j.k,
        res: j.res,
        source: path.display().to_string(),
    })
}

fn intrinsics_from_file(path: &Path, t: usize) -> Result<Intrinsics, Error> {
    check_exists(path, "intrinsics")?;
    let is_json = path.extension().is_some_and(|e| e.eq_ignore_ascii_case("json"));
    if is_json {
        return intrinsics_from_json(path);
    }
    let a = read_array(path, &["fx_fy_cx_cy", "intrinsics", "K", "data"], "intrinsics")?;
    Ok(Intrinsics {
        k: intrinsics_from(&a, t).map_err(|e| Error::Input(format!("{}: {e}", path.display())))?,
        res: None,
        source: path.display().to_string(),
    })
}

/// Extrinsics matrices and where they came from.
type Cameras = (Vec<[[f64; 4]; 4]>, String);

/// Extrinsics from a file, as many as it holds (the count is checked against the frames
/// after the depth, so that a missing frame is reported as such).
fn extrinsics_from_file(path: &Path) -> Result<Cameras, Error> {
    let a = read_array(
        path,
        &["extrinsics_w2c", "extrinsics", "extrinsics_c2w", "poses", "data"],
        "extrinsics",
    )?;
    let n = a.shape.first().copied().unwrap_or(0);
    let m = matrices(&a, n).map_err(|e| Error::Input(format!("{}: {e}", path.display())))?;
    Ok((m, path.display().to_string()))
}

/// Relative difference of two aspect ratios (width / height).
fn aspect_mismatch(a: (usize, usize), b: (usize, usize)) -> f64 {
    let (ra, rb) = (a.1 as f64 / a.0 as f64, b.1 as f64 / b.0 as f64);
    (ra - rb).abs() / rb
}

/// z-depth from distance along the ray, in place (invalid values stay invalid).
fn euclidean_to_z(depth: &mut [f32], frames: usize, h: usize, w: usize, k: [f64; 4]) {
    let [fx, fy, cx, cy] = k;
    for f in 0..frames {
        for v in 0..h {
            let y = (v as f64 - cy) / fy;
            for u in 0..w {
                let x = (u as f64 - cx) / fx;
                let d = &mut depth[(f * h + v) * w + u];
                *d = (*d as f64 / (x * x + y * y + 1.0).sqrt()) as f32;
            }
        }
    }
}

/// Bring depth and intrinsics to the images' resolution, convert the depth convention and
/// validate everything with [`Clip::new`].
fn assemble(
    rgb: (Vec<u8>, usize, usize, usize),
    depth: Option<Depth>,
    k: Option<Intrinsics>,
    ext: Option<Cameras>,
    files: &ClipFiles,
) -> Result<Clip, Error> {
    let (rgb, t, h, w) = rgb;
    let mut warnings = Vec::new();
    let depth = depth.ok_or_else(|| {
        Error::Input(
            "no depth given: pass a depth file (--depth: a (T,H,W) .npy, or a folder of per-frame .exr / 16-bit .png)"
                .into(),
        )
    })?;
    if depth.frames != t {
        return Err(Error::Input(format!(
            "{} images but {} depth maps in {}: give one depth map per frame (same order)",
            t, depth.frames, depth.source
        )));
    }
    let (dh, dw) = (depth.height, depth.width);
    let mut data = depth.data;
    if (dh, dw) != (h, w) {
        if dh == 0 || dw == 0 || aspect_mismatch((dh, dw), (h, w)) > 0.01 {
            return Err(Error::Input(format!(
                "depth {} is {dw}x{dh} but the images are {w}x{h}: the aspect ratios differ ({:.3} vs {:.3}), so depth cannot be resized onto the images; give depth for the same view (same crop) as the frames",
                depth.source,
                dw as f64 / dh.max(1) as f64,
                w as f64 / h as f64
            )));
        }
        let plan = tc3r_track::resize::plan(dh, dw, h, w, tc3r_track::resize::ResizeMode::Stretch);
        data = tc3r_track::resize::resize_depth(&data, t, &plan);
        warnings.push(format!(
            "depth resized from {dw}x{dh} to the images' {w}x{h} (nearest neighbour)"
        ));
    }
    let k = k.ok_or_else(|| {
        Error::Input("no intrinsics given: pass --intrinsics (a .json with fx, fy, cx, cy, or a .npy)".into())
    })?;
    let mut kk = k.k;
    // Intrinsics stated for another resolution get scaled; without a stated resolution,
    // intrinsics whose principal point sits at the centre of the depth map (not of the
    // images) are taken as the depth's, as DA3 writes them.
    let res = k.res.or_else(|| {
        let off = |r: (usize, usize)| (kk[2] / r.1 as f64 - 0.5).abs() + (kk[3] / r.0 as f64 - 0.5).abs();
        ((dh, dw) != (h, w) && off((dh, dw)) < 0.1 && off((dh, dw)) < off((h, w))).then(|| {
            warnings.push(format!(
                "intrinsics from {} taken as being for the depth's {dw}x{dh} (their principal point is at its centre); give \"width\"/\"height\" in an intrinsics .json to state the resolution",
                k.source
            ));
            (dh, dw)
        })
    });
    if let Some((rh, rw)) = res {
        if (rh, rw) != (h, w) {
            if aspect_mismatch((rh, rw), (h, w)) > 0.01 {
                return Err(Error::Input(format!(
                    "intrinsics {} are for {rw}x{rh} but the images are {w}x{h}: the aspect ratios differ, so they cannot be scaled; give intrinsics for the frames' view",
                    k.source
                )));
            }
            let (sx, sy) = (w as f64 / rw as f64, h as f64 / rh as f64);
            kk = [kk[0] * sx, kk[1] * sy, kk[2] * sx, kk[3] * sy];
            warnings.push(format!(
                "intrinsics scaled from {rw}x{rh} to {w}x{h}: fx fy cx cy = {:.3} {:.3} {:.3} {:.3}",
                kk[0], kk[1], kk[2], kk[3]
            ));
        }
    }
    let ext = match ext {
        Some((e, src)) if e.len() != t => {
            return Err(Error::Input(format!(
                "{t} images but {} extrinsics matrices in {src}: give one camera per frame (same order)",
                e.len()
            )))
        }
        Some((e, _)) => e,
        None => {
            warnings.push(
                "no extrinsics given: assuming a static camera (identity for every frame); pass --extrinsics-file for a moving camera".into(),
            );
            vec![
                [
                    [1.0, 0.0, 0.0, 0.0],
                    [0.0, 1.0, 0.0, 0.0],
                    [0.0, 0.0, 1.0, 0.0],
                    [0.0, 0.0, 0.0, 1.0]
                ];
                t
            ]
        }
    };
    if files.depth_convention == DepthConvention::Euclidean {
        let [fx, fy, ..] = kk;
        if fx > 0.0 && fy > 0.0 && fx.is_finite() && fy.is_finite() {
            euclidean_to_z(&mut data, t, h, w, kk);
        }
    }
    let mut clip = Clip::new(rgb, [t, h, w], data, kk, ext, files.convention)?;
    warnings.append(&mut clip.warnings);
    clip.warnings = warnings;
    Ok(clip)
}

impl Clip {
    /// A clip from a folder of frames (PNG/JPEG, sorted by name with numbers compared as
    /// numbers) with depth, intrinsics and extrinsics from files ([`ClipFiles`]).
    ///
    /// Depth at another resolution than the frames is resized to them (nearest neighbour)
    /// when the aspect ratios agree within 1%, else refused; intrinsics that state their
    /// resolution are scaled. Everything is validated as in [`Clip::new`].
    pub fn from_frames_dir(dir: impl AsRef<Path>, files: &ClipFiles) -> Result<Clip, Error> {
        let dir = dir.as_ref();
        let rgb = frames_from_dir(dir)?;
        let t = rgb.1;
        let depth = files
            .depth
            .as_deref()
            .map(|p| depth_from_file(p, files.depth_scale))
            .transpose()?;
        let k = files
            .intrinsics
            .as_deref()
            .map(|p| intrinsics_from_file(p, t))
            .transpose()?;
        let ext = files.extrinsics.as_deref().map(extrinsics_from_file).transpose()?;
        assemble(rgb, depth, k, ext, files)
    }

    /// An NPZ clip (the layouts of [`Clip::from_npz`]) whose depth, intrinsics or
    /// extrinsics may come from the files of `files` instead (those replace the NPZ's
    /// arrays), read with its conventions.
    pub fn from_npz_with(path: impl AsRef<Path>, files: &ClipFiles) -> Result<Clip, Error> {
        let path = path.as_ref();
        check_exists(path, "input")?;
        let a = tc3r_io::npz::read_npz(path)?;
        let ctx = |e: Error| match e {
            Error::Input(m) if !m.contains(&path.display().to_string()) => {
                Error::Input(format!("{}: {m}", path.display()))
            }
            e => e,
        };
        let rgb = if let Some(r) = a.get("rgb") {
            frames_from_rgb(r)
        } else if let Some(j) = a.get("images_jpeg_bytes") {
            frames_from_jpegs(j)
        } else {
            Err(Error::Input(
                "needs `rgb` (T,H,W,3) uint8 or `images_jpeg_bytes`".into(),
            ))
        }
        .map_err(ctx)?;
        let t = rgb.1;
        let depth = match &files.depth {
            Some(p) => Some(depth_from_file(p, files.depth_scale)?),
            None => a
                .get("depth_map")
                .map(|d| depth_from_array(d, format!("{} depth_map", path.display())))
                .transpose()?,
        };
        let k = match &files.intrinsics {
            Some(p) => Some(intrinsics_from_file(p, t)?),
            None => a
                .get("fx_fy_cx_cy")
                .or_else(|| a.get("intrinsics"))
                .map(|k| {
                    intrinsics_from(k, t).map(|k| Intrinsics {
                        k,
                        res: None,
                        source: path.display().to_string(),
                    })
                })
                .transpose()
                .map_err(ctx)?,
        };
        let ext = match &files.extrinsics {
            Some(p) => Some(extrinsics_from_file(p)?),
            None => a
                .get("extrinsics_w2c")
                .map(|e| matrices(e, t).map(|m| (m, format!("{} extrinsics_w2c", path.display()))))
                .transpose()
                .map_err(ctx)?,
        };
        assemble(rgb, depth, k, ext, files).map_err(ctx)
    }
}

#[cfg(test)]
mod file_tests {
    use super::*;

    #[test]
    fn natural_order() {
        let mut v = vec!["f10.png", "f2.png", "f1.png", "f02b.png", "a.png"];
        v.sort_by(|a, b| natural_cmp(a, b));
        assert_eq!(v, ["a.png", "f1.png", "f2.png", "f02b.png", "f10.png"]);
        assert!(natural_cmp("00010.png", "00009.png").is_gt());
    }

    #[test]
    fn euclidean_depth_becomes_z() {
        // A fronto-parallel plane at z = 2: its ray distance grows off-centre.
        let (h, w, k) = (3, 4, [2.0, 2.0, 1.5, 1.0]);
        let mut d: Vec<f32> = (0..h * w)
            .map(|i| {
                let (u, v) = ((i % w) as f64, (i / w) as f64);
                let (x, y) = ((u - k[2]) / k[0], (v - k[3]) / k[1]);
                (2.0 * (x * x + y * y + 1.0).sqrt()) as f32
            })
            .collect();
        euclidean_to_z(&mut d, 1, h, w, k);
        assert!(d.iter().all(|z| (z - 2.0).abs() < 1e-6), "{d:?}");
    }

    #[test]
    fn png16_depth_folder_at_depth_resolution_intrinsics() {
        // DA3-like output: depth and intrinsics at a lower resolution than the frames.
        let dir = std::env::temp_dir().join(format!("tc3r-clipfiles-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        for d in ["frames", "depth"] {
            std::fs::create_dir_all(dir.join(d)).unwrap();
        }
        for f in 0..2u8 {
            let px: Vec<u8> = (0..8 * 6 * 3)
                .map(|i| (i as u8).wrapping_mul(7).wrapping_add(f))
                .collect();
            tc3r_io::image::write_png(dir.join(format!("frames/{f}.png")), 8, 6, 3, &px).unwrap();
            let mm: Vec<u16> = (0..4 * 3).map(|i| 1000 + 100 * i as u16 + f as u16).collect();
            std::fs::write(
                dir.join(format!("depth/{f}.png")),
                tc3r_io::depth::encode_png16(4, 3, &mm).unwrap(),
            )
            .unwrap();
        }
        let k = Array::new(vec![4], ArrayData::F64(vec![4.0, 4.0, 2.0, 1.5])).unwrap();
        tc3r_io::write_npy(dir.join("k.npy"), &k).unwrap();
        let files = ClipFiles {
            depth: Some(dir.join("depth")),
            intrinsics: Some(dir.join("k.npy")),
            ..Default::default()
        };
        let c = Clip::from_frames_dir(dir.join("frames"), &files).unwrap();
        assert_eq!((c.frames, c.height, c.width), (2, 6, 8));
        assert_eq!(c.intrinsics, [8.0, 8.0, 4.0, 3.0]);
        // Nearest neighbour: model pixel (x, y) takes depth pixel (x / 2, y / 2).
        assert!((c.depth[8 * 6 + 5 * 8 + 7] - (1000.0 + 100.0 * 11.0 + 1.0) * 0.001).abs() < 1e-6);
        let w = c.warnings.join("\n");
        for want in [
            "depth resized from 4x3",
            "taken as being for the depth's 4x3",
            "assuming a static camera",
        ] {
            assert!(w.contains(want), "{want} not in {w}");
        }
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn extrinsics_3x4_get_the_last_row() {
        let a = Array {
            shape: vec![1, 3, 4],
            data: ArrayData::F64(vec![1.0, 0.0, 0.0, 5.0, 0.0, 1.0, 0.0, 6.0, 0.0, 0.0, 1.0, 7.0]),
        };
        let m = matrices(&a, 1).unwrap();
        assert_eq!(m[0][3], [0.0, 0.0, 0.0, 1.0]);
        assert_eq!(m[0][1][3], 6.0);
        assert!(matrices(&a, 2).is_err());
    }
}
