//! The model's input (normalized views), options and outputs.

use std::collections::BTreeMap;

use super::error::{Da3Error, Result};
use super::host::{Camera, NestedAlignment, RefViewStrategy};

/// Stage name -> (shape, values).
pub type Stages = BTreeMap<String, (Vec<usize>, Vec<f32>)>;

/// Normalized views, `[S, 3, H, W]` f32 (the input processor's output; H and W multiples of 14).
#[derive(Clone, Debug)]
pub struct Da3Input {
    views: usize,
    height: usize,
    width: usize,
    pixels: Vec<f32>,
}

impl Da3Input {
    /// `pixels` of `S` views of `height x width`, channel-major per view.
    pub fn new(height: usize, width: usize, pixels: Vec<f32>) -> Result<Da3Input> {
        if height == 0 || width == 0 {
            return Err(Da3Error::EmptyView { view: 0, height, width });
        }
        let per = 3 * height * width;
        if pixels.is_empty() {
            return Err(Da3Error::NoViews);
        }
        if !pixels.len().is_multiple_of(per) {
            return Err(Da3Error::Input(format!(
                "{} values are not a whole number of 3 x {height} x {width} views",
                pixels.len()
            )));
        }
        Ok(Da3Input {
            views: pixels.len() / per,
            height,
            width,
            pixels,
        })
    }

    /// Views given one by one as `(height, width, [3, H, W] values)`; all must have one size.
    pub fn from_views(views: &[(usize, usize, &[f32])]) -> Result<Da3Input> {
        let Some(&(h, w, _)) = views.first() else {
            return Err(Da3Error::NoViews);
        };
        let mut pixels = Vec::with_capacity(views.len() * 3 * h * w);
        for (i, &(vh, vw, px)) in views.iter().enumerate() {
            if vh == 0 || vw == 0 {
                return Err(Da3Error::EmptyView {
                    view: i,
                    height: vh,
                    width: vw,
                });
            }
            if (vh, vw) != (h, w) {
                return Err(Da3Error::Input(format!(
                    "view {i} is {vh} x {vw}, view 0 is {h} x {w}: crop the views to one size first"
                )));
            }
            if px.len() != 3 * h * w {
                return Err(Da3Error::Input(format!(
                    "view {i}: {} values for 3 x {h} x {w}",
                    px.len()
                )));
            }
            pixels.extend_from_slice(px);
        }
        Self::new(h, w, pixels)
    }

    pub fn views(&self) -> usize {
        self.views
    }
    pub fn height(&self) -> usize {
        self.height
    }
    pub fn width(&self) -> usize {
        self.width
    }
    /// The values, `[S, 3, H, W]`.
    pub fn pixels(&self) -> &[f32] {
        &self.pixels
    }
}

/// What to compute beyond depth and cameras.
#[derive(Clone, Copy, Debug, Default)]
pub struct Da3Options {
    /// How the reference view is chosen (default `saddle_balanced`).
    pub ref_view_strategy: RefViewStrategy,
    /// Also run DualDPT's ray branch (the package computes it and drops it when CameraDec
    /// gives the cameras).
    pub rays: bool,
    /// Keep every intermediate stage ([`Da3Output::stages`]).
    pub trace: bool,
}

/// What a forward pass gives, on the host, at the processing size.
#[derive(Clone, Debug)]
pub struct Da3Output {
    pub views: usize,
    pub height: usize,
    pub width: usize,
    /// `[S, H, W]` z-depth (nested: metric, sky pixels filled; mono: sky filled).
    pub depth: Vec<f32>,
    /// `[S, H, W]` confidence (any-view and nested).
    pub depth_conf: Option<Vec<f32>>,
    /// `[S, H, W]` sky (mono / metric).
    pub sky: Option<Vec<f32>>,
    /// One camera per view (any-view and nested): world-to-camera extrinsics and intrinsics.
    pub cameras: Option<Vec<Camera>>,
    /// `[S, 8 ph, 8 pw, 6]` rays and `[S, 8 ph, 8 pw]` their confidence, when asked for.
    pub rays: Option<(Vec<f32>, Vec<f32>)>,
    /// The chosen reference view (any-view and nested with 3 or more views).
    pub ref_view: Option<usize>,
    /// The mono sky post-processing's fill depth (mono / metric, when applied).
    pub sky_depth: Option<f32>,
    /// The nested combination's intermediate values (nested).
    pub nested: Option<NestedAlignment>,
    /// Intermediate stages by golden name, when asked for.
    pub stages: Stages,
}

impl Da3Output {
    /// `[S, 3, 4]` world-to-camera extrinsics, row-major.
    pub fn extrinsics(&self) -> Option<Vec<f32>> {
        self.cameras
            .as_ref()
            .map(|c| c.iter().flat_map(|c| c.extrinsics.iter().flatten().copied()).collect())
    }
    /// `[S, 3, 3]` intrinsics, row-major.
    pub fn intrinsics(&self) -> Option<Vec<f32>> {
        self.cameras
            .as_ref()
            .map(|c| c.iter().flat_map(|c| c.intrinsics.iter().flatten().copied()).collect())
    }
}
