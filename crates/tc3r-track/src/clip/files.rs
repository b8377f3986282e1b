//! Clips from files: a folder of frames, or an NPZ, with depth, intrinsics and extrinsics
//! from their own files ([`ClipFiles`]), brought to the frames' resolution.

use std::path::{Path, PathBuf};

use tc3r_io::npy::Array;

use super::npz::{frames_from_arrays, intrinsics_from, matrices, Frames};
use super::{Clip, ClipError, Extrinsics};

type Error = ClipError;

/// What the depth values measure.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default, serde::Serialize, serde::Deserialize)]
#[serde(into = "&'static str", try_from = "String")]
pub enum DepthConvention {
    /// Distance along the optical axis (z-depth; what the model expects, DA3 and ViPE write).
    #[default]
    Z,
    /// Distance from the camera centre along each pixel's ray; converted to z with the
    /// intrinsics: `z = d / sqrt(((u-cx)/fx)^2 + ((v-cy)/fy)^2 + 1)`.
    Euclidean,
}

impl DepthConvention {
    /// `"z"` or `"euclidean"` (what [`str::parse`] reads, among other spellings).
    pub fn as_str(self) -> &'static str {
        match self {
            DepthConvention::Z => "z",
            DepthConvention::Euclidean => "euclidean",
        }
    }
}

// As JSON, the name [`DepthConvention::as_str`] gives and [`str::parse`] reads: one spelling and one
// error for the command line, config.json and the batch manifest.
impl From<DepthConvention> for &'static str {
    fn from(m: DepthConvention) -> &'static str {
        m.as_str()
    }
}

impl TryFrom<String> for DepthConvention {
    type Error = Error;
    fn try_from(s: String) -> Result<Self, Self::Error> {
        s.parse()
    }
}

impl std::str::FromStr for DepthConvention {
    type Err = Error;
    fn from_str(s: &str) -> Result<Self, Error> {
        match s.to_ascii_lowercase().as_str() {
            "z" | "z-depth" | "zdepth" | "planar" => Ok(DepthConvention::Z),
            "euclidean" | "ray" | "distance" | "range" => Ok(DepthConvention::Euclidean),
            _ => Err(Error::Convention {
                what: "depth",
                given: s.into(),
                expected: "z or euclidean",
            }),
        }
    }
}

/// Where a clip's depth and cameras come from when they are not in an NPZ, and how to read
/// them (see [`Clip::from_frames_dir`], [`Clip::from_npz_with`]).
///
/// As JSON (a batch manifest line's file keys) it reads and writes `depth`, `intrinsics`,
/// `extrinsics_file` (the [`ClipFiles::extrinsics`] path), `extrinsics` (the
/// [`ClipFiles::convention`]: `w2c`/`c2w`), `depth_convention` (`z`/`euclidean`) and
/// `depth_scale` (a positive number); missing keys take the defaults.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ClipFiles {
    /// Depth: `.npy`/`.npz` (T, H, W), or a folder of per-frame `.exr` (channel `Z`, else
    /// `Y`, else the first) or 16-bit `.png` (times [`ClipFiles::depth_scale`]), sorted by name.
    #[serde(serialize_with = "serialize_opt_path")]
    pub depth: Option<PathBuf>,
    /// Intrinsics: `.npy`/`.npz` (4,) fx fy cx cy, (T, 4), (3, 3) or (T, 3, 3); or `.json`
    /// `{"fx", "fy", "cx", "cy"}` or a 3x3 list (also under `"K"`), optionally with the
    /// `"width"`/`"height"` they refer to (then scaled to the images).
    #[serde(serialize_with = "serialize_opt_path")]
    pub intrinsics: Option<PathBuf>,
    /// Extrinsics: `.npy`/`.npz` (T, 4, 4) or (T, 3, 4), in [`ClipFiles::convention`].
    /// Without them the camera is taken as static (identity), with a warning.
    #[serde(rename = "extrinsics_file", serialize_with = "serialize_opt_path")]
    pub extrinsics: Option<PathBuf>,
    /// Which way the extrinsics map (DA3: w2c, ViPE: c2w).
    #[serde(rename = "extrinsics")]
    pub convention: Extrinsics,
    /// z-depth or distance along the ray.
    pub depth_convention: DepthConvention,
    /// Metres per unit of 16-bit PNG depth (default 0.001: millimetres).
    #[serde(deserialize_with = "positive_scale")]
    pub depth_scale: f64,
}

/// A path as JSON text, lossily where it is not UTF-8 (as `Path::display` shows it), so
/// that serializing never fails.
pub fn serialize_path<S: serde::Serializer>(p: &Path, s: S) -> Result<S::Ok, S::Error> {
    s.serialize_str(&p.to_string_lossy())
}

fn serialize_opt_path<S: serde::Serializer>(p: &Option<PathBuf>, s: S) -> Result<S::Ok, S::Error> {
    match p {
        Some(p) => s.serialize_some(&p.to_string_lossy()),
        None => s.serialize_none(),
    }
}

/// A depth scale must be a positive, finite number of metres per unit.
fn positive_scale<'de, D: serde::Deserializer<'de>>(d: D) -> Result<f64, D::Error> {
    let x = <f64 as serde::Deserialize>::deserialize(d)?;
    if x.is_finite() && x > 0.0 {
        Ok(x)
    } else {
        Err(serde::de::Error::custom(format!(
            "must be a positive number of metres per unit, got {x}"
        )))
    }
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
    let rd = std::fs::read_dir(dir).map_err(|e| Error::Files(format!("cannot read folder {}: {e}", dir.display())))?;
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
        Err(Error::Files(format!("{what} {} does not exist", p.display())))
    }
}

/// Read a frame folder: PNG/JPEG files sorted by name, all the same size.
pub(crate) fn frames_from_dir(dir: &Path) -> Result<Frames, Error> {
    check_exists(dir, "frame folder")?;
    let files = list_files(dir, &IMAGE_EXTS)?;
    if files.is_empty() {
        return Err(Error::Files(format!(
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
            return Err(Error::Files(format!(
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
            Err(Error::Files(format!(
                "{}: no array named {keys:?} for the {what} (found: {:?})",
                path.display(),
                a.keys().collect::<Vec<_>>()
            )))
        }
        _ => Err(Error::Files(format!(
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
            return Err(Error::Files(format!(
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
                return Err(Error::Files(format!(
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
            return Err(Error::Files(format!(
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
        .map_err(|e| Error::Files(format!("cannot read intrinsics {}: {e}", path.display())))?;
    let j = tc3r_io::camera::parse_intrinsics_json(&text)
        .map_err(|e| Error::Files(format!("intrinsics {}: {e}", path.display())))?;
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
        k: intrinsics_from(&a, t).map_err(|e| e.in_file(path))?,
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
    let m = matrices(&a, n).map_err(|e| e.in_file(path))?;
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
    rgb: Frames,
    depth: Option<Depth>,
    k: Option<Intrinsics>,
    ext: Option<Cameras>,
    files: &ClipFiles,
) -> Result<Clip, Error> {
    let (rgb, t, h, w) = rgb;
    let mut warnings = Vec::new();
    let depth = depth.ok_or_else(|| {
        Error::Files(
            "no depth given: pass a depth file (--depth: a (T,H,W) .npy, or a folder of per-frame .exr / 16-bit .png)"
                .into(),
        )
    })?;
    if depth.frames != t {
        return Err(Error::Files(format!(
            "{} images but {} depth maps in {}: give one depth map per frame (same order)",
            t, depth.frames, depth.source
        )));
    }
    let (dh, dw) = (depth.height, depth.width);
    let mut data = depth.data;
    if (dh, dw) != (h, w) {
        if dh == 0 || dw == 0 || aspect_mismatch((dh, dw), (h, w)) > 0.01 {
            return Err(Error::Files(format!(
                "depth {} is {dw}x{dh} but the images are {w}x{h}: the aspect ratios differ ({:.3} vs {:.3}), so depth cannot be resized onto the images; give depth for the same view (same crop) as the frames",
                depth.source,
                dw as f64 / dh.max(1) as f64,
                w as f64 / h as f64
            )));
        }
        let plan = crate::resize::plan(dh, dw, h, w, crate::resize::ResizeMode::Stretch);
        data = crate::resize::resize_depth(&data, t, &plan);
        warnings.push(format!(
            "depth resized from {dw}x{dh} to the images' {w}x{h} (nearest neighbour)"
        ));
    }
    let k = k.ok_or_else(|| {
        Error::Files("no intrinsics given: pass --intrinsics (a .json with fx, fy, cx, cy, or a .npy)".into())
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
                return Err(Error::Files(format!(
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
            return Err(Error::Files(format!(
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
        Self::from_frames_with(frames_from_dir(dir.as_ref())?, files)
    }

    /// A clip from a video file: the frames `video` selects (see [`tc3r_io::video`]: H.264
    /// in MP4 natively, other codecs through ffmpeg; display order, rotation applied), with
    /// depth, intrinsics and extrinsics from files as in [`Clip::from_frames_dir`], one per
    /// selected frame.
    pub fn from_video(
        path: impl AsRef<Path>,
        video: &tc3r_io::video::VideoOptions,
        files: &ClipFiles,
    ) -> Result<Clip, Error> {
        let (rgb, [t, h, w, _]) = tc3r_io::video::read_video(path, video).map_err(tc3r_io::IoError::from)?;
        Self::from_frames_with((rgb, t, h, w), files)
    }

    fn from_frames_with(rgb: Frames, files: &ClipFiles) -> Result<Clip, Error> {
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
        let ctx = |e: Error| e.in_file(path);
        let rgb = frames_from_arrays(&a).map_err(ctx)?;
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
mod tests {
    use super::*;
    use tc3r_io::npy::ArrayData;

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
