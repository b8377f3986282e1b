//! The exporters a batch writes beside every clip's `tracks.npz`.

use std::path::Path;

use serde_json::{json, Value};
use tc3r_io::ply::PlyFormat;
use tc3r_track::resize::ResizeMode;

use crate::{export, Clip, Error, Tracks};

/// The outputs written for every clip besides `tracks.npz`.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Exports {
    /// `preview.gif`: track trails over the video.
    pub preview: bool,
    /// `tapip3d.npz`: the TAPIP3D / SpatialTrackerV2 layout for a grid of frame-0 points.
    pub tapip3d: bool,
    /// `exr/`: one float EXR per frame.
    pub exr: bool,
    /// `ply/`: one point cloud per frame, in this format.
    pub ply: Option<PlyFormat>,
    /// `tracks.csv`: the frame-0 pixels of a grid of this step (input pixels).
    pub csv_grid: Option<usize>,
    /// Grid step of `tapip3d.npz` in model pixels (default W/32).
    pub grid: Option<usize>,
    /// `viewer.html`: the interactive 3D viewer ([`crate::viewer`], default subsampling).
    pub viewer: bool,
}

impl Exports {
    pub(super) fn to_json(&self) -> Value {
        json!({
            "preview": self.preview,
            "tapip3d": self.tapip3d,
            "exr": self.exr,
            "ply": self.ply.map(|f| match f {
                PlyFormat::Ascii => "ascii",
                PlyFormat::BinaryLittleEndian => "binary",
            }),
            "csv_grid": self.csv_grid,
            "grid": self.grid,
            "viewer": self.viewer,
        })
    }

    /// Write the exporters' files for `tracks` into `dir` (relative names returned).
    pub(super) fn write(
        &self,
        dir: &Path,
        clip: &Clip,
        tracks: &Tracks,
        mode: ResizeMode,
    ) -> Result<Vec<String>, Error> {
        let mut out = Vec::new();
        if self.tapip3d {
            let step = self.grid.unwrap_or((tracks.width / 32).max(1));
            let uv = export::grid_pixels(tracks.width, tracks.height, step);
            let depth = export::model_depth(clip, tracks, mode);
            export::write_tapip3d(&dir.join("tapip3d.npz"), tracks, &depth, &uv)?;
            out.push("tapip3d.npz".to_string());
        }
        if self.exr {
            export::write_exr_dir(&dir.join("exr"), tracks)?;
            out.push("exr/".to_string());
        }
        if let Some(f) = self.ply {
            export::write_ply_dir(&dir.join("ply"), tracks, f, 0.5)?;
            out.push("ply/".to_string());
        }
        if let Some(step) = self.csv_grid {
            let uv: Vec<(f64, f64)> = export::grid_pixels(clip.width, clip.height, step)
                .into_iter()
                .map(|(u, v)| (u as f64, v as f64))
                .collect();
            let q = export::map_queries(&uv, (clip.height, clip.width), tracks, mode)?;
            export::write_csv(&dir.join("tracks.csv"), tracks, &q)?;
            out.push("tracks.csv".to_string());
        }
        if self.preview {
            let frames = export::render_preview(tracks, &export::PreviewOptions::default());
            export::write_preview(&dir.join("preview.gif"), &frames, 100)?;
            out.push("preview.gif".to_string());
        }
        if self.viewer {
            crate::viewer::write_viewer(
                &dir.join("viewer.html"),
                tracks,
                &crate::viewer::ViewerOptions::default(),
            )?;
            out.push("viewer.html".to_string());
        }
        Ok(out)
    }
}
