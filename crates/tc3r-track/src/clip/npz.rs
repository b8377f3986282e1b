//! Clips from named arrays: the official input NPZ layouts.

use std::collections::BTreeMap;
use std::path::Path;

use tc3r_io::npy::{Array, ArrayData};

use super::{Clip, ClipError, Extrinsics};

type Error = ClipError;

/// Frames (T, H, W, 3) uint8 with T, H, W.
pub(crate) type Frames = (Vec<u8>, usize, usize, usize);

impl Clip {
    /// Read the official input NPZ layouts: `rgb` (T,H,W,3) uint8 or `images_jpeg_bytes`
    /// (object array of JPEG bytes), with `depth_map` (T,H,W), `fx_fy_cx_cy` (4,) or
    /// intrinsics (3,3)/(T,3,3), `extrinsics_w2c` (T,4,4).
    pub fn from_npz(path: impl AsRef<Path>) -> Result<Clip, Error> {
        let path = path.as_ref();
        let arrays = tc3r_io::npz::read_npz(path)?;
        Self::from_arrays(&arrays, Extrinsics::WorldToCamera).map_err(|e| e.in_file(path))
    }

    /// Build from named arrays (the NPZ layouts of [`Clip::from_npz`]).
    pub fn from_arrays(a: &BTreeMap<String, Array>, convention: Extrinsics) -> Result<Clip, Error> {
        let need = |k: &str| {
            a.get(k).ok_or_else(|| Error::MissingArray {
                name: k.into(),
                found: a.keys().cloned().collect(),
            })
        };
        let (rgb, t, h, w) = frames_from_arrays(a)?;
        let depth = need("depth_map")?;
        if depth.shape.len() != 3 || depth.shape[0] != t {
            return Err(shape("depth_map", &depth.shape, format!("({t}, H, W)")));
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

impl Clip {
    /// The clip as the arrays of the input NPZ that TrackCraft3R's official
    /// `scripts/build_user_npz.py` writes, by name: `rgb` (T, H, W, 3) uint8 (the script stores
    /// JPEG bytes instead), `depth_map` (T, H, W), `fx_fy_cx_cy` (4,) and `extrinsics_w2c`
    /// (T, 4, 4), all f32 as the script stores them. [`Clip::from_arrays`] reads them back;
    /// for a clip whose cameras are f32 values (DA3's) the round trip is exact.
    pub fn to_arrays(&self) -> Vec<(&'static str, Array)> {
        let (t, h, w) = (self.frames, self.height, self.width);
        let f32s =
            |v: Vec<f32>, shape: Vec<usize>| Array::new(shape, ArrayData::F32(v)).expect("sizes match by construction");
        vec![
            (
                "rgb",
                Array::new(vec![t, h, w, 3], ArrayData::U8(self.rgb.clone())).expect("sizes match by construction"),
            ),
            ("depth_map", f32s(self.depth.clone(), vec![t, h, w])),
            (
                "fx_fy_cx_cy",
                f32s(self.intrinsics.iter().map(|&v| v as f32).collect(), vec![4]),
            ),
            (
                "extrinsics_w2c",
                f32s(
                    self.w2c.iter().flatten().flatten().map(|&v| v as f32).collect(),
                    vec![t, 4, 4],
                ),
            ),
        ]
    }
}

fn shape(name: &str, shape: &[usize], expected: impl Into<String>) -> Error {
    Error::Shape {
        name: name.into(),
        shape: shape.to_vec(),
        expected: expected.into(),
    }
}

/// The frames of an NPZ layout: `rgb` (T, H, W, 3), else `images_jpeg_bytes`.
pub(crate) fn frames_from_arrays(a: &BTreeMap<String, Array>) -> Result<Frames, Error> {
    if let Some(r) = a.get("rgb") {
        frames_from_rgb(r)
    } else if let Some(j) = a.get("images_jpeg_bytes") {
        frames_from_jpegs(j)
    } else {
        Err(Error::Files(
            "needs `rgb` (T,H,W,3) uint8 or `images_jpeg_bytes`".into(),
        ))
    }
}

fn frames_from_rgb(r: &Array) -> Result<Frames, Error> {
    if r.shape.len() != 4 || r.shape[3] != 3 {
        return Err(shape("rgb", &r.shape, "(T, H, W, 3)"));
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

fn frames_from_jpegs(j: &Array) -> Result<Frames, Error> {
    let ArrayData::Bytes(imgs) = &j.data else {
        return Err(Error::Files(
            "images_jpeg_bytes must be an object array of JPEG bytes".into(),
        ));
    };
    let (rgb, [t, h, w, _]) = decode_jpeg_frames(imgs)?;
    Ok((rgb, t, h, w))
}

/// Decode the frames of an `images_jpeg_bytes` object array (JPEG or PNG bytes, one per
/// frame) into (T, H, W, 3) uint8, with that shape. Every frame must have frame 0's size;
/// errors name the frame.
pub fn decode_jpeg_frames(items: &[Vec<u8>]) -> Result<(Vec<u8>, [usize; 4]), Error> {
    let mut out = Vec::new();
    let (mut h, mut w) = (0, 0);
    for (i, b) in items.iter().enumerate() {
        let img = tc3r_io::image::decode_rgb8(b).map_err(|e| match e {
            tc3r_io::IoError::Image(m) => tc3r_io::IoError::Image(format!("images_jpeg_bytes frame {i}: {m}")),
            e => e,
        })?;
        let (ih, iw) = (img.height as usize, img.width as usize);
        if i == 0 {
            (h, w) = (ih, iw);
        } else if (ih, iw) != (h, w) {
            return Err(Error::Files(format!(
                "images_jpeg_bytes frame {i} is {iw}x{ih}, frame 0 is {w}x{h}"
            )));
        }
        out.extend_from_slice(&img.data);
    }
    Ok((out, [items.len(), h, w, 3]))
}

/// fx, fy, cx, cy from an intrinsics array of a clip of `t` frames: (4,) fx fy cx cy, (T, 4),
/// (3, 3) or (T, 3, 3); per-frame intrinsics must all be the same.
pub fn intrinsics_from(k: &Array, t: usize) -> Result<[f64; 4], Error> {
    let v = k.to_f64()?;
    let one = |m: &[f64]| [m[0], m[4], m[2], m[5]];
    let per_frame = |width: usize, pick: &dyn Fn(&[f64]) -> [f64; 4]| -> Result<[f64; 4], Error> {
        let first = pick(&v[..width]);
        for f in 1..t {
            let kf = pick(&v[f * width..(f + 1) * width]);
            if kf
                .iter()
                .zip(first)
                .any(|(a, b)| (a - b).abs() > 1e-6 * b.abs().max(1.0))
            {
                return Err(Error::Files(format!(
                    "intrinsics change at frame {f} ({kf:?} vs {first:?}); per-frame intrinsics that vary are not supported"
                )));
            }
        }
        Ok(first)
    };
    match k.shape.as_slice() {
        [4] => Ok([v[0], v[1], v[2], v[3]]),
        [3, 3] => Ok(one(&v)),
        [n, 4] if *n == t && t > 0 => per_frame(4, &|m| [m[0], m[1], m[2], m[3]]),
        [n, 3, 3] if *n == t && t > 0 => per_frame(9, &one),
        s => Err(shape(
            "intrinsics",
            s,
            format!("(4,) fx fy cx cy, ({t},4), (3,3) or ({t},3,3)"),
        )),
    }
}

/// One world-to-camera (or camera-to-world, as given) matrix per frame from an extrinsics
/// array of a clip of `t` frames: (T, 4, 4), or (T, 3, 4) `[R | t]` rows.
pub fn matrices(e: &Array, t: usize) -> Result<Vec<[[f64; 4]; 4]>, Error> {
    // (T, 3, 4) [R | t] rows (what DA3 writes) get the [0, 0, 0, 1] row appended.
    let rows = match e.shape.as_slice() {
        [n, 4, 4] if *n == t => 4,
        [n, 3, 4] if *n == t => 3,
        s => {
            return Err(shape(
                "extrinsics",
                s,
                format!("({t}, 4, 4) or ({t}, 3, 4): one matrix per frame"),
            ))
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
