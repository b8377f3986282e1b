//! From frames to depth and cameras with Depth Anything 3, as TrackCraft3R's official scripts
//! do it (docs/da3.md §10):
//!
//! - [`prepare_views`]: the frames through DA3's input processor ([`crate::da3_input`]) into
//!   the network input;
//! - [`official_outputs`]: a prediction at the processing size turned into what
//!   `scripts/preprocess_da3.py` writes: `depth.npy` (T, H, W) z-depth at the original
//!   resolution, resized as `scipy.ndimage.zoom(order=1)` does ([`zoom_linear`], bit for bit),
//!   `extrinsics.npy` (T, 4, 4) world-to-camera (the (T, 3, 4) padded with `[0, 0, 0, 1]`, not
//!   normalized), `intrinsics.npy` (T, 3, 3) rescaled to the original resolution; plus the
//!   confidence (T, H, W), resized like the depth (the script writes none);
//! - [`user_clip`]: those arrays and the frames as the tracker's [`Clip`], as
//!   `scripts/build_user_npz.py` builds its NPZ: intrinsics of frame 0 as `fx_fy_cx_cy`,
//!   extrinsics normalized to frame 0 (`w2c_t · w2c_0⁻¹` in f64, stored as f32), z-depth as is.

use glam::DMat4;
use tc3r_model::da3::{Da3Error, Da3Input, Da3Output};

use crate::clip::{Clip, ClipError, Extrinsics};
use crate::da3_input::{self, CubicFlavor, Da3InputError, ProcessResMethod};

/// Errors of turning frames and predictions into the official geometry files.
#[derive(Debug, thiserror::Error)]
pub enum GeometryError {
    /// The frames could not be processed (size, length, a frame too small for the patch grid).
    #[error("frame {frame}: {source}")]
    Frame {
        frame: usize,
        #[source]
        source: Da3InputError,
    },
    /// No frames were given.
    #[error("DA3 geometry: no frames (at least one is needed)")]
    NoFrames,
    /// The model predicts no cameras (DA3MONO / DA3METRIC): the official files need them.
    #[error("DA3 geometry: the model `{model}` predicts no cameras; extrinsics.npy and intrinsics.npy need an any-view (da3-small/base/large/giant) or the nested model")]
    NoCameras { model: String },
    /// A buffer does not have the size its shape says.
    #[error("DA3 geometry: `{name}` holds {len} values, {expected} expected for shape {shape:?}")]
    Shape {
        name: &'static str,
        len: usize,
        expected: usize,
        shape: Vec<usize>,
    },
    /// The network input could not be built.
    #[error(transparent)]
    Da3(#[from] Da3Error),
}

/// Depth, confidence and cameras at the original resolution: the arrays of
/// `preprocess_da3.py` (+ the confidence).
#[derive(Clone, Debug, PartialEq)]
pub struct Da3Geometry {
    /// T
    pub frames: usize,
    /// Original height H.
    pub height: usize,
    /// Original width W.
    pub width: usize,
    /// The processing size DA3 ran at (H', W').
    pub process_size: (usize, usize),
    /// (T, H, W) z-depth (`depth.npy`).
    pub depth: Vec<f32>,
    /// (T, H, W) DA3's depth confidence (`conf.npy`), when the model gives one.
    pub confidence: Option<Vec<f32>>,
    /// (T, 4, 4) world-to-camera (`extrinsics.npy`).
    pub extrinsics_w2c: Vec<[[f32; 4]; 4]>,
    /// (T, 3, 3) pinhole intrinsics at the original resolution (`intrinsics.npy`).
    pub intrinsics: Vec<[[f32; 3]; 3]>,
}

/// The frames (T, H, W, 3) RGB uint8 through DA3's input processor at `process_res`
/// (`upper_bound_resize`, as `preprocess_da3.py` calls it): the network input. Frames of one
/// video share their size, so they share the processed size.
pub fn prepare_views(
    rgb: &[u8],
    frames: usize,
    height: usize,
    width: usize,
    process_res: usize,
    cubic: CubicFlavor,
) -> Result<Da3Input, GeometryError> {
    if frames == 0 {
        return Err(GeometryError::NoFrames);
    }
    let per = height.checked_mul(width).and_then(|n| n.checked_mul(3));
    let expected = per.and_then(|p| p.checked_mul(frames));
    if expected != Some(rgb.len()) {
        return Err(GeometryError::Shape {
            name: "rgb",
            len: rgb.len(),
            expected: expected.unwrap_or(usize::MAX),
            shape: vec![frames, height, width, 3],
        });
    }
    let per = per.unwrap_or(0);
    let mut pixels = Vec::new();
    let mut size = (0, 0);
    for t in 0..frames {
        let frame = &rgb[t * per..(t + 1) * per];
        let (img, plan) =
            da3_input::resize_frame(frame, height, width, process_res, ProcessResMethod::default(), cubic)
                .map_err(|source| GeometryError::Frame { frame: t, source })?;
        size = (plan.h, plan.w);
        pixels.extend(da3_input::normalize(&img, plan.h, plan.w));
    }
    Ok(Da3Input::new(size.0, size.1, pixels)?)
}

/// `scipy.ndimage.zoom`'s output length of an axis of `n` for a zoom `factor`:
/// `int(round(n * factor))` (Python's round, half to even).
pub fn zoom_len(n: usize, factor: f64) -> usize {
    (n as f64 * factor).round_ties_even().max(0.0) as usize
}

/// Per output index along one axis: the two source indices and their weights, as
/// `scipy.ndimage.zoom(order=1, mode="constant", grid_mode=False)` forms them. `None` for an
/// output whose source coordinate falls outside `[0, n_in - 1]` (scipy writes `cval` = 0).
fn zoom_axis(n_in: usize, n_out: usize) -> Vec<Option<(usize, usize, f64, f64)>> {
    // zoom = (n_in - 1) / (n_out - 1) in f64 (1 when n_out == 1).
    let zoom = if n_out > 1 {
        (n_in as f64 - 1.0) / (n_out as f64 - 1.0)
    } else {
        1.0
    };
    let last = n_in as f64 - 1.0;
    (0..n_out)
        .map(|k| {
            let cc = k as f64 * zoom;
            if cc > last {
                return None; // map_coordinate's constant mode: outside
            }
            let fl = cc.floor();
            let start = fl as usize;
            // Taps past the end are mirrored (the constant mode's spline boundary); they only
            // ever carry a zero weight here, but read a valid pixel.
            let mirror = |i: usize| {
                if n_in <= 1 {
                    0
                } else if i >= n_in {
                    2 * (n_in - 1) - i
                } else {
                    i
                }
            };
            // get_spline_interpolation_weights(order 1): w0 = 1 - frac, w1 = 1 - w0.
            let w0 = 1.0 - (cc - fl);
            let w1 = 1.0 - w0;
            Some((mirror(start), mirror(start + 1), w0, w1))
        })
        .collect()
}

/// `scipy.ndimage.zoom(src, (out_h / in_h, out_w / in_w), order=1)` of an (in_h, in_w) f32
/// map to (out_h, out_w), bit for bit: corners aligned (output pixel `o` samples input
/// coordinate `o (n_in - 1) / (n_out - 1)`, formed in f64), the four taps summed in f64 as
/// `((v00 w0y) w0x) + ((v01 w0y) w1x) + ((v10 w1y) w0x) + ((v11 w1y) w1x)`, cast to f32.
pub fn zoom_linear(src: &[f32], in_h: usize, in_w: usize, out_h: usize, out_w: usize) -> Vec<f32> {
    assert_eq!(src.len(), in_h * in_w, "zoom_linear: source of {in_h} x {in_w}");
    let rows = zoom_axis(in_h, out_h);
    let cols = zoom_axis(in_w, out_w);
    let mut out = Vec::with_capacity(out_h * out_w);
    for r in &rows {
        for c in &cols {
            let v = match (r, c) {
                (Some((y0, y1, wy0, wy1)), Some((x0, x1, wx0, wx1))) => {
                    let px = |y: usize, x: usize| src[y * in_w + x] as f64;
                    let mut t = 0.0f64;
                    t += px(*y0, *x0) * wy0 * wx0;
                    t += px(*y0, *x1) * wy0 * wx1;
                    t += px(*y1, *x0) * wy1 * wx0;
                    t += px(*y1, *x1) * wy1 * wx1;
                    t as f32
                }
                _ => 0.0,
            };
            out.push(v);
        }
    }
    out
}

/// Resize every (H', W') plane of a (T, H', W') stack to (H, W) as `preprocess_da3.py` does:
/// [`zoom_linear`] with the zoom `(H / H', W / W')`, or unchanged when the sizes agree.
fn resize_planes(v: &[f32], t: usize, (hp, wp): (usize, usize), (h, w): (usize, usize)) -> Vec<f32> {
    if (hp, wp) == (h, w) {
        return v.to_vec();
    }
    let (oh, ow) = (zoom_len(hp, h as f64 / hp as f64), zoom_len(wp, w as f64 / wp as f64));
    let plane = hp * wp;
    (0..t)
        .flat_map(|i| zoom_linear(&v[i * plane..(i + 1) * plane], hp, wp, oh, ow))
        .collect()
}

/// A prediction at the processing size as `preprocess_da3.py` writes it for frames of
/// `height x width` (see the module docs). Fails for a model without cameras.
pub fn official_outputs(
    out: &Da3Output,
    model: &str,
    height: usize,
    width: usize,
) -> Result<Da3Geometry, GeometryError> {
    let (t, hp, wp) = (out.views, out.height, out.width);
    let cameras = out
        .cameras
        .as_ref()
        .ok_or_else(|| GeometryError::NoCameras { model: model.into() })?;
    let n = t * hp * wp;
    for (name, v) in [("depth", Some(&out.depth)), ("depth_conf", out.depth_conf.as_ref())] {
        if let Some(v) = v {
            if v.len() != n {
                return Err(GeometryError::Shape {
                    name,
                    len: v.len(),
                    expected: n,
                    shape: vec![t, hp, wp],
                });
            }
        }
    }
    if cameras.len() != t {
        return Err(GeometryError::Shape {
            name: "cameras",
            len: cameras.len(),
            expected: t,
            shape: vec![t],
        });
    }
    let depth = resize_planes(&out.depth, t, (hp, wp), (height, width));
    let confidence = out
        .depth_conf
        .as_ref()
        .map(|c| resize_planes(c, t, (hp, wp), (height, width)));
    let extrinsics_w2c = cameras
        .iter()
        .map(|c| {
            let mut m = [[0f32; 4]; 4];
            for (r, row) in c.extrinsics.iter().enumerate() {
                m[r] = *row;
            }
            m[3][3] = 1.0;
            m
        })
        .collect();
    // numpy: the f32 array times a Python float, computed in f32.
    let (sx, sy) = ((width as f64 / wp as f64) as f32, (height as f64 / hp as f64) as f32);
    let intrinsics = cameras
        .iter()
        .map(|c| {
            let mut k = c.intrinsics;
            k[0][0] *= sx;
            k[1][1] *= sy;
            k[0][2] *= sx;
            k[1][2] *= sy;
            k
        })
        .collect();
    Ok(Da3Geometry {
        frames: t,
        height,
        width,
        process_size: (hp, wp),
        depth,
        confidence,
        extrinsics_w2c,
        intrinsics,
    })
}

/// The frames of `path`: a folder of PNG/JPEG images (sorted by name, numbers compared as
/// numbers; `preprocess_da3.py` sorts by plain name, the same order for zero-padded names), a
/// video (every frame, in display order), or a clip NPZ (`rgb` (T, H, W, 3) uint8 or
/// `images_jpeg_bytes`). Returns (rgb, T, H, W).
pub fn read_frames(path: &std::path::Path) -> Result<(Vec<u8>, usize, usize, usize), ClipError> {
    read_frames_with(path, &tc3r_io::video::VideoOptions::default())
}

/// [`read_frames`], the frames chosen by `select`: a video's by its decoder (frame rate,
/// start, stride, count: [`tc3r_io::video::VideoOptions`]), a folder's or NPZ's the same way
/// but for the frame rate, which only a video has (asking for one is an error).
pub fn read_frames_with(
    path: &std::path::Path,
    select: &tc3r_io::video::VideoOptions,
) -> Result<(Vec<u8>, usize, usize, usize), ClipError> {
    if tc3r_io::video::is_video_path(path) && path.is_file() {
        let (rgb, [t, h, w, _]) = tc3r_io::video::read_video(path, select).map_err(tc3r_io::IoError::from)?;
        return Ok((rgb, t, h, w));
    }
    if select.fps.is_some() {
        return Err(ClipError::Files(format!(
            "{}: a frame rate selects frames of a video; a folder or NPZ has none",
            path.display()
        )));
    }
    crate::clip::check_selection(select.max_frames, select.stride)?;
    let (rgb, t, h, w) = read_all_frames(path)?;
    let idx: Vec<usize> = (select.start..t)
        .step_by(select.stride.max(1))
        .take(select.max_frames.unwrap_or(usize::MAX))
        .collect();
    if idx.is_empty() {
        return Err(ClipError::Files(format!(
            "{}: the selection (start {}, stride {}) leaves none of its {t} frames",
            path.display(),
            select.start,
            select.stride
        )));
    }
    if idx.len() == t {
        return Ok((rgb, t, h, w));
    }
    let n = h * w * 3;
    let kept = idx
        .iter()
        .flat_map(|&f| rgb[f * n..(f + 1) * n].iter().copied())
        .collect();
    Ok((kept, idx.len(), h, w))
}

fn read_all_frames(path: &std::path::Path) -> Result<(Vec<u8>, usize, usize, usize), ClipError> {
    if path.is_dir() {
        crate::clip::files::frames_from_dir(path)
    } else {
        let arrays = tc3r_io::npz::read_npz(path).map_err(ClipError::from)?;
        crate::clip::npz::frames_from_arrays(&arrays).map_err(|e| e.in_file(path))
    }
}

/// Frame-0 normalization of `build_user_npz.py`: `w2c_t · w2c_0⁻¹` in f64, stored as f32.
pub fn normalize_to_frame0(w2c: &[[[f32; 4]; 4]]) -> Vec<[[f64; 4]; 4]> {
    let m = |a: &[[f32; 4]; 4]| {
        let rows: [[f64; 4]; 4] = std::array::from_fn(|r| std::array::from_fn(|c| a[r][c] as f64));
        crate::clip::camera::mat4(&rows)
    };
    let Some(first) = w2c.first() else {
        return Vec::new();
    };
    let inv0: DMat4 = m(first).inverse();
    w2c.iter()
        .map(|e| {
            let p = crate::clip::camera::rows(&(m(e) * inv0));
            p.map(|row| row.map(|v| v as f32 as f64))
        })
        .collect()
}

/// The tracker's clip from the frames and their geometry, as `build_user_npz.py` builds its
/// NPZ: `fx_fy_cx_cy` from frame 0's intrinsics (DA3's per-frame K differ by sub-pixel
/// amounts; the script keeps frame 0's), extrinsics normalized to frame 0, the z-depth as it
/// is (the script's default `--depth_convention z`). The frames must be at the geometry's
/// (original) resolution, as the script requires. (The script stores the frames as JPEG at
/// quality 95; the clip keeps them exact.)
pub fn user_clip(rgb: Vec<u8>, geometry: &Da3Geometry) -> Result<Clip, ClipError> {
    let g = geometry;
    let k = g.intrinsics.first().copied().unwrap_or_default();
    let fx_fy_cx_cy = [k[0][0] as f64, k[1][1] as f64, k[0][2] as f64, k[1][2] as f64];
    let w2c = normalize_to_frame0(&g.extrinsics_w2c);
    Clip::new(
        rgb,
        [g.frames, g.height, g.width],
        g.depth.clone(),
        fx_fy_cx_cy,
        w2c,
        Extrinsics::WorldToCamera,
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn zoom_identity_and_corners() {
        let src: Vec<f32> = (0..12).map(|v| v as f32).collect();
        assert_eq!(zoom_linear(&src, 3, 4, 3, 4), src);
        // Corners aligned: the output's corners are the input's.
        let out = zoom_linear(&src, 3, 4, 5, 7);
        assert_eq!(out[0], 0.0);
        assert_eq!(out[6], 3.0);
        assert_eq!(out[28], 8.0);
        assert_eq!(out[34], 11.0);
        // The centre of a linear ramp is its mean.
        assert_eq!(out[2 * 7 + 3], 5.5);
    }

    #[test]
    fn zoom_lengths_round_like_python() {
        assert_eq!(zoom_len(56, 41.0 / 56.0), 41);
        assert_eq!(zoom_len(280, 1080.0 / 280.0), 1080);
        assert_eq!(zoom_len(1, 2.5), 2); // half to even
    }

    #[test]
    fn frame0_normalization_makes_frame0_identity() {
        let a = [
            [0.0, -1.0, 0.0, 1.0],
            [1.0, 0.0, 0.0, 2.0],
            [0.0, 0.0, 1.0, 3.0],
            [0.0, 0.0, 0.0, 1.0],
        ];
        let b = [
            [1.0, 0.0, 0.0, 0.5],
            [0.0, 1.0, 0.0, 0.0],
            [0.0, 0.0, 1.0, 0.0],
            [0.0, 0.0, 0.0, 1.0],
        ];
        let n = normalize_to_frame0(&[a, b]);
        for (r, row) in n[0].iter().enumerate() {
            for (c, &x) in row.iter().enumerate() {
                assert_eq!(x, if r == c { 1.0 } else { 0.0 });
            }
        }
        // b · a⁻¹ maps a's camera centre's world point to b's camera frame: check one entry.
        assert_eq!(n[1][3], [0.0, 0.0, 0.0, 1.0]);
    }

    #[test]
    fn no_frames_is_an_error() {
        assert!(matches!(
            prepare_views(&[], 0, 4, 4, 504, CubicFlavor::OpenCv),
            Err(GeometryError::NoFrames)
        ));
        assert!(matches!(
            prepare_views(&[0; 5], 1, 4, 4, 504, CubicFlavor::OpenCv),
            Err(GeometryError::Shape { name: "rgb", .. })
        ));
    }
}
