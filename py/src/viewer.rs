//! `viewer`: the interactive 3D viewer page of a result.

use std::path::PathBuf;

use pyo3::prelude::*;
use trackcraft3r::viewer::{ViewerInput, ViewerOptions};

use crate::convert::{self, input, shape_str};
use crate::{to_py, value_err};

/// The arrays of a result for the viewer: a path to a tracks NPZ (``trackcraft3r track
/// --output``) or a dict like ``Tracker.track`` returns or ``read_npz`` reads.
fn viewer_page(
    py: Python<'_>,
    tracks: &Bound<'_, PyAny>,
    path: Option<PathBuf>,
    opts: ViewerOptions,
) -> PyResult<Option<String>> {
    let dict;
    let tracks = if let Ok(p) = tracks.extract::<PathBuf>() {
        dict = crate::arrays::read_npz(py, p)?;
        dict.as_any()
    } else {
        tracks
    };
    let get = |key: &str| -> PyResult<Bound<'_, PyAny>> {
        tracks.get_item(key).map_err(|_| {
            value_err(format!(
                "tracks has no `{key}`: pass what Tracker.track returns, a tracks NPZ path, or read_npz of one"
            ))
        })
    };
    let tm = input::<f32>(py, &get("track_map")?, "track_map", b"f", "(T, H, W, 3) float")?;
    let Ok::<[usize; 4], _>([t, h, w, 3]) = tm.shape.as_slice().try_into() else {
        return Err(value_err(format!(
            "track_map has shape {}, expected (T, H, W, 3)",
            shape_str(&tm.shape)
        )));
    };
    let vis = input::<f32>(py, &get("visibility")?, "visibility", b"f", "(T, H, W) float")?;
    if vis.shape != [t, h, w] {
        return Err(value_err(format!(
            "visibility has shape {}, expected ({t}, {h}, {w}) like track_map",
            shape_str(&vis.shape)
        )));
    }
    let rgb = input::<u8>(py, &get("rgb")?, "rgb", b"U", "(T, H, W, 3) uint8")?;
    if rgb.shape != [t, h, w, 3] {
        return Err(value_err(format!(
            "rgb has shape {}, expected ({t}, {h}, {w}, 3) like track_map",
            shape_str(&rgb.shape)
        )));
    }
    let k = match tracks.get_item("intrinsics") {
        Ok(k) => k,
        Err(_) => get("fx_fy_cx_cy")?,
    };
    let k = input::<f64>(
        py,
        &k,
        "intrinsics",
        b"fiu",
        "(4,) fx fy cx cy, (T, 4), (3, 3) or (T, 3, 3)",
    )?;
    let k = convert::intrinsics(k, t)?;
    let e = input::<f64>(py, &get("extrinsics_w2c")?, "extrinsics_w2c", b"fiu", "(T, 4, 4)")?;
    let w2c = convert::extrinsics(e, t, "extrinsics_w2c")?;
    py.detach(move || {
        let input = ViewerInput {
            frames: t,
            height: h,
            width: w,
            track_map: &tm.data,
            visibility: &vis.data,
            rgb: &rgb.data,
            intrinsics: k,
            w2c: &w2c,
        };
        match path {
            Some(p) => input.write(&p, &opts).map(|_| None),
            None => input.html(&opts).map(Some),
        }
    })
    .map_err(to_py)
}

fn viewer_options(step: Option<usize>, max_point_frames: usize, title: Option<String>) -> PyResult<ViewerOptions> {
    if step == Some(0) {
        return Err(value_err(
            "step must be at least 1 pixel (or None: chosen for a small file)",
        ));
    }
    let d = ViewerOptions::default();
    Ok(ViewerOptions {
        step,
        max_point_frames,
        title: title.unwrap_or(d.title),
    })
}

/// The interactive 3D viewer of a result, as ``trackcraft3r track --viewer``: one
/// self-contained HTML file (no network access when opened) with the frame-0 point cloud
/// coloured by the video moving along its tracks, fading trails, occluded points dimmed or
/// hidden, the cameras as frusta, play/pause, a frame slider, orbit/zoom, point size and
/// subsampling.
///
/// Args:
///     tracks: what ``Tracker.track`` returns (a dict with ``track_map``, ``visibility``,
///         ``rgb``, ``intrinsics``, ``extrinsics_w2c``), the path of a tracks NPZ
///         (``trackcraft3r track --output``), or ``read_npz`` of one.
///     path: write the page there (atomically) and return the path; without it, return the
///         page as text.
///     step: embed every ``step``-th frame-0 pixel in u and v (1: all); default: the smallest
///         step whose points x frames fit ``max_point_frames``.
///     max_point_frames: the size budget when ``step`` is None (600,000: 50,000 points for
///         12 frames, every 3rd pixel of a 480 x 832 result).
///     title: the page title.
///
/// Returns:
///     str: the HTML page, or ``path`` as str when given.
///
/// Raises:
///     FileNotFoundError: ``tracks`` is a path that does not exist.
///     ValueError: missing arrays, shapes that do not agree, a bad ``step``.
#[pyfunction]
#[pyo3(signature = (tracks, path=None, *, step=None, max_point_frames=600_000, title=None))]
pub(crate) fn viewer(
    py: Python<'_>,
    tracks: &Bound<'_, PyAny>,
    path: Option<PathBuf>,
    step: Option<usize>,
    max_point_frames: usize,
    title: Option<String>,
) -> PyResult<String> {
    let opts = viewer_options(step, max_point_frames, title)?;
    let shown = path.as_ref().map(|p| p.to_string_lossy().into_owned());
    Ok(viewer_page(py, tracks, path, opts)?.or(shown).unwrap_or_default())
}
