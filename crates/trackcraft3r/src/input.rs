//! A clip as the user gives it: frames, depth, intrinsics and extrinsics, validated on
//! construction so that nothing reaches the GPU before its inputs make sense.

use std::collections::BTreeMap;
use std::path::Path;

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
    pub frames: usize,
    pub height: usize,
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
                "intrinsics have shape {s:?}, expected (4,) fx fy cx cy, (3,3) or ({t},3,3)"
            )))
        }
    };
    Ok(res)
}

fn matrices(e: &Array, t: usize) -> Result<Vec<[[f64; 4]; 4]>, Error> {
    if e.shape != [t, 4, 4] {
        return Err(Error::Input(format!(
            "extrinsics have shape {:?}, expected ({t}, 4, 4)",
            e.shape
        )));
    }
    let v = e.to_f64()?;
    Ok((0..t)
        .map(|i| {
            let mut m = [[0.0; 4]; 4];
            for (r, row) in m.iter_mut().enumerate() {
                for (c, x) in row.iter_mut().enumerate() {
                    *x = v[i * 16 + r * 4 + c];
                }
            }
            m
        })
        .collect())
}
