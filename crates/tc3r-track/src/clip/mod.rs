//! The clip: frames, depth, intrinsics and extrinsics, validated on construction so that
//! nothing reaches the GPU before its inputs make sense.
//!
//! [`Clip::validate`] is the one check of a clip's invariants (sizes, focal lengths, rigid
//! extrinsics); every constructor and every tracking entry point ([`crate::track_clip`],
//! [`crate::track_video`], [`crate::preprocess::pointmap`]) calls it once. The loaders
//! ([`Clip::from_npz`], [`Clip::from_arrays`], [`Clip::from_frames_dir`],
//! [`Clip::from_npz_with`]) live in [`npz`] and [`files`], the camera maths in [`camera`].

pub mod camera;
pub mod files;
pub mod npz;

use std::path::PathBuf;

pub use files::{ClipFiles, DepthConvention};

/// Errors of building or checking a clip; each names the field or array and its shape.
#[derive(Debug, thiserror::Error)]
pub enum ClipError {
    /// A clip without frames or pixels.
    #[error("empty clip: {frames} frames of {height}x{width}")]
    Empty { frames: usize, height: usize, width: usize },
    /// A buffer whose length does not match the clip's (frames, height, width).
    #[error("{field} holds {len} values, expected {} = {shape:?} ({}){}", .shape.iter().product::<usize>(), axes(.field), hint(.field))]
    BufferLength {
        field: &'static str,
        len: usize,
        shape: Vec<usize>,
    },
    /// Not one extrinsics matrix per frame.
    #[error("{len} extrinsics for {frames} frames: give one 4x4 matrix per frame")]
    ExtrinsicsCount { len: usize, frames: usize },
    /// Focal lengths that are not positive and finite.
    #[error("intrinsics fx={fx}, fy={fy} must be positive focal lengths in pixels")]
    Focal { fx: f64, fy: f64 },
    /// A principal point outside the image (intrinsics for another resolution).
    #[error("principal point ({cx}, {cy}) lies outside the {width}x{height} image: are the intrinsics for another resolution? scale them to the images")]
    PrincipalPoint {
        cx: f64,
        cy: f64,
        width: usize,
        height: usize,
    },
    /// Extrinsics of a frame that are not a rotation plus a translation.
    #[error("extrinsics of frame {frame} are not a rigid transform: {reason}")]
    NotRigid { frame: usize, reason: String },
    /// Every depth pixel is NaN, infinite or non-positive.
    #[error("no valid depth pixel in the clip")]
    NoValidDepth,
    /// A named array of a clip file with an unusable shape.
    #[error("{name} has shape {shape:?}, expected {expected}")]
    Shape {
        name: String,
        shape: Vec<usize>,
        expected: String,
    },
    /// A named array that the layout needs is absent.
    #[error("missing array `{name}` (found: {found:?})")]
    MissingArray { name: String, found: Vec<String> },
    /// A convention name that is not known.
    #[error("{what} convention `{given}`: use {expected}")]
    Convention {
        what: &'static str,
        given: String,
        expected: &'static str,
    },
    /// Clip files that do not fit together (counts, resolutions, missing parts), with what to
    /// do about it.
    #[error("{0}")]
    Files(String),
    /// A frame selection ([`Clip::select_frames`]) with a zero count or step.
    #[error("{what} must be at least 1")]
    Selection { what: &'static str },
    /// An error inside the clip file `path`.
    #[error("{}: {source}", .path.display())]
    InFile {
        path: PathBuf,
        #[source]
        source: Box<ClipError>,
    },
    /// Reading arrays or images.
    #[error(transparent)]
    Io(#[from] tc3r_io::IoError),
}

fn axes(field: &str) -> &'static str {
    match field {
        "rgb" => "frames, height, width, RGB",
        _ => "frames, height, width",
    }
}

fn hint(field: &str) -> &'static str {
    match field {
        "depth" => ": give depth at the image resolution (resize it first)",
        _ => "",
    }
}

impl ClipError {
    /// This error as happening in the file `path` (unless its message already names it).
    pub fn in_file(self, path: &std::path::Path) -> ClipError {
        match self {
            ClipError::Io(_) | ClipError::InFile { .. } => self,
            e if e.to_string().contains(&path.display().to_string()) => e,
            e => ClipError::InFile {
                path: path.to_path_buf(),
                source: Box::new(e),
            },
        }
    }
}

/// The official frame selection of a clip of `total` frames: every `stride`-th frame (at
/// least 1), the first `frames` of them.
pub fn frame_indices(total: usize, frames: Option<usize>, stride: usize) -> Vec<usize> {
    let mut idx: Vec<usize> = (0..total).step_by(stride.max(1)).collect();
    if let Some(n) = frames {
        idx.truncate(n);
    }
    idx
}

/// A frame selection must take at least one frame, with a step of at least 1.
pub fn check_selection(frames: Option<usize>, stride: usize) -> Result<(), ClipError> {
    if stride == 0 {
        return Err(ClipError::Selection { what: "stride" });
    }
    if frames == Some(0) {
        return Err(ClipError::Selection { what: "frames" });
    }
    Ok(())
}

/// Which way the given extrinsics map.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default, serde::Serialize, serde::Deserialize)]
#[serde(into = "&'static str", try_from = "String")]
pub enum Extrinsics {
    /// World to camera (what DA3 writes and the model expects).
    #[default]
    WorldToCamera,
    /// Camera to world (what ViPE writes); inverted on construction.
    CameraToWorld,
}

impl Extrinsics {
    /// `"w2c"` or `"c2w"` (what [`str::parse`] reads, among longer spellings).
    pub fn as_str(self) -> &'static str {
        match self {
            Extrinsics::WorldToCamera => "w2c",
            Extrinsics::CameraToWorld => "c2w",
        }
    }
}

// As JSON, the name [`Extrinsics::as_str`] gives and [`str::parse`] reads: one spelling and one
// error for the command line, config.json and the batch manifest.
impl From<Extrinsics> for &'static str {
    fn from(m: Extrinsics) -> &'static str {
        m.as_str()
    }
}

impl TryFrom<String> for Extrinsics {
    type Error = ClipError;
    fn try_from(s: String) -> Result<Self, Self::Error> {
        s.parse()
    }
}

impl std::str::FromStr for Extrinsics {
    type Err = ClipError;
    fn from_str(s: &str) -> Result<Self, ClipError> {
        match s.to_ascii_lowercase().as_str() {
            "w2c" | "world-to-camera" => Ok(Extrinsics::WorldToCamera),
            "c2w" | "camera-to-world" => Ok(Extrinsics::CameraToWorld),
            _ => Err(ClipError::Convention {
                what: "extrinsics",
                given: s.into(),
                expected: "w2c or c2w",
            }),
        }
    }
}

/// A clip: what the user gives (at its own resolution) and what the networks consume (at
/// model resolution). Build it with [`Clip::new`] or a loader; a clip that exists is one the
/// tracker accepts.
#[derive(Clone, Debug)]
pub struct Clip {
    /// (T, H, W, 3) RGB, uint8.
    pub rgb: Vec<u8>,
    /// (T, H, W) z-depth in metres; invalid pixels (NaN, inf, <= 0) are set to 0 by
    /// [`Clip::new`].
    pub depth: Vec<f32>,
    /// fx, fy, cx, cy at this resolution.
    pub intrinsics: [f64; 4],
    /// World-to-camera, row-major 4x4, OpenCV convention, one per frame.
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

impl Clip {
    /// Build and validate a clip. `intrinsics` holds fx, fy, cx, cy at this resolution.
    /// `shape` is (frames, height, width) of `rgb` (T, H, W, 3); `depth` is (T, H, W).
    ///
    /// Beyond [`Clip::validate`], the principal point must lie in the image; camera-to-world
    /// extrinsics are inverted, NaN/infinite/non-positive depth is masked (set to 0) and
    /// reported in [`Clip::warnings`] with an implausible focal length and a likely w2c/c2w
    /// mix-up.
    pub fn new(
        rgb: Vec<u8>,
        shape: [usize; 3],
        depth: Vec<f32>,
        intrinsics: [f64; 4],
        extrinsics: Vec<[[f64; 4]; 4]>,
        convention: Extrinsics,
    ) -> Result<Clip, ClipError> {
        let [frames, height, width] = shape;
        let mut clip = Clip {
            rgb,
            depth,
            intrinsics,
            w2c: extrinsics,
            frames,
            height,
            width,
            warnings: Vec::new(),
        };
        clip.validate()?;
        let [fx, _, cx, cy] = intrinsics;
        if !(cx >= 0.0 && cx <= width as f64 && cy >= 0.0 && cy <= height as f64) {
            return Err(ClipError::PrincipalPoint { cx, cy, width, height });
        }
        if fx > 20.0 * width as f64 || fx < 0.05 * width as f64 {
            clip.warnings.push(format!(
                "focal length fx={fx} is implausible for a {width}-pixel-wide image"
            ));
        }
        if convention == Extrinsics::CameraToWorld {
            for m in clip.w2c.iter_mut() {
                *m = camera::rows(&camera::invert_rigid(&camera::mat4(m)));
            }
        }
        if let Some(msg) = camera::convention_check(&clip.depth, &clip.w2c, intrinsics, frames, height, width) {
            clip.warnings.push(msg);
        }
        let (mut nan, mut nonpos) = (0usize, 0usize);
        for d in clip.depth.iter_mut() {
            if !d.is_finite() {
                nan += 1;
                *d = 0.0;
            } else if *d <= 0.0 {
                nonpos += 1;
                *d = 0.0;
            }
        }
        if nan > 0 {
            clip.warnings.push(format!(
                "{nan} depth pixels are NaN or infinite; masked (treated as invalid)"
            ));
        }
        if nonpos > 0 {
            clip.warnings.push(format!(
                "{nonpos} depth pixels are zero or negative; treated as invalid"
            ));
        }
        if nan + nonpos == clip.depth.len() {
            return Err(ClipError::NoValidDepth);
        }
        Ok(clip)
    }

    /// The check of a clip's invariants, the one every constructor and tracking entry point
    /// calls: a non-empty shape, buffers of that shape, one rigid world-to-camera matrix per
    /// frame and positive finite focal lengths.
    pub fn validate(&self) -> Result<(), ClipError> {
        let (frames, height, width) = (self.frames, self.height, self.width);
        if frames == 0 || height == 0 || width == 0 {
            return Err(ClipError::Empty { frames, height, width });
        }
        let length = |field, len, shape: &[usize]| {
            if len == shape.iter().product::<usize>() {
                Ok(())
            } else {
                Err(ClipError::BufferLength {
                    field,
                    len,
                    shape: shape.to_vec(),
                })
            }
        };
        length("rgb", self.rgb.len(), &[frames, height, width, 3])?;
        length("depth", self.depth.len(), &[frames, height, width])?;
        if self.w2c.len() != frames {
            return Err(ClipError::ExtrinsicsCount {
                len: self.w2c.len(),
                frames,
            });
        }
        let [fx, fy, ..] = self.intrinsics;
        if !(fx > 0.0 && fy > 0.0 && fx.is_finite() && fy.is_finite()) {
            return Err(ClipError::Focal { fx, fy });
        }
        for (frame, m) in self.w2c.iter().enumerate() {
            if let Some(reason) = camera::rigid_error(m) {
                return Err(ClipError::NotRigid { frame, reason });
            }
        }
        Ok(())
    }

    /// The official frame selection (as `trackcraft3r track --frames/--stride`, `eval` and the
    /// batch manifest do it): every `stride`-th frame, the first `frames` of them
    /// ([`frame_indices`]). A subset of a valid clip's frames is valid, so the clip is not
    /// validated again (which would report its already masked depth pixels twice).
    pub fn select_frames(self, frames: Option<usize>, stride: usize) -> Result<Clip, ClipError> {
        check_selection(frames, stride)?;
        let idx = frame_indices(self.frames, frames, stride);
        if idx.len() == self.frames {
            return Ok(self);
        }
        Ok(self.select(&idx))
    }

    /// The clip restricted to the given frame indices (in that order), which must be below
    /// [`Clip::frames`].
    pub fn select(&self, frames: &[usize]) -> Clip {
        let (h, w) = (self.height, self.width);
        let mut rgb = Vec::with_capacity(frames.len() * h * w * 3);
        let mut depth = Vec::with_capacity(frames.len() * h * w);
        for &f in frames {
            rgb.extend_from_slice(&self.rgb[f * h * w * 3..(f + 1) * h * w * 3]);
            depth.extend_from_slice(&self.depth[f * h * w..(f + 1) * h * w]);
        }
        Clip {
            rgb,
            depth,
            intrinsics: self.intrinsics,
            w2c: frames.iter().map(|&f| self.w2c[f]).collect(),
            frames: frames.len(),
            height: h,
            width: w,
            warnings: self.warnings.clone(),
        }
    }
}
