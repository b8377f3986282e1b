//! Depth Anything 3's input processor (`depth_anything_3.utils.io.input_processor`), bit for
//! bit: the size a frame is resized to, the two OpenCV resizes, the ImageNet normalization.
//!
//! For one RGB uint8 frame of `w x h` and a `process_res` (504 by default):
//! 1. bound resize: `upper_bound_*` scales the longest side to `process_res`, `lower_bound_*`
//!    the shortest; `scale = process_res / side` (f64), each side becomes
//!    `max(1, round(side * scale))` with Python's round (half to even). Skipped when the bound
//!    side already equals `process_res`. Resampled with `INTER_CUBIC` if `scale > 1`, else
//!    `INTER_AREA`.
//! 2. divisible by the patch (14): `*_resize` rounds each side to the nearest multiple of 14
//!    (a tie goes up; at least 1) and resizes again when a side changed, with `INTER_CUBIC` if
//!    either side grows, else `INTER_AREA`; `*_crop` floors each side to a multiple of 14 and
//!    center-crops (offset `(side - new) / 2`, floored).
//! 3. `((u8 as f32 / 255) - mean) / std` per channel in f32, mean (0.485, 0.456, 0.406), std
//!    (0.229, 0.224, 0.225), laid out channel-major (3, H, W).
//!
//! Intrinsics given with the frames scale like the image: `fx, cx` by `new_w / old_w`, `fy, cy`
//! by `new_h / old_h` at each resize; a crop subtracts its offsets from `cx, cy`.

use crate::cv_resize::{resize_u8, CvInterpolation, CvResizeError};

/// The patch size every side is made divisible by.
pub const PATCH: usize = 14;
/// The default processing resolution of the package's `inference`.
pub const DEFAULT_PROCESS_RES: usize = 504;
/// ImageNet mean (torchvision's `Normalize`, as f32).
pub const MEAN: [f32; 3] = [0.485, 0.456, 0.406];
/// ImageNet std.
pub const STD: [f32; 3] = [0.229, 0.224, 0.225];

/// The package's `process_res_method`.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Default)]
pub enum ProcessResMethod {
    /// Longest side to `process_res`, then each side to the nearest multiple of 14 (the
    /// default, and what TrackCraft3R's `preprocess_da3.py` uses).
    #[default]
    UpperBoundResize,
    /// Longest side to `process_res`, then center-crop to multiples of 14.
    UpperBoundCrop,
    /// Shortest side to `process_res`, then each side to the nearest multiple of 14.
    LowerBoundResize,
    /// Shortest side to `process_res`, then center-crop to multiples of 14.
    LowerBoundCrop,
}

impl ProcessResMethod {
    /// The package's name of the method.
    pub fn name(self) -> &'static str {
        match self {
            Self::UpperBoundResize => "upper_bound_resize",
            Self::UpperBoundCrop => "upper_bound_crop",
            Self::LowerBoundResize => "lower_bound_resize",
            Self::LowerBoundCrop => "lower_bound_crop",
        }
    }

    /// Parse the package's name.
    pub fn from_name(name: &str) -> Option<Self> {
        [
            Self::UpperBoundResize,
            Self::UpperBoundCrop,
            Self::LowerBoundResize,
            Self::LowerBoundCrop,
        ]
        .into_iter()
        .find(|m| m.name() == name)
    }

    fn upper(self) -> bool {
        matches!(self, Self::UpperBoundResize | Self::UpperBoundCrop)
    }

    fn crops(self) -> bool {
        matches!(self, Self::UpperBoundCrop | Self::LowerBoundCrop)
    }
}

/// Which `INTER_CUBIC` to reproduce: OpenCV's own code, or the x86-64 wheels' IPP path.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Default)]
pub enum CubicFlavor {
    /// OpenCV without IPP (bit-exact).
    #[default]
    OpenCv,
    /// OpenCV through Intel IPP, the x86-64 default (a close model; see [`crate::cv_resize`]).
    Ipp,
}

/// Errors of the input processor.
#[derive(Debug, thiserror::Error, PartialEq, Eq)]
pub enum Da3InputError {
    #[error("da3 input: process_res must be positive")]
    ProcessRes,
    #[error("da3 input: a frame of {h}x{w} is empty")]
    Empty { h: usize, w: usize },
    #[error("da3 input: frame of {h}x{w} holds {len} bytes, RGB needs {expected}")]
    Length {
        h: usize,
        w: usize,
        len: usize,
        expected: usize,
    },
    #[error("da3 input: {h}x{w} leaves a side under 14 pixels after resizing to {new_h}x{new_w}; the patch grid would be empty")]
    TooSmall {
        h: usize,
        w: usize,
        new_h: usize,
        new_w: usize,
    },
    #[error(transparent)]
    Resize(#[from] CvResizeError),
}

/// One step of the plan: a resize to `(h, w)` with an interpolation, or a crop.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Step {
    Resize {
        h: usize,
        w: usize,
        cubic: bool,
    },
    Crop {
        top: usize,
        left: usize,
        h: usize,
        w: usize,
    },
}

/// What the processor does to a frame of `h x w`: at most two steps, and the final size.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct InputPlan {
    pub steps: Vec<Step>,
    pub h: usize,
    pub w: usize,
}

/// Python's `int(round(x))` for a non-negative f64 (half to even).
fn py_round(x: f64) -> usize {
    x.round_ties_even() as usize
}

/// The nearest multiple of `p`; a tie goes up.
fn nearest_multiple(x: usize, p: usize) -> usize {
    let down = (x / p) * p;
    let up = down + p;
    if up - x <= x - down {
        up
    } else {
        down
    }
}

/// The steps for a frame of `h x w` (see the module docs).
pub fn plan(h: usize, w: usize, process_res: usize, method: ProcessResMethod) -> Result<InputPlan, Da3InputError> {
    if process_res == 0 {
        return Err(Da3InputError::ProcessRes);
    }
    if h == 0 || w == 0 {
        return Err(Da3InputError::Empty { h, w });
    }
    let mut steps = Vec::new();
    let (mut ch, mut cw) = (h, w);
    let side = if method.upper() { h.max(w) } else { h.min(w) };
    if side != process_res {
        let scale = process_res as f64 / side as f64;
        let nw = py_round(cw as f64 * scale).max(1);
        let nh = py_round(ch as f64 * scale).max(1);
        steps.push(Step::Resize {
            h: nh,
            w: nw,
            cubic: scale > 1.0,
        });
        (ch, cw) = (nh, nw);
    }
    if method.crops() {
        let (nh, nw) = ((ch / PATCH) * PATCH, (cw / PATCH) * PATCH);
        if (nh, nw) != (ch, cw) {
            steps.push(Step::Crop {
                top: (ch - nh) / 2,
                left: (cw - nw) / 2,
                h: nh,
                w: nw,
            });
        }
        (ch, cw) = (nh, nw);
    } else {
        let nh = nearest_multiple(ch, PATCH).max(1);
        let nw = nearest_multiple(cw, PATCH).max(1);
        if (nh, nw) != (ch, cw) {
            steps.push(Step::Resize {
                h: nh,
                w: nw,
                cubic: nh > ch || nw > cw,
            });
        }
        (ch, cw) = (nh, nw);
    }
    if ch < PATCH || cw < PATCH || ch % PATCH != 0 || cw % PATCH != 0 {
        return Err(Da3InputError::TooSmall {
            h,
            w,
            new_h: ch,
            new_w: cw,
        });
    }
    Ok(InputPlan { steps, h: ch, w: cw })
}

/// Apply [`plan`] to an RGB uint8 frame (`h x w x 3`, row-major): the resized uint8 frame.
pub fn resize_frame(
    rgb: &[u8],
    h: usize,
    w: usize,
    process_res: usize,
    method: ProcessResMethod,
    cubic: CubicFlavor,
) -> Result<(Vec<u8>, InputPlan), Da3InputError> {
    let expected = h.checked_mul(w).and_then(|n| n.checked_mul(3));
    if expected != Some(rgb.len()) {
        return Err(Da3InputError::Length {
            h,
            w,
            len: rgb.len(),
            expected: expected.unwrap_or(usize::MAX),
        });
    }
    let p = plan(h, w, process_res, method)?;
    let (mut img, mut ch, mut cw) = (rgb.to_vec(), h, w);
    for step in &p.steps {
        match *step {
            Step::Resize {
                h: nh,
                w: nw,
                cubic: up,
            } => {
                let interp = match (up, cubic) {
                    (false, _) => CvInterpolation::Area,
                    (true, CubicFlavor::OpenCv) => CvInterpolation::Cubic,
                    (true, CubicFlavor::Ipp) => CvInterpolation::CubicIpp,
                };
                img = resize_u8(&img, ch, cw, 3, nh, nw, interp)?;
                (ch, cw) = (nh, nw);
            }
            Step::Crop {
                top,
                left,
                h: nh,
                w: nw,
            } => {
                let mut out = Vec::with_capacity(nh * nw * 3);
                for y in top..top + nh {
                    out.extend_from_slice(&img[(y * cw + left) * 3..(y * cw + left + nw) * 3]);
                }
                (img, ch, cw) = (out, nh, nw);
            }
        }
    }
    Ok((img, p))
}

/// ImageNet normalization of an RGB uint8 frame `h x w x 3` into channel-major f32 `(3, h, w)`.
pub fn normalize(rgb: &[u8], h: usize, w: usize) -> Vec<f32> {
    let n = h * w;
    let mut out = vec![0f32; 3 * n];
    for (i, px) in rgb.chunks_exact(3).take(n).enumerate() {
        for c in 0..3 {
            out[c * n + i] = (px[c] as f32 / 255.0 - MEAN[c]) / STD[c];
        }
    }
    out
}

/// Scale intrinsics `[fx, fy, cx, cy]` through a plan made for a frame of `h x w`, as the
/// processor does to intrinsics given with the frames.
pub fn plan_intrinsics(k: [f64; 4], h: usize, w: usize, plan: &InputPlan) -> [f64; 4] {
    let [mut fx, mut fy, mut cx, mut cy] = k;
    let (mut ch, mut cw) = (h, w);
    for step in &plan.steps {
        match *step {
            Step::Resize { h: nh, w: nw, .. } => {
                let (sx, sy) = (nw as f64 / cw as f64, nh as f64 / ch as f64);
                fx *= sx;
                cx *= sx;
                fy *= sy;
                cy *= sy;
                (ch, cw) = (nh, nw);
            }
            Step::Crop {
                top,
                left,
                h: nh,
                w: nw,
            } => {
                cx -= left as f64;
                cy -= top as f64;
                (ch, cw) = (nh, nw);
            }
        }
    }
    [fx, fy, cx, cy]
}
